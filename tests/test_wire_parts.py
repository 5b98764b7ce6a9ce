"""The wire link's parts on their own: the codec adapter (positions, volts, sessions), the
slcan line codec, the link faults, the rig endpoint's replies."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from firmware_protocol import POSITION_RESOLUTION_M, Opcode, Result, RigState
from maglev_hil.config import DEFAULT_PLANT, load_plant
from maglev_hil.link.codec import (
    BEYOND_M,
    CanFraming,
    HostCodec,
    RigCodec,
    SensorFrame,
    SerialFraming,
    position_from_wire,
    volts_on_wire,
    volts_to_wire,
)
from maglev_hil.link.status import STATUS_ARMED, STATUS_LOWER_VALID, STATUS_UPPER_VALID
from maglev_hil.rig import Rig
from maglev_hil.rig.endpoint import RigEndpoint
from maglev_hil.rig.linkfaults import FaultSpec, LinkFaults, parse_silent
from maglev_hil.rig.slcan import CanFrame, SlcanChannel, parse_frame

# -- the codec adapter ---------------------------------------------------------------------


@pytest.mark.parametrize("x1", [-5e-3, 0.0, 1e-6, 9.999e-3, -0.025, 0.0301])
def test_a_reading_crosses_the_wire_to_the_2um_grid(x1):
    f = RigCodec.sensor_frame(7, 1234, x1, STATUS_UPPER_VALID | STATUS_ARMED)
    seq, ts, y, yb, status = HostCodec.sample(f)
    assert (seq, ts) == (7, 1234) and status & STATUS_UPPER_VALID and status & STATUS_ARMED
    assert abs(y - x1) <= POSITION_RESOLUTION_M / 2 + 1e-12
    assert math.isnan(yb) and not status & STATUS_LOWER_VALID
    assert position_from_wire(f.upper_pos) == y


@pytest.mark.parametrize("x1, expect", [(0.5, BEYOND_M), (-0.04, -BEYOND_M),
                                        (math.inf, BEYOND_M)])
def test_a_reading_out_of_range_arrives_as_out_of_range_not_invalid(x1, expect):
    f = RigCodec.sensor_frame(1, 0, x1, STATUS_UPPER_VALID)
    assert not f.status & STATUS_UPPER_VALID  # saturated on the wire, valid bit clear
    _, _, y, _, status = HostCodec.sample(f)
    assert y == expect and status & STATUS_UPPER_VALID  # the supervisor sees a range fault
    assert BEYOND_M > 0.0327


def test_an_invalid_reading_stays_invalid():
    f = RigCodec.sensor_frame(1, 0, math.nan, STATUS_UPPER_VALID)
    _, _, y, _, status = HostCodec.sample(f)
    assert not status & STATUS_UPPER_VALID and math.isfinite(y)


@pytest.mark.parametrize("v", [math.nan, 40.0, -33.0, 1e300])
def test_volts_the_wire_cannot_carry_are_refused_not_clamped(v):
    with pytest.raises(ValueError, match="wire's range"):
        volts_to_wire(v)


def test_volts_to_millivolts():
    assert volts_to_wire(1.2345) == 1234 or volts_to_wire(1.2345) == 1235
    assert volts_to_wire(-32.768) == -32768


def test_commands_carry_the_session_in_their_crc_serial_and_can():
    host = HostCodec(tag=77)
    cmd = host.coil_command(5, 1.0, 0.0, True)
    for framing in (SerialFraming, CanFraming(3)):
        good = framing.decoder(session=9)
        other = framing.decoder(session=10)
        wire = framing.encode(cmd, 9)
        if framing is SerialFraming:
            assert good.feed(wire, 0) == [cmd] and other.feed(wire, 0) == []
        else:
            assert good.feed(*wire, 0) == cmd and other.feed(*wire, 0) is None
        assert sum(other.errors.values()) == 1


@pytest.mark.parametrize("v", [0.0122, 0.01219, 0.0125, -0.0005, 1.2345, 9.9996, -10.0,
                               0.012345678, 3.0004999])
def test_the_voltage_the_host_says_the_coil_gets_is_what_the_rig_reads(v):
    """`volts_on_wire` (what the loop tells its estimator) is the voltage the rig decodes
    from the encoded CoilCommand, bit for bit, through both mappings."""
    cmd = HostCodec(tag=5).coil_command(7, v, 0.0, True)
    for framing in (SerialFraming, CanFraming(1)):
        wire = framing.encode(cmd, 3)
        dec = framing.decoder(session=3)
        got = dec.feed(wire, 0)[0] if framing is SerialFraming else dec.feed(*wire, 0)
        assert RigCodec.command_volts(got)[0] == volts_on_wire(v)
    assert abs(volts_on_wire(v) - v) <= 0.5e-3 + 1e-15  # to the nearest mV (ties: even)


def test_disabled_commands_carry_zero_volts():
    c = HostCodec().coil_command(300, 5.0, 1.0, False)
    assert (c.answers_seq, c.upper_mv, c.lower_mv, c.enable) == (300 & 0xFF, 0, 0, False)


# -- slcan -----------------------------------------------------------------------------------


def test_slcan_lines_round_trip():
    f = CanFrame(0x101, bytes(range(8)))
    assert f.line() == b"t10180001020304050607\r"
    assert parse_frame(f.line()[:-1]) == f
    assert parse_frame(b"T000001012AABB") == CanFrame(0x101, b"\xaa\xbb", extended=True)
    assert parse_frame(b"r1018") == CanFrame(0x101, bytes(8), remote=True)
    for bad in (b"t10", b"t1019", b"t10180001", b"tXYZ0", b"t800", b"t10100zz"):
        assert parse_frame(bad) is None


def test_an_slcan_channel_answers_like_a_lawicel_adapter():
    ch = SlcanChannel()
    reply, frames = ch.feed(b"t1010\r")  # a frame while closed
    assert reply == b"\a" and frames == []
    reply, frames = ch.feed(b"C\rS6\r\rO\rV\rN\rF\r")
    assert reply == b"\r\r\r\rV1013\rNMGLV\rF00\r" and ch.is_open and ch.bitrate == 500_000
    reply, frames = ch.feed(b"S4\r")  # bit rate while open
    assert reply == b"\a"
    reply, frames = ch.feed(b"t1012AB")  # a line split across reads
    assert (reply, frames) == (b"", [])
    reply, frames = ch.feed(b"CD\rbogus\r")
    assert frames == [CanFrame(0x101, b"\xab\xcd")] and reply == b"\a"
    assert ch.deliver(frames[0]) == b"t1012ABCD\r"


# -- link faults -----------------------------------------------------------------------------


def test_link_faults_are_seeded_and_counted():
    spec = FaultSpec(drop=0.05, corrupt=0.01, duplicate=0.02, reorder=0.02, seed=3)
    runs = []
    for _ in range(2):
        lf = LinkFaults(spec)
        lf.frame(0, 0)  # the first armed frame: faults start
        out = []
        for i in range(2000):
            out += lf.apply(bytes([i & 0xFF]) * 12, i * 1_000_000)
        runs.append((out, vars(lf.counts).copy()))
    assert runs[0] == runs[1]
    c = runs[0][1]
    assert 60 < c["dropped"] < 150 and c["corrupted_bytes"] > 150 and c["duplicated"] > 10
    assert c["reordered"] > 10


def test_corruption_never_leaves_a_byte_as_it_was():
    lf = LinkFaults(FaultSpec(corrupt=1.0))
    data = bytes(range(12))
    assert lf.apply(data, 0) == [data] and lf.counts.units == 0  # not armed yet: untouched
    lf.frame(0, 0)
    out = lf.apply(data, 0)[0]
    assert all(a != b for a, b in zip(out, data, strict=True))
    arb, payload = lf.apply((0x101, bytes(8)), 0)[0]
    assert arb == 0x101 and all(payload)


def test_delay_and_silence():
    lf = LinkFaults(FaultSpec(delay=1.0, delay_ms=2.0, silent_ms=3.0, silent_at=5))
    lf.frame(0, 0)
    assert lf.apply(b"a", 0) == [] and lf.next_due() == 2_000_000
    assert lf.pop_due(1_999_999) == [] and lf.pop_due(2_000_000) == [b"a"]
    lf.frame(5, 10_000_000)
    assert lf.silent(12_999_999) and not lf.silent(13_000_000)
    assert parse_silent("20@500") == (20.0, 500)
    with pytest.raises(ValueError):
        parse_silent("20")


# -- the rig endpoint ------------------------------------------------------------------------


@pytest.fixture
def endpoint():
    rig = Rig(load_plant(DEFAULT_PLANT), period_s=1e-3, seed=0)
    sessions = []
    ep = RigEndpoint(rig, RigCodec(), errors=Counter(), set_session=sessions.append)
    return ep, sessions


def _reply(ep, host, req, t):
    (reply,) = [m for m in ep.on_message(req, t, t) if type(m).__name__ == "ControlReply"]
    return reply


def test_the_endpoint_opens_one_session_and_refuses_a_second_host(endpoint):
    ep, sessions = endpoint
    a, b = HostCodec(tag=11), HostCodec(tag=22)
    ep.tick(0)
    assert _reply(ep, a, a.version_request(), 100).result == Result.OK
    reply = _reply(ep, a, a.arm_request(), 200)
    assert reply.result == Result.OK and sessions == [a.accept_arm(reply)]
    assert _reply(ep, b, b.version_request(), 300).result == Result.OK
    refused = _reply(ep, b, b.arm_request(), 400)
    assert refused.result == Result.REFUSED and refused.state == RigState.ARMED
    # the owner's commands are obeyed; its Disarm ends the session
    out = ep.tick(1_000_000)
    frame = [m for m in out if isinstance(m, SensorFrame)][-1]
    ep.on_message(a.coil_command(frame.seq, 1.0, 0.0, True), 1_100_000, 1_100_000)
    ep.rig.advance_to(1_150_000)
    assert ep.commands_obeyed == 1 and ep.rig.u == 1.0
    _reply(ep, a, a.control(Opcode.DISARM), 1_200_000)
    ep.rig.advance_to(1_250_000)
    assert sessions[-1] == 0 and ep.rig.u == 0.0


def test_the_endpoint_refuses_a_host_of_another_major(endpoint):
    ep, _ = endpoint
    lines = []
    ep.log = lines.append
    host = HostCodec(major=3, minor=1)
    reply = _reply(ep, host, host.version_request(), 0)
    assert reply.result == Result.VERSION_MISMATCH and reply.value >> 8 == 2
    assert len(lines) == 1 and "3.1" in lines[0] and "2.0" in lines[0]
    assert _reply(ep, host, host.arm_request(), 10).result == Result.NOT_CONNECTED


def test_status_pages_every_100_ms_and_page_0_on_a_state_change(endpoint):
    ep, _ = endpoint
    pages = [type(m).__name__ for m in ep.tick(0) if not isinstance(m, SensorFrame)]
    assert pages == ["StatusSummary", "StatusFrameErrors", "StatusSequenceErrors",
                     "StatusVersion", "StatusSession", "StatusLimits"]
    assert all(isinstance(m, SensorFrame) for m in ep.tick(1_000_000))
    ep.rig.fault(0x20, 1_500_000)
    assert [type(m).__name__ for m in ep.tick(2_000_000)] == ["StatusSummary", "SensorFrame"]


def test_the_drills_count_frames_from_the_arm_not_from_the_rigs_start():
    """--out-of-range N (and --silent, --kill-at: `arm_frame`) means frame N of the armed
    run, however many frames the rig sent while the host started and connected."""
    rig = Rig(load_plant(DEFAULT_PLANT), period_s=1e-3, seed=0)
    ep = RigEndpoint(rig, RigCodec(), out_of_range_at=5)
    host = HostCodec()
    period = 1_000_000

    def frame(k: int) -> SensorFrame:
        return [m for m in ep.tick(k * period) if isinstance(m, SensorFrame)][0]

    for k in range(700):  # 0.7 s idle: the host starting
        assert HostCodec.sample(frame(k))[2] != BEYOND_M and ep.arm_frame == -1
    _reply(ep, host, host.version_request(), 700 * period - 2000)
    reply = _reply(ep, host, host.arm_request(), 700 * period - 1500)
    assert reply.result == Result.OK and ep.arm_frame == 0
    ys = [HostCodec.sample(frame(700 + j))[2] for j in range(8)]
    assert [y == BEYOND_M for y in ys] == [False] * 5 + [True] * 3  # from frame 5 after Arm
    assert ep.arm_frame == 8
    # a second Arm (another host, refused; or the same one again) does not restart the count
    other = HostCodec(tag=99)
    _reply(ep, other, other.version_request(), 708 * period + 10)
    _reply(ep, other, other.arm_request(), 708 * period + 20)
    frame(708)
    assert ep.arm_frame == 9



def _feed_steps(steps_us: list[int], period_s: float = 1e-3) -> list[str | None]:
    """FrameChecks over consecutive frames whose timestamps step by `steps_us`, one period
    apart on the host."""
    from maglev_hil.transport.plausibility import Bounds, FrameChecks

    fc = FrameChecks(period_s, Bounds(), beyond_m=0.02)
    out, t, rx = [], 0, 0
    out.append(fc.feed(0, t, 0.0, True, rx))
    for k, dt in enumerate(steps_us, 1):
        t += dt
        rx += int(period_s * 1e9)
        out.append(fc.feed(k, t, 0.0, True, rx))
    return out


def test_late_and_early_ticks_are_plausible():
    # an emulated rig on a loaded machine: steps of 2-2.5 ms for a while (its process
    # waited for a CPU), then short ones as it catches up, over 3 s of host time
    steps = ([2000, 2500, 2000, 2000] * 50 + [310, 820, 400, 600] * 100) * 2
    steps += [1000] * (3000 - len(steps))
    assert all(r is None for r in _feed_steps(steps))


@pytest.mark.parametrize("step_us", [0, 8000])
def test_a_frozen_or_fast_clock_ends_within_its_first_window(step_us):
    out = _feed_steps([step_us] * 1500)
    first = next(i for i, r in enumerate(out) if r is not None)
    assert 1000 <= first <= 1001 and "the rig's clock ran" in out[first], out[first]
