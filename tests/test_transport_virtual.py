"""The transport interface and the virtual transport over the rig model: lifecycle, frames,
stats, the rig's clock, its watchdog and injections seen through the link."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from firmware_protocol import Fault, RigState
from maglev_hil.config import CONFIG_DIR, load_controller
from maglev_hil.link.status import STATUS_UPPER_VALID
from maglev_hil.link.watchdog import watchdog_ms_for
from maglev_hil.sim import RunSpec, simulate
from maglev_hil.transport import (
    PROTOCOL_VERSION,
    LinkContext,
    TransportClosedError,
    TransportError,
    UnknownTransportError,
    create_transport,
    make_drive,
)
from maglev_hil.transport.virtual import VirtualOptions, VirtualTransport

WATCHDOG = int(Fault.WATCHDOG)


def _virtual(plant_cfg, period_s: float = 1e-3, inject: tuple[str, ...] = (),
             **kw) -> VirtualTransport:
    """The virtual rig as the main job builds it: its factory, its options, the run's
    context."""
    t = create_transport("virtual", VirtualOptions(**kw),
                         LinkContext(period_s, plant_cfg, inject))
    assert isinstance(t, VirtualTransport)
    return t


def test_registry_unknown_name_is_a_usage_error():
    with pytest.raises(UnknownTransportError, match="unknown transport 'serial9'.*virtual"):
        create_transport("serial9", VirtualOptions(), LinkContext())


def test_closed_transport_refuses_io_and_close_is_idempotent(plant_cfg):
    t = _virtual(plant_cfg, free_run=True)
    with pytest.raises(TransportClosedError):
        t.read(0)
    info = t.open()
    assert info.protocol_version == PROTOCOL_VERSION
    t.close()
    t.close()
    with pytest.raises(TransportClosedError):
        t.write(make_drive(0, 1.0))


def test_context_manager_closes(plant_cfg):
    with _virtual(plant_cfg, free_run=True) as t:
        assert t.read(0) is not None
    with pytest.raises(TransportClosedError):
        t.read(0)


def test_frames_carry_seq_rig_time_and_status(plant_cfg):
    with _virtual(plant_cfg, free_run=True) as t:
        f0 = t.read(0)
        assert f0 is not None and not f0.armed and f0.sensor_valid and not f0.faulted
        t.arm()
        t.write(make_drive(f0.seq, 0.5))
        f1 = t.read(0)
        assert f1 is not None and f1.armed
        assert (f0.seq, f1.seq) == (0, 1)
        assert (f0.rig_time_us, f1.rig_time_us) == (0, 1000)
        assert t.stats.frames_in == 2 and t.stats.frames_out == 1
        assert t.stats.rtt_count == 1


def test_unarmed_or_disabled_commands_do_not_drive_the_coil(plant_cfg):
    """The disc stays on its support: 0 V unless armed and enabled."""
    with _virtual(plant_cfg, free_run=True) as t:
        f = t.read(0)
        t.write(make_drive(f.seq, 8.0))  # not armed
        t.read(0)
        t.arm()
        for _ in range(20):  # a disabled command every cycle (it feeds the watchdog)
            f = t.read(0)
            t.write(make_drive(f.seq, 8.0, enable=False))
        assert t.x1 == plant_cfg.x0[0] and t.u == 0.0 and f.armed
        t.write(make_drive(f.seq, 8.0))
        t.read(0)
        t.write(make_drive(f.seq + 1, 8.0))
        t.read(0)
        assert t.x1 > plant_cfg.x0[0]  # now it lifts


def test_free_run_reproduces_the_sampled_simulator(plant_cfg):
    """The same SimulatedSensor and plant.advance: the same sequence, bit for bit."""
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    rec = simulate(plant_cfg, cc, RunSpec(duration_s=0.3, seed=3))
    with _virtual(plant_cfg, free_run=True, seed=3) as t:
        t.arm()
        for k in range(len(rec.t) - 1):
            f = t.read(0)
            assert f.x1_m == rec.y[k]
            assert t.truth() == (rec.x1[k], rec.x2[k])
            t.write(make_drive(f.seq, float(rec.u[k])))


def test_real_time_advances_by_elapsed_time(plant_cfg):
    """A late read costs plant time: the rig clock follows the wall clock from the first read
    (rig time 0), not the cycles; what happens before it happens at rig time 0."""
    with _virtual(plant_cfg) as t:
        time.sleep(0.01)  # connected, not yet read: the rig's clock has not started
        assert t.read(0).rig_time_us == 0
        time.sleep(0.02)
        f = t.read(0)
        assert f.rig_time_us >= 19_000
        assert t.rig.record.n > 2  # the rig ran its own cycles meanwhile


def test_repeated_frames_count_as_missing_and_gaps_as_lost(plant_cfg):
    with _virtual(plant_cfg, free_run=True, inject=("silence@2",)) as t:
        assert t.read(0) is not None and t.read(0) is not None
        assert t.read(0) is None and t.read(0) is None
        assert t.stats.missing_frames == 2


def test_injection_specs_are_validated(plant_cfg):
    t = _virtual(plant_cfg, inject=("stuck@5", "knock@9", "host-stall@3"))
    assert t.rig.inject == {"stuck": 5, "knock": 9}  # the host-side one is not the rig's
    for bad in ("stuck", "stuck@x", "melt@3"):
        with pytest.raises(ValueError, match="bad injection"):
            _virtual(plant_cfg, inject=(bad,))


def test_injected_nan_and_rig_fault(plant_cfg):
    with _virtual(plant_cfg, free_run=True, inject=("sensor-nan@1", "rig-fault@2")) as t:
        assert math.isfinite(t.read(0).x1_m)
        f1 = t.read(0)
        assert math.isnan(f1.x1_m) and not f1.sensor_valid and not f1.faulted
        f2 = t.read(0)
        assert f2.faulted and f2.fault_code == Fault.BAD_STREAM
        with pytest.raises(TransportError, match="fault"):
            t.arm()


@pytest.mark.parametrize("model_latency", [False, True])
def test_when_a_command_takes_effect(plant_cfg, model_latency):
    """Default: from the sample instant of the frame it answers (the simulator's hold);
    with model_latency: from the moment it is written, so a slow host costs travel."""
    t = _virtual(plant_cfg, model_latency=model_latency)
    t.open()
    t.rig.set_watchdog(250, 0)  # this slow host is the point here, not the watchdog
    t.arm()
    f0 = t.read(0)
    time.sleep(0.010)  # a slow host: >= 10 ms between the sample and the command
    t.write(make_drive(f0.seq, 0.02, True))
    time.sleep(0.001)
    t.read(0)
    # From rest at x0 under 0.02 V the disc moves (plant.advance, measured) 14 um in 1 ms,
    # 835 um in 8 ms, 1.53 mm in 11 ms, and only further with time. Held from the sample it
    # acts >= 11 ms: > 1.53 mm. From the write it acts 1 ms plus the sleep's overrun: under
    # 1 mm as long as that overrun stays below ~8 ms. A sleep is never short, so the
    # threshold of 1 mm separates the two with ~8 ms of slack for a loaded host.
    moved = t.x1 - plant_cfg.x0[0]
    if model_latency:
        assert 0.0 < moved < 1e-3
    else:
        assert moved > 1e-3
    t.close()


def test_the_support_is_never_above_the_set_point(plant_cfg):
    """A plant config starting the disc above x1 = 0 puts the floor at 0, not at x0: the
    unpowered disc falls to the set point's height and rests there."""
    above = dataclasses.replace(plant_cfg, x0=(2e-3, 0.0))
    with _virtual(above, free_run=True) as t:
        assert t.floor_x1_m == 0.0
        for _ in range(200):
            t.read(0)
        assert t.x1 == 0.0 and t.x2 == 0.0
    with _virtual(plant_cfg, free_run=True) as t:  # below the set point: the floor is x0
        assert t.floor_x1_m == plant_cfg.x0[0] < 0.0


def test_frames_carry_the_rigs_state_and_the_rig_is_exposed(plant_cfg):
    t = _virtual(plant_cfg, free_run=True)
    info = t.open()
    with t:
        assert info.status == STATUS_UPPER_VALID and t.rig.sm.connected  # valid, not armed
        t.arm()
        f = t.read(0)
        t.write(make_drive(f.seq, 0.2))
        t.read(0)
        r = t.rig.record
        assert len(r) == 2 and r["state"].tolist() == [RigState.ARMED] * 2
        assert r["upper_v"].tolist() == [0.0, 0.2]  # frame 1 under frame 0's command


def test_watchdog_in_free_run_a_host_that_stops_writing(plant_cfg):
    """Enforcing, free-run: each read is 1 ms of rig time; no command after frame 1's
    (written at 1 ms): frames 2..5 are ARMED (3 missed commands: the cycles ending at 3, 4,
    5 ms), frame 6 (at 6 ms) is FAULTED with WATCHDOG."""
    t = VirtualTransport(plant_cfg, free_run=True, watchdog="enforce")
    with t:
        t.arm()
        for _ in range(2):
            f = t.read(0)
            t.write(make_drive(f.seq, 0.5))
        frames = [t.read(0) for _ in range(5)]
        assert [f.armed for f in frames] == [True] * 4 + [False]
        assert frames[-1].faulted and frames[-1].fault_code == WATCHDOG
        assert t.rig.sm.trip_ns == 6_000_000 and t.rig.sm.missed_commands == 3
        r = t.rig.record
        assert r["upper_v"].tolist() == [0.0] + [0.5] * 5 + [0.0]
        t.write(make_drive(6, 0.5))  # too late: ignored, and the rig stays latched
        t.read(0)
        assert t.u == 0.0
        with pytest.raises(TransportError, match=r"rig watchdog tripped.*fault code 0x01"):
            t.arm()
        assert t.rig.summary()["watchdog"] == "enforce"


def test_an_observing_watchdog_counts_a_silence_and_holds_the_voltage(plant_cfg):
    """The default: the same silence (last command at 1 ms, the next at 8 ms) is one host
    stall of exactly 7 ms; the rig stays ARMED, the coil holds 0.5 V through it, nothing is
    latched, and the run goes on."""
    with _virtual(plant_cfg, free_run=True) as t:
        t.arm()
        for _ in range(2):
            f = t.read(0)
            t.write(make_drive(f.seq, 0.5))
        frames = [t.read(0) for _ in range(7)]
        assert all(f.armed and not f.faulted for f in frames)
        t.write(make_drive(frames[-1].seq, 0.3))  # at 8 ms
        f = t.read(0)
        t.write(make_drive(f.seq, 0.3))
        sm = t.rig.sm
        assert sm.state is RigState.ARMED and sm.faults == 0 and sm.watchdog_trips == 0
        assert t.rig.record["upper_v"].tolist() == [0.0] + [0.5] * 8 + [0.3]
        stalls = t.rig.summary()["host_stalls"]
        assert stalls["count"] == 1 and stalls["longest_ms"] == 7.0
        assert stalls["first"] == [{"at_s": 0.001, "rig_cycle": 1, "silence_ms": 7.0}]
        assert stalls["message"] == ("1 host stall longer than the rig's 5 ms watchdog "
                                     "(longest 7.0 ms): a physical rig would have cut the coils")
        # a silence that the session's end cuts short is counted too
        for _ in range(6):
            t.read(0)
        t.close()
        assert t.rig.summary()["host_stalls"]["count"] == 2
        assert sm.state is RigState.IDLE


def test_a_silence_shorter_than_the_watchdog_is_no_stall(plant_cfg):
    with _virtual(plant_cfg, free_run=True) as t:
        t.arm()
        f = t.read(0)
        t.write(make_drive(f.seq, 0.5))  # at 0 ms
        for _ in range(4):
            f = t.read(0)
        t.write(make_drive(f.seq, 0.5))  # at 4 ms: 4 ms of silence
        assert t.rig.summary()["host_stalls"]["count"] == 0


def test_watchdog_a_host_that_stalls_in_real_time(plant_cfg):
    """A drill (the watchdog acts from frame 1; before it, a stall of the machine would only
    be counted): a 20 ms stall between read and write; the next read integrates under the
    held voltage up to the deadline and at 0 V after; the frame is FAULTED with WATCHDOG."""
    with VirtualTransport(plant_cfg, drill_at=1) as t:
        t.arm()
        f = t.read(0)
        t.write(make_drive(f.seq, 0.4))
        f = t.read(0)  # frame 1: from here the watchdog acts
        deadline = t.rig.sm.deadline_ns
        assert t.rig.sm.watchdog_acts and f.armed
        time.sleep(0.020)  # the host stalls in the cycle: its write comes 20 ms late
        t.write(make_drive(f.seq, 0.4))
        f2 = t.read(0)
    sm = t.rig.sm
    assert f2.faulted and not f2.armed and f2.fault_code == WATCHDOG
    assert sm.state is RigState.FAULTED and sm.trip_ns == deadline
    r = t.rig.record.arrays()
    after = r["t_ns"] >= sm.trip_ns
    assert np.all(r["upper_v"][after] == 0.0) and np.all(r["state"][after] == RigState.FAULTED)
    assert np.all(r["upper_v"][1:][~after[1:]] == 0.4)
    assert np.any(r["frame"] == -1)  # the rig ran its own 1 ms cycles during the stall


def test_rig_disarm_through_the_link(plant_cfg):
    with _virtual(plant_cfg, free_run=True, inject=("rig-disarm@30",)) as t:
        t.arm()
        seen = []
        for _ in range(40):
            f = t.read(0)
            seen.append(f.armed)
            t.write(make_drive(f.seq, 0.5))
        assert seen == [True] * 30 + [False] * 10 and t.u == 0.0
        assert np.all(t.rig.record["upper_v"][30:] == 0.0)


def test_watchdog_fits_the_frame_period(plant_cfg):
    assert watchdog_ms_for(1e-3) == 5 and watchdog_ms_for(2.5e-3) == 5
    assert watchdog_ms_for(1e-2) == 20 and watchdog_ms_for(1.0) == 250
    assert _virtual(plant_cfg, period_s=1e-2).rig.sm.watchdog_ms == 20
    assert VirtualTransport(plant_cfg, watchdog_ms=100).rig.sm.watchdog_ms == 100
