"""The serial and CAN transports against a rig in this process: pyserial's loop://, a pty
pair, python-can's virtual interface. Handshake, arming and sessions, a second host, the
wrong protocol major either way, the link statistics."""

from __future__ import annotations

import copy
import sys
import time

import pytest
from rig_helpers import RigThread

from firmware_protocol import CoilCommand, Fault, SensorFrame
from firmware_protocol.legacy import _v1_crc
from maglev_hil.link.codec import HostCodec, RigCodec
from maglev_hil.link.status import STATUS_FAULTED
from maglev_hil.rig.ports import CanBusPort, SerialPort
from maglev_hil.transport import (
    LinkContext,
    TransportError,
    TransportOpenError,
    make_drive,
    transport_factory,
)
from maglev_hil.transport.can import CanTransport
from maglev_hil.transport.serial import SerialOptions, SerialTransport

MS = 1_000_000
#: A watchdog the test process's two threads cannot trip on a loaded machine (this file
#: tests the protocol, not the timing: tests/test_rig_link_e2e.py does that)
WD_MS = 100


@pytest.fixture(autouse=True)
def _quick_thread_switches():
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)  # two threads of one process share the GIL
    yield
    sys.setswitchinterval(old)


def _frames(t, n: int, deadline_s: float = 10.0) -> list:
    """Cycles as the loop does them until n frames came (the deadline is for a stalled
    machine, not a bound on the link's speed: how many frames a cycle gets is timing)."""
    got: list = []
    end = time.monotonic() + deadline_s
    while len(got) < n and time.monotonic() < end:
        got += _cycles(t, 1)
    return got


def _cycles(t, n: int) -> list:
    """n read/write cycles as the loop does them (1 ms apart)."""
    got = []
    for _ in range(n):
        now = time.monotonic_ns()
        s = t.read(now + MS // 2, now)
        if s is not None:
            got.append(copy.copy(s))  # the transport's one sample: the next read refills it
            t.write(make_drive(s.seq, 0.0))
        time.sleep(0.0008)
    return got


# -- serial ---------------------------------------------------------------------------------


def test_serial_over_pyserial_loop_url_carries_the_mapping():
    t = SerialTransport("loop://", period_s=1e-3)
    t._decoder = t._new_decoder()
    t._link_open()
    try:
        frame = SensorFrame(3, 100, -2500, 0, 0x5)
        t._link_send(frame)  # loop:// hands back what was written
        assert t._link_poll(0.05) == 1
        s = t.rx.take()  # the receiver's one sample, filled from the frame's fields
        assert s is not None and (s.seq, s.rig_time_us, s.status) == (3, 100, 0x5)
        assert s.x1_m == -2500 * 2e-6 and t.rx.take() is None
        t.codec.session = 42
        cmd = CoilCommand(1, 3, 1000, 0, True)
        t._link_send(cmd)
        assert t._link_poll(0.05) == 0  # a CoilCommand of session 42 fails session 0's CRC
        assert t._decoder.errors.total() == 1
        assert t.low_latency.startswith("not offered")
    finally:
        t._link_close()


def test_serial_with_no_rig_is_one_line_and_no_traceback():
    t = SerialTransport("loop://", period_s=1e-3)
    with pytest.raises(TransportOpenError) as err:
        t.open()
    assert "no reply to GetVersion" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(TransportOpenError, match="cannot open"):
        SerialTransport("/nonexistent/tty", period_s=1e-3).open()


def test_serial_host_arms_and_drives_a_rig_on_a_pty():
    with RigThread(SerialPort(None), watchdog_ms=WD_MS) as rig:
        t = SerialTransport(rig.port.path, period_s=1e-3, watchdog_ms=WD_MS)
        info = t.open()
        assert info.protocol_version == 2 and info.status == 0
        t.arm()
        session = t.codec.session
        assert session and rig.rig.sm.session == session
        got = _frames(t, 50)
        assert len(got) == 50 and all(s.armed and s.sensor_valid for s in got)
        assert [s.seq - got[0].seq for s in got] == sorted({s.seq - got[0].seq for s in got})
        assert got[0].rig_time_us == 0 and abs(got[0].x1_m + 5e-3) < 3e-5
        # a second host on the same serial port: refused at open, the first host unaffected
        with pytest.raises(TransportOpenError, match="cannot open"):
            SerialTransport(rig.port.path, period_s=1e-3).open()
        after = _frames(t, 8)
        assert len(after) == 8 and all(s.armed for s in after)
        t.close()
        ep = rig.endpoint
    # every command arrived: obeyed, or stale if it answered a frame a stall left behind
    assert ep.commands_obeyed + ep.rig.sm.stale_commands >= 58 and ep.rig.sm.watchdog_trips == 0
    assert ep.controls["disarm"] == 1 and t.stats.bad_frames == {}
    assert t.stats.frames_out >= 58 and t.stats.rtt_count >= 58


def test_a_rig_of_another_major_is_refused_at_the_handshake_in_one_line():
    with (RigThread(SerialPort(None), codec=RigCodec(major=3, minor=2)) as rig,
          pytest.raises(TransportOpenError) as err):
        SerialTransport(rig.port.path, period_s=1e-3).open()
    line = str(err.value)
    assert "host speaks 2.0, rig speaks 3.2" in line and "\n" not in line


def test_a_host_of_another_major_is_refused_by_the_rig_in_one_line():
    with RigThread(SerialPort(None)) as rig:
        t = SerialTransport(rig.port.path, period_s=1e-3, codec=HostCodec(major=1, minor=0))
        with pytest.raises(TransportOpenError) as err:
            t.open()
        lines = list(rig.lines)
    assert "host speaks 1.0, rig speaks 2.0" in str(err.value)
    assert len(lines) == 1 and "refused a host speaking protocol 1.0" in lines[0]


def test_the_serial_backend_refuses_host_side_injections_and_needs_a_port():
    factory = transport_factory("serial")
    with pytest.raises(ValueError, match="injected at the rig"):
        factory.create(SerialOptions(port="loop://"), LinkContext(inject=("stuck@5",)))
    with pytest.raises(ValueError, match="--port"):
        factory.create(SerialOptions(), LinkContext())


# -- CAN --------------------------------------------------------------------------------------


def _can(channel: str, **kw) -> CanTransport:
    return CanTransport({"interface": "virtual", "channel": channel}, period_s=1e-3,
                        watchdog_ms=WD_MS, **kw)


def test_can_host_arms_and_drives_a_rig_on_python_cans_virtual_bus():
    port = CanBusPort({"interface": "virtual", "channel": "wire-1"})
    with RigThread(port, watchdog_ms=WD_MS) as rig:
        t = _can("wire-1")
        t.open()
        t.arm()
        got = _frames(t, 45)
        assert len(got) == 45 and all(s.armed for s in got)
        assert t.where == "can virtual:wire-1 node 1"
        t.close()
        ep = rig.endpoint
    assert ep.commands_obeyed + ep.rig.sm.stale_commands >= 45 and ep.rig.sm.watchdog_trips == 0
    assert ep.controls["disarm"] == 1


def test_a_second_host_on_the_bus_is_refused_arm_and_the_first_run_goes_on():
    port = CanBusPort({"interface": "virtual", "channel": "wire-2"})
    with RigThread(port, watchdog_ms=WD_MS) as rig:
        a, b = _can("wire-2"), _can("wire-2")
        a.open()
        a.arm()
        assert len(_frames(a, 15)) == 15
        b.open()  # reading is allowed: the bus is shared
        with pytest.raises(TransportError) as err:
            b.arm()
        b.close()  # b never armed: it must not disarm a's session
        assert "refuses Arm: REFUSED, the rig is armed by another host" in str(err.value)
        assert "\n" not in str(err.value)
        after = _frames(a, 25)
        assert len(after) == 25 and all(s.armed for s in after)
        a.close()
        ep = rig.endpoint
    assert ep.controls["arm"] == 2 and ep.controls["disarm"] == 1
    assert ep.rig.sm.watchdog_trips == 0 and ep.rig.sm.faults == 0


def test_a_protocol_1_rig_on_can_is_recognised_by_its_crc():
    import can

    bus = can.Bus(interface="virtual", channel="wire-v1")
    stop = time.monotonic() + 1.0

    def v1_rig() -> None:  # protocol 1.x SensorFrames of node 1 (1.0's CRC), 1 kHz
        seq = 0
        while time.monotonic() < stop:
            arb = 4 << 6 | 1
            body = bytes((seq & 0xFF, 0x04, 0, 0, 0, 0, 0))
            bus.send(can.Message(arbitration_id=arb, is_extended_id=False,
                                 data=bytes((_v1_crc(arb, body),)) + body))
            seq += 1
            time.sleep(0.001)

    import threading

    th = threading.Thread(target=v1_rig, daemon=True)
    th.start()
    try:
        with pytest.raises(TransportOpenError) as err:
            _can("wire-v1").open()
    finally:
        th.join()
        bus.shutdown()
    assert "host speaks 2.0, rig speaks 1.x" in str(err.value)


def test_can_configuration_comes_from_python_cans_loader(monkeypatch, tmp_path):
    """CAN_* variables and the config file fill what the command line leaves open."""
    cfg = tmp_path / "can.ini"
    cfg.write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    with RigThread(CanBusPort({"interface": "virtual", "channel": "from-env"})):
        t = CanTransport({}, period_s=1e-3, config_path=str(cfg))
        t.open()
        assert t.config["interface"] == "virtual" and t.config["channel"] == "from-env"
        t.close()
    monkeypatch.delenv("CAN_CHANNEL")
    monkeypatch.setenv("CAN_INTERFACE", "")
    with pytest.raises(TransportOpenError, match="no interface"):
        CanTransport({}, period_s=1e-3, config_path=str(tmp_path / "none.ini")).open()


def test_extended_and_remote_frames_never_reach_the_controller():
    """An extended-id frame is dropped by the bus's id filter; a remote frame on one of the
    node's ids reaches the decoder, which refuses it (unknown_type)."""
    import can

    bus = can.Bus(interface="virtual", channel="wire-x")
    with RigThread(CanBusPort({"interface": "virtual", "channel": "wire-x"})):
        t = _can("wire-x")
        t.open()
        bus.send(can.Message(arbitration_id=4 << 6 | 1, is_extended_id=True, data=bytes(8)))
        bus.send(can.Message(arbitration_id=4 << 6 | 1, is_extended_id=False,
                             is_remote_frame=True, dlc=8))
        time.sleep(0.01)
        t._pump(0.01)
        t.close()
    bus.shutdown()
    assert t.stats.bad_frames == {"unknown_type": 1}


def test_a_rig_that_sends_nothing_after_setwatchdog_is_not_armed():
    """The rig answers the handshake and SetWatchdog but sends no frame and no Status page
    (silent from frame 0): the host cannot read the watchdog in force, so it refuses in one
    line before Arm (a failed Arm's Disarm: tests/test_rig_checks.py)."""
    with RigThread(SerialPort(None), watchdog_ms=WD_MS, inject={"silence": 0}) as rig:
        t = SerialTransport(rig.port.path, period_s=1e-3, watchdog_ms=WD_MS)
        t.open()
        with pytest.raises(TransportError, match="no Status page 3 or 5 within") as err:
            t.arm(timeout_s=0.02)
        assert "\n" not in str(err.value)
        t.close()
        ep = rig.endpoint
    assert ep.controls["arm"] == 0 and ep.controls["disarm"] == 0
    assert ep.rig.sm.state.name == "IDLE"


def test_a_latched_fault_is_cleared_on_request_and_the_rig_arms_again():
    with RigThread(SerialPort(None), watchdog_ms=WD_MS, inject={"rig-fault": 5}) as rig:
        t = SerialTransport(rig.port.path, period_s=1e-3, watchdog_ms=WD_MS)
        while rig.rig.frames <= 5:  # the rig latches its fault at its 5th frame
            time.sleep(0.005)
        info = t.open()
        assert info.status & STATUS_FAULTED and info.fault_code == Fault.BAD_STREAM
        with pytest.raises(TransportError, match="faulted.*bad stream"):
            t.arm()
        t.close()
        again = t.open(clear_fault=True)  # the status at connect, then ClearFault
        assert again.status & STATUS_FAULTED and again.fault_code == Fault.BAD_STREAM
        t.arm()
        got = _frames(t, 15)
        assert len(got) == 15 and all(s.armed and not s.faulted for s in got)
        t.close()
        ep = rig.endpoint
    assert ep.controls["clear_fault"] == 1 and ep.controls["arm"] == 2


# -- when a frame landed -------------------------------------------------------------------------
def _landings(frames: list[tuple[int, int]]) -> tuple[list[int], SerialTransport]:
    """Feed frames (rig time [us], host receipt [ns]) to a serial transport's frame handler,
    as its decoder would, armed; the landing time it estimates for each."""
    t = SerialTransport("loop://", period_s=1e-3)
    t.rx.running = True
    out = []
    for seq, (t_us, rx_ns) in enumerate(frames):
        t._on_frame(SensorFrame(seq & 0xFF, t_us & 0x3FFF, 0, 0, 0x5), rx_ns)
        out.append(t.rx.arrival_ns)
        t.rx.pending = False
    return out, t


def test_a_rig_that_paused_is_not_taken_for_frames_that_landed_long_ago():
    """An emulated rig pauses while its process stalls: its frames come 7 ms later against
    its own clock from then on. Three such frames and the estimate follows; before, each
    frame was dated 7 ms before it came for two windows of the latency estimate (400
    frames), and the loop waited half a period for a "newer" one every cycle."""
    base = 10_000_000_000
    frames = [(k * 1000, base + k * MS + 50_000) for k in range(300)]
    frames += [(k * 1000, base + k * MS + 7 * MS + 50_000) for k in range(300, 700)]
    landed, t = _landings(frames)
    assert all(landed[k] == frames[k][1] for k in range(300))
    assert [frames[k][1] - landed[k] for k in (300, 301)] == [7 * MS, 7 * MS]  # late, so far
    assert all(landed[k] == frames[k][1] for k in range(302, 700))  # the latency moved
    assert t.stats.late_frames == 2


def test_frames_queued_behind_a_host_stall_keep_their_landing_times():
    """The host did not read for 10 ms: ten frames received at once, each dated when it
    landed (its rig time plus the link's best latency), and the next ones on time again."""
    base = 10_000_000_000
    frames = [(k * 1000, base + k * MS + 50_000) for k in range(300)]
    burst = base + 310 * MS + 60_000
    frames += [(k * 1000, burst) for k in range(300, 310)]
    frames += [(k * 1000, base + k * MS + 50_000) for k in range(310, 400)]
    landed, _ = _landings(frames)
    assert landed[300:310] == [base + k * MS + 50_000 for k in range(300, 310)]
    assert all(landed[k] == frames[k][1] for k in range(310, 400))
