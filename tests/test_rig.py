"""The rig model: SPEC §5's state machine, the watchdog at its exact instant (asserted from
the rig's own record and the plant's trajectory), missed commands, latching, injections."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import protocol_scenario
import pytest

from firmware_protocol import PROTOCOL_VERSION_MAJOR, Fault, Opcode, Result, RigState
from maglev_hil.link.status import STATUS_ARMED, STATUS_FAULTED
from maglev_hil.plant import advance
from maglev_hil.rig import (
    HOST_KINDS,
    INJECTIONS,
    RIG_KINDS,
    Rig,
    RigStateMachine,
    describe_kinds,
    format_kinds,
    host_side,
    parse_injections,
    rig_side,
)
from maglev_hil.rig.state import NEVER, RIG_VERSION

MS = 1_000_000
OUR_VERSION = RIG_VERSION  # the host speaks the rig's version
IDLE, ARMED, FAULTED = RigState.IDLE, RigState.ARMED, RigState.FAULTED
OK, REFUSED = Result.OK, Result.REFUSED
WATCHDOG, ESTOP = int(Fault.WATCHDOG), int(Fault.ESTOP)


def _machine(state: str) -> RigStateMachine:
    """A machine at t = 0 in one of the named starting states."""
    sm = RigStateMachine()
    if state == "unconnected":
        return sm
    assert sm.get_version(OUR_VERSION, 0) is OK
    if state == "armed":
        assert sm.arm(0) is OK
    elif state == "faulted":
        assert sm.estop(0) is OK
    return sm


# (start, event, arg, result, state after, faults after): SPEC §5, "Rig", line by line
TRANSITIONS = [
    ("idle", "arm", None, OK, ARMED, 0),
    ("armed", "arm", None, OK, ARMED, 0),  # idempotent
    ("faulted", "arm", None, REFUSED, FAULTED, ESTOP),  # a fault is left only by ClearFault
    ("unconnected", "arm", None, Result.NOT_CONNECTED, IDLE, 0),
    ("idle", "arm", "sensor-invalid", REFUSED, IDLE, 0),
    ("armed", "disarm", None, OK, IDLE, 0),
    ("idle", "disarm", None, OK, IDLE, 0),  # idempotent
    ("faulted", "disarm", None, OK, FAULTED, ESTOP),  # stays FAULTED
    ("idle", "estop", None, OK, FAULTED, ESTOP),
    ("armed", "estop", None, OK, FAULTED, ESTOP),
    ("faulted", "estop", None, OK, FAULTED, ESTOP),
    ("faulted", "clear_fault", None, OK, IDLE, 0),
    ("idle", "clear_fault", None, OK, IDLE, 0),  # outside FAULTED: OK, no change
    ("armed", "clear_fault", None, OK, ARMED, 0),
    ("idle", "set_watchdog", 10, OK, IDLE, 0),
    ("idle", "set_watchdog", 2, OK, IDLE, 0),
    ("idle", "set_watchdog", 250, OK, IDLE, 0),
    ("idle", "set_watchdog", 1, Result.BAD_ARGUMENT, IDLE, 0),
    ("idle", "set_watchdog", 251, Result.BAD_ARGUMENT, IDLE, 0),
    ("armed", "set_watchdog", 10, REFUSED, ARMED, 0),  # only in IDLE
    ("faulted", "set_watchdog", 10, REFUSED, FAULTED, ESTOP),
    ("idle", "get_version", OUR_VERSION, OK, IDLE, 0),
    ("armed", "get_version", OUR_VERSION, OK, ARMED, 0),  # any state, no change
    ("idle", "get_version", (OUR_VERSION >> 8) + 1 << 8, Result.VERSION_MISMATCH, IDLE, 0),
]


@pytest.mark.parametrize("start, event, arg, result, state, faults", TRANSITIONS)
def test_state_machine_transitions_follow_spec(start, event, arg, result, state, faults):
    sm = _machine(start)
    if event == "arm":
        got = sm.arm(MS, sensor_valid=arg != "sensor-invalid")
    elif arg is None:
        got = getattr(sm, event)(MS)
    else:
        got = getattr(sm, event)(arg, MS)
    assert (got, sm.state, sm.faults) == (result, state, faults)
    if event == "set_watchdog":
        assert sm.watchdog_ms == (arg if result is OK else 5)


@pytest.mark.parametrize("major", [1, PROTOCOL_VERSION_MAJOR + 1])
def test_version_mismatch_leaves_the_rig_unconnected(major):
    sm = _machine("idle")
    assert sm.get_version(major << 8, 0) is Result.VERSION_MISMATCH
    assert sm.arm(0) is Result.NOT_CONNECTED
    assert sm.get_version(OUR_VERSION, 0) is OK and sm.arm(0) is OK


def test_control_dispatch_and_reply_values():
    sm = _machine("unconnected")
    assert sm.control(Opcode.GET_VERSION, OUR_VERSION, 0) == (OK, RIG_VERSION)
    assert sm.control(Opcode.SET_WATCHDOG, 20, 0) == (OK, 20)
    assert sm.control(Opcode.SET_WATCHDOG, 300, 0) == (Result.BAD_ARGUMENT, 20)
    assert sm.control(Opcode.ARM, 0, 0) == (Result.BAD_ARGUMENT, 0)  # tag 0
    assert sm.control(Opcode.ARM, 0x1234, 0) == (OK, sm.session) and sm.armed
    assert sm.session == 1 and sm.owner_tag == 0x1234  # boot epoch 0: the first is 1
    assert sm.control(Opcode.ARM, 0x1234, 0) == (OK, 1)  # the owner's retransmission
    assert sm.control(Opcode.ARM, 0x4321, 0) == (REFUSED, 0) and sm.session == 1
    assert sm.control(7, 0, 0) == (Result.UNSUPPORTED, 0) and sm.unsupported == 1
    assert sm.control(Opcode.ESTOP, 0, 0) == (OK, 0) and sm.state is FAULTED
    assert sm.session == 0 and sm.owner_tag == 0


def test_each_session_is_new_and_the_watchdog_setting_lasts_one_session():
    sm = _machine("idle")
    seen = []
    for k in range(300):
        if k == 5:
            assert sm.set_watchdog(40, 0) is OK
        assert sm.arm(0) is OK
        seen.append(sm.session)
        assert sm.watchdog_ms == (40 if k == 5 else 5)
        assert sm.disarm(0) is OK and sm.watchdog_ms == 5
    assert 0 not in seen and all(a != b for a, b in zip(seen, seen[1:], strict=False))
    assert len(set(seen[:251])) == 251  # 251 allowed values, in turn


@pytest.mark.parametrize("path", sorted(
    (Path(__file__).parent.parent / "firmware_protocol" / "scenarios").glob("*.txt")),
    ids=lambda p: p.stem)
def test_the_scripted_scenarios_step_by_step(path):
    """The scenario files the C state machine replays too (test_protocol_c.py compares the
    two, observation for observation)."""
    assert protocol_scenario.run(path).mismatches == []


def test_watchdog_trips_at_the_exact_instant_however_it_is_polled():
    for polls in ([], [3 * MS], [5 * MS, 6 * MS], list(range(0, 9 * MS, 100_000))):
        sm = _machine("armed")
        assert sm.command(1 * MS + 7)
        for t in polls:
            if t < 6 * MS + 7:
                sm.poll(t)
                assert sm.armed
        sm.poll(6 * MS + 6)
        assert sm.armed and sm.deadline_ns == 6 * MS + 7
        sm.poll(50 * MS)
        assert (sm.state, sm.faults, sm.trip_ns, sm.watchdog_trips) == (
            FAULTED, WATCHDOG, 6 * MS + 7, 1)
        assert sm.deadline_ns == NEVER


def test_time_never_runs_backwards():
    sm = _machine("armed")
    sm.poll(4 * MS)
    assert sm.command(1 * MS)  # taken as arriving at 4 ms
    assert sm.deadline_ns == 9 * MS


def test_only_fresh_commands_feed_the_watchdog():
    sm = RigStateMachine(20, connected=True)
    assert sm.frame(0) == 0 and sm.arm(0) is OK
    for k in range(1, 6):
        assert sm.frame(k * MS) == k
    assert sm.command(5 * MS, answers_seq=1)  # 4 frames behind: fresh
    assert sm.deadline_ns == 25 * MS
    assert not sm.command(6 * MS, answers_seq=0) and sm.stale_commands == 1
    assert not sm.command(6 * MS, answers_seq=6) and sm.stale_commands == 2  # never sent
    assert sm.deadline_ns == 25 * MS and sm.armed and sm.last_command == "stale"
    sm.poll(25 * MS)
    assert sm.state is FAULTED and sm.faults == WATCHDOG


def test_bad_stream_needs_eight_refused_frames_in_a_row():
    sm = _machine("armed")
    for _ in range(7):
        sm.refused(0)
    assert sm.command(0) and sm.armed  # an accepted frame ends the run
    for _ in range(7):
        sm.refused(0)
    assert sm.armed
    sm.refused(0)
    assert sm.state is FAULTED and sm.faults == int(Fault.BAD_STREAM) and sm.session == 0


def test_a_stale_or_overvoltage_command_is_not_obeyed_by_the_rig_model(plant_cfg):
    rig = _rig(plant_cfg, watchdog_ms=50, overvoltage_v=8.0)
    assert rig.arm(0) is OK and rig.sm.session == 1
    for k in range(6):
        rig.sample(k * MS)
    assert rig.command(0.5, 0.0, True, 5 * MS, answers_seq=5) and rig.u == 0.5
    assert not rig.command(0.9, 0.0, True, 5 * MS, answers_seq=0) and rig.u == 0.5  # stale
    assert not rig.command(0.9, 0.0, True, 5 * MS, answers_seq=0, from_ns=4 * MS)
    rig.sample(6 * MS)
    assert rig.u == 0.5 and rig.sm.stale_commands == 2
    assert not rig.command(9.0, 0.0, True, 6 * MS, answers_seq=6)  # beyond 8 V
    assert rig.sm.state is FAULTED and rig.sm.faults == int(Fault.OVERVOLTAGE)
    rig.sample(7 * MS)
    assert rig.u == 0.0


def test_fault_bits_are_validated():
    sm = _machine("idle")
    for bad in (0, 0x40, 0x80):
        with pytest.raises(ValueError):
            sm.fault(bad, 0)
    sm.fault(int(Fault.SENSOR_INVALID), 0)
    assert sm.state is FAULTED and sm.faults == int(Fault.SENSOR_INVALID)


# -- the rig model ------------------------------------------------------------------------------
def _rig(plant_cfg, **kw) -> Rig:
    rig = Rig(plant_cfg, **kw)
    assert rig.get_version(OUR_VERSION, 0) is OK
    return rig


def _rows(rig: Rig) -> dict[str, np.ndarray]:
    return rig.record.arrays()


def _adv(plant_cfg, x: tuple[float, float], u: float, dt: float, n: int) -> tuple[float, float]:
    """plant.advance on the support (the rig's rule), for offline trajectories."""
    x1, x2 = advance(x[0], x[1], u, dt, plant_cfg.params, n)
    floor = min(plant_cfg.x0[0], 0.0)
    return (floor, max(x2, 0.0)) if x1 < floor else (x1, x2)


def test_watchdog_cuts_the_coil_at_its_instant_record_and_trajectory(plant_cfg):
    """Commands every 1 ms until 10.3 ms, then none: the rig holds 0.5 V up to exactly
    10.3 + 5 ms and drives 0 V from that instant on, as its record and the plant show."""
    rig = _rig(plant_cfg)
    assert rig.arm(0) is OK
    u = 0.5
    for k in range(11):
        rig.sample(k * MS)
        rig.command(u, 0.0, True, k * MS)
    rig.command(u, 0.0, True, 10 * MS + 300_000)  # the last one: at 10.3 ms
    for k in range(11, 31):
        f = rig.sample(k * MS)
    trip = 15 * MS + 300_000
    assert rig.sm.trip_ns == trip and f.fault_code == WATCHDOG
    assert f.status & STATUS_FAULTED and not f.status & STATUS_ARMED
    r = _rows(rig)
    assert np.array_equal(r["frame"], np.arange(31))  # one row per frame, no stalls here
    before, after = r["t_ns"] < trip, r["t_ns"] >= trip
    before[0] = False  # frame 0 was sampled before the first command: 0 V
    assert np.all(r["upper_v"][before] == u) and np.all(r["upper_v"][after] == 0.0)
    assert np.all(r["state"][before] == ARMED) and np.all(r["state"][after] == FAULTED)
    assert np.all(r["faults"][after] == WATCHDOG)
    # the trajectory across the trip: held voltage up to 15.3 ms, 0 V after
    x = (r["x1_m"][15], r["x2_m"][15])
    assert x[0] > rig.floor_x1_m  # lifting
    cut = _adv(plant_cfg, _adv(plant_cfg, x, u, 0.3e-3, 2), 0.0, 0.7e-3, 3)
    assert (r["x1_m"][16], r["x2_m"][16]) == cut
    held = _adv(plant_cfg, x, u, 1e-3, 4)
    assert abs(held[1] - r["x2_m"][16]) > 1e-4  # without the cut it would differ


def test_a_host_stall_runs_the_rigs_own_cycles(plant_cfg):
    """Frames at 0..2 ms, then the host is silent until 12 ms: the rig's own 1 ms cycles in
    between count missed commands until the watchdog trips, each with a record row."""
    rig = _rig(plant_cfg)
    rig.arm(0)
    for k in range(3):
        rig.sample(k * MS)
        rig.command(0.3, 0.0, True, k * MS + 50_000)  # 50 us after each frame
    f = rig.sample(12 * MS)
    r = _rows(rig)
    silent = r["frame"] == -1
    assert r["t_ns"][silent].tolist() == [k * MS for k in range(3, 12)]
    trip = 2 * MS + 50_000 + 5 * MS
    assert rig.sm.trip_ns == trip
    assert rig.sm.missed_commands == 4  # cycles ending at 4..7 ms; at 8 ms it is FAULTED
    assert np.all(r["upper_v"][1:][r["t_ns"][1:] < trip] == 0.3)
    assert np.all(r["upper_v"][r["t_ns"] >= trip] == 0.0)
    assert f.fault_code == WATCHDOG and f.seq == 3


def test_missed_commands_count_cycles_without_a_command(plant_cfg):
    rig = _rig(plant_cfg, watchdog_ms=50)
    rig.arm(0)
    for k in range(20):
        rig.sample(k * MS)
        if k % 4 != 3:  # every fourth cycle without a command
            rig.command(0.1, 0.0, True, k * MS)
    rig.sample(20 * MS)
    assert rig.sm.missed_commands == 5 and rig.sm.armed  # cycles 3, 7, 11, 15, 19


def test_a_latched_fault_needs_clear_fault_then_arm(plant_cfg):
    rig = _rig(plant_cfg)
    rig.arm(0)
    rig.sample(0)
    rig.command(0.4, 0.0, True, 0)
    rig.sample(6 * MS)  # no command for 6 ms
    assert rig.sm.state is FAULTED and rig.u == 0.0
    assert not rig.command(0.4, 0.0, True, 6 * MS) and rig.u == 0.0  # ignored
    assert rig.arm(6 * MS) is REFUSED
    assert rig.clear_fault(7 * MS) is OK and rig.sm.state is IDLE and rig.sm.faults == 0
    rig.sample(7 * MS)
    assert not rig.command(0.4, 0.0, True, 7 * MS) and rig.u == 0.0  # IDLE: 0 V
    assert rig.arm(7 * MS) is OK
    assert rig.command(0.4, 0.0, True, 7 * MS) and rig.u == 0.4
    assert rig.sample(8 * MS).status & STATUS_ARMED


@pytest.mark.parametrize("event", ["disarm", "estop"])
def test_leaving_armed_puts_0_v_on_the_coil_at_that_instant(plant_cfg, event):
    rig = _rig(plant_cfg)
    rig.arm(0)
    rig.sample(0)
    rig.command(0.5, 0.0, True, 0)
    getattr(rig, event)(400_000)  # between two frames: effective at 0.4 ms
    rig.sample(1 * MS)
    ref = _rig(plant_cfg)
    ref.arm(0)
    ref.sample(0)
    ref.command(0.5, 0.0, True, 0)
    ref.advance_to(400_000)
    ref.command(0.0, 0.0, False, 400_000)
    ref.advance_to(1 * MS)
    assert rig.truth() == ref.truth() and rig.u == 0.0


def test_driver_bounds_enable_and_nan(plant_cfg):
    rig = _rig(plant_cfg, watchdog_ms=250)
    rig.arm(0)
    p = plant_cfg.params
    for v, enable, want in [(99.0, True, p.u_max), (-99.0, True, p.u_min), (1.5, False, 0.0),
                            (math.nan, True, 0.0), (2.0, True, 2.0)]:
        rig.command(v, 0.0, enable, 0)
        assert rig.u == want


def test_a_command_acts_from_its_own_instant_or_an_earlier_one(plant_cfg):
    """from_ns backdates the voltage (the virtual transport's zero-order hold); without it the
    voltage starts when the command arrives, and the plant is split there at the next sample."""
    late, held = _rig(plant_cfg), _rig(plant_cfg)
    for rig in (late, held):
        rig.arm(0)
        rig.sample(0)
    late.command(1.0, 0.0, True, 400_000)
    held.command(1.0, 0.0, True, 400_000, from_ns=0)
    late.sample(1 * MS)
    held.sample(1 * MS)
    x0 = plant_cfg.x0
    assert late.truth() == _adv(plant_cfg, _adv(plant_cfg, x0, 0.0, 0.4e-3, 2), 1.0, 0.6e-3, 3)
    assert held.truth() == _adv(plant_cfg, x0, 1.0, 1e-3, 4)
    assert late.truth() != held.truth()


def test_a_backdated_command_written_late_still_acts_from_its_instant(plant_cfg):
    """Written 3 ms after its frame (the rig ran two cycles meanwhile) and accepted: the
    voltage acts from the frame's instant, and the cycles it missed are counted."""
    rig = _rig(plant_cfg)
    rig.arm(0)
    rig.sample(0)
    assert rig.command(1.0, 0.0, True, 3 * MS, from_ns=0)
    rig.sample(4 * MS)
    r = _rows(rig)
    assert r["frame"].tolist() == [0, -1, -1, -1, 1] and r["upper_v"][1:].tolist() == [1.0] * 4
    assert rig.sm.missed_commands == 3  # the cycles ending at 1, 2 and 4 ms
    x = plant_cfg.x0
    for _ in range(4):
        x = _adv(plant_cfg, x, 1.0, 1e-3, 4)
    assert rig.truth() == x


def test_step_reproduces_the_sampled_data_step(plant_cfg):
    rig = _rig(plant_cfg)
    rig.arm(0)
    rig.sample(0)
    rig.command(0.7, 0.0, True, 0)
    rig.step()
    assert rig.t_ns == MS and rig.truth() == _adv(plant_cfg, plant_cfg.x0, 0.7, 1e-3, 4)


def test_record_is_a_ring_of_the_newest_rows_never_grown(plant_cfg):
    rig = _rig(plant_cfg, capacity=4)
    buf = rig.record.buf
    for k in range(9):
        rig.sample(k * MS)
    assert rig.record.buf is buf and rig.record.capacity == 4
    assert len(rig.record) == 4 and rig.record.n == 9 and rig.record.dropped == 5
    assert rig.record["t_ns"].tolist() == [k * MS for k in range(5, 9)]
    assert rig.summary()["cycles"] == 9


def test_summary(plant_cfg):
    rig = _rig(plant_cfg)
    rig.arm(0)
    rig.sample(0)
    rig.sample(6 * MS)
    s = rig.summary()
    assert s["state"] == "faulted" and s["fault_names"] == ["watchdog"]
    assert s["watchdog_trip_s"] == pytest.approx(5e-3) and s["watchdog_trips"] == 1
    assert s["frames"] == 2 and s["cycles"] == 7


# -- injections -------------------------------------------------------------------------------
def _run(plant_cfg, inject: dict[str, int] | None, n: int = 40, u: float = 0.3):
    """Frames of a rig commanded u every cycle, and the truth after each."""
    rig = _rig(plant_cfg, seed=7, inject=inject)
    rig.arm(0)
    out = []
    for k in range(n):
        f = rig.sample(k * MS)
        out.append(None if f is None else (f.seq, f.x1_m, f.status, f.fault_code))
        rig.command(u, 0.0, True, k * MS)
        out[-1] = (out[-1], rig.truth())
    return rig, out


def test_rig_disarm_gives_not_armed_frames_and_0_v(plant_cfg):
    rig, out = _run(plant_cfg, {"rig-disarm": 20})
    status = [f[2] for f, _ in out]
    assert all(s & STATUS_ARMED for s in status[:20])
    assert not any(s & (STATUS_ARMED | STATUS_FAULTED) for s in status[20:])
    r = _rows(rig)
    assert np.all(r["upper_v"][1:20] == 0.3) and np.all(r["upper_v"][20:] == 0.0)
    assert np.all(r["state"][20:] == IDLE)
    _, ref = _run(plant_cfg, None)
    assert out[:20] == ref[:20] and out[25][1] != ref[25][1]


def test_old_injections_behave_as_before(plant_cfg):
    _, ref = _run(plant_cfg, None)
    # sensor-nan: NaN, valid bit clear, the rig goes on driving (the host decides)
    _, out = _run(plant_cfg, {"sensor-nan": 10})
    assert out[:10] == ref[:10]
    assert all(math.isnan(f[1]) and f[2] == STATUS_ARMED for f, _ in out[10:])  # armed, not valid
    assert [t for _, t in out] == [t for _, t in ref]
    # stuck: the frame-10 reading repeats, the plant is untouched
    _, out = _run(plant_cfg, {"stuck": 10})
    assert all(f[1] == ref[10][0][1] for f, _ in out[10:]) and out[:11] == ref[:11]
    assert [t for _, t in out] == [t for _, t in ref]
    # silence: no frames from 10 on, the plant runs on under the commands
    _, out = _run(plant_cfg, {"silence": 10})
    assert all(f is None for f, _ in out[10:]) and out[:10] == ref[:10]
    assert [t for _, t in out] == [t for _, t in ref]
    # rig-fault: FAULTED with code BAD_STREAM from frame 10, 0 V
    rig, out = _run(plant_cfg, {"rig-fault": 10})
    assert all(f[2] & STATUS_FAULTED and f[3] == Fault.BAD_STREAM for f, _ in out[10:])
    assert out[:10] == ref[:10]
    assert np.all(_rows(rig)["upper_v"][10:] == 0.0)
    # knock: the disc at +15 mm and at rest at frame 10, read there
    rig, out = _run(plant_cfg, {"knock": 10})
    assert out[:10] == ref[:10] and abs(out[10][0][1] - 0.015) < 1e-4
    assert _rows(rig)["x1_m"][10] == 0.015 and _rows(rig)["x2_m"][10] == 0.0


def test_a_rig_fault_before_arming_refuses_the_arm(plant_cfg):
    rig = _rig(plant_cfg, inject={"rig-fault": 0})
    rig.sample(0)
    assert rig.arm(0) is REFUSED


def test_host_side_injections_are_ignored_by_the_rig(plant_cfg):
    rig, out = _run(plant_cfg, {"host-stall": 3, "controller-nan": 4})
    _, ref = _run(plant_cfg, None)
    assert out == ref and rig.inject == {}
    with pytest.raises(ValueError, match="unknown injection kind"):
        Rig(plant_cfg, inject={"melt": 3})


def test_injection_table_lists_every_kind_once_with_its_side():
    names = [k.name for k in INJECTIONS]
    assert names == ["sensor-nan", "stuck", "silence", "rig-fault", "knock", "rig-disarm",
                     "host-stall", "controller-nan", "controller-blowup"]
    assert set(names) == RIG_KINDS | HOST_KINDS and not RIG_KINDS & HOST_KINDS
    assert {"host-stall", "controller-nan", "controller-blowup"} == HOST_KINDS
    assert format_kinds() == ", ".join(names)
    assert len(describe_kinds().splitlines()) == len(names)


def test_parse_injections():
    got = parse_injections(["stuck@5", "knock@9", "host-stall@500"], n_frames=1000)
    assert got == {"stuck": 5, "knock": 9, "host-stall": 500}
    assert rig_side(got) == {"stuck": 5, "knock": 9} and host_side(got) == {"host-stall": 500}
    assert parse_injections(["rig-disarm@99999"]) == {"rig-disarm": 99999}  # no run length


@pytest.mark.parametrize("spec, why", [
    ("melt@3", "unknown kind 'melt'"),
    ("stuck", "expected KIND@N"),
    ("stuck@", "expected KIND@N"),
    ("stuck@x", "expected KIND@N"),
    ("stuck@-1", "expected KIND@N"),
    ("stuck@1.5", "expected KIND@N"),
    ("stuck@\u00b2", "expected KIND@N"),  # a Unicode digit
    ("@3", "expected KIND@N"),
    ("Stuck@3", "expected KIND@N"),
    ("stuck@1000", "frame 1000 is past the end of the run (frames 0..999)"),
    ("rig-disarm@5000", "past the end of the run"),
    ("x" * 5000, "expected KIND@N"),
])
def test_parse_injections_refuses_in_one_line_listing_every_kind(spec, why):
    with pytest.raises(ValueError) as info:
        parse_injections([spec], n_frames=1000)
    msg = str(info.value)
    assert why in msg and "\n" not in msg and len(msg) < 300
    assert msg.startswith("bad injection ") and msg.endswith(f"(kinds: {format_kinds()})")


def test_parse_injections_refuses_a_kind_given_twice():
    with pytest.raises(ValueError, match="stuck given twice"):
        parse_injections(["stuck@5", "stuck@9"])
