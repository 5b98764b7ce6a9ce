"""Scheduler (absolute deadlines, skip-on-overrun), timing record, recorder, the cycle."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from maglev_hil import records
from maglev_hil.config import CONFIG_DIR, load_controller
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.control.estimators import DirtyDerivative, KalmanEstimator
from maglev_hil.control.ppi import Predictor
from maglev_hil.logging import Recorder, sink_for_path
from maglev_hil.loop import ControlLoop, TimingRecord
from maglev_hil.plant import PlantParams, hold_input, input_gain_at
from maglev_hil.records import FLAG_FINAL, FLAG_FRAME
from maglev_hil.safety import SafetyConfig, Supervisor
from maglev_hil.scheduler import Scheduler
from maglev_hil.sim import RunSpec, simulate
from maglev_hil.transport import LinkContext, LinkLostError, create_transport
from maglev_hil.transport.virtual import VirtualOptions, VirtualTransport

PERIOD_NS = 1_000_000


class Rows:
    """The loop's `push` for tests: keeps every row in memory (the logging process's
    hand-off is tested on its own below)."""

    def __init__(self) -> None:
        self._rows: list[tuple] = []

    def __call__(self, *row: object) -> bool:
        self._rows.append(row)
        return True

    def array(self) -> np.ndarray:
        out = records.empty(len(self._rows))
        for i, r in enumerate(self._rows):
            out[i] = r
        return out


def _row(i: int) -> tuple:
    return (i, i, 0.0, *([0.0] * 8), 0, 0, 0, True, 0, 1)


class FakeClock:
    """A monotonic clock in ns for the Scheduler: each reading advances it by `tick` (so the
    final spin ends), `sleep` advances it by exactly the time asked, `work` by a cycle's."""

    def __init__(self, start: int = 10 * PERIOD_NS, tick: int = 1_000) -> None:
        self.now = start
        self.tick = tick
        self.slept: list[float] = []

    def __call__(self) -> int:
        self.now += self.tick
        return self.now

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.now += int(s * 1e9)

    def work(self, ns: int) -> None:
        self.now += ns


def _fake_scheduler(spin_ns: int = 200_000) -> tuple[Scheduler, FakeClock]:
    clk = FakeClock()
    s = Scheduler(PERIOD_NS, spin_ns, clock=clk, sleep=clk.sleep)
    s.start()
    return s, clk


def test_deadlines_are_absolute_and_do_not_drift():
    s, clk = _fake_scheduler()
    deadlines = []
    for i in range(30):
        wake, d, skipped = s.wait()
        assert skipped == 0 and d <= wake < d + 2 * clk.tick  # woke on time, by spinning
        deadlines.append(d)
        clk.work((i % 7) * 100_000)  # work that varies (0..0.6 ms) would shift relative sleeps
    assert np.all(np.diff(deadlines) == PERIOD_NS)
    assert deadlines[0] == s.t0 and s.deadline_misses == 0 and s.slot == 30
    # it slept until spin_ns before each deadline rather than spinning the whole period
    assert all(0.0 < x <= (PERIOD_NS - 200_000) * 1e-9 + 1e-12 for x in clk.slept)


def test_overrun_skips_the_missed_slots_and_counts_one_miss():
    s, clk = _fake_scheduler()
    _, d0, _ = s.wait()
    clk.work(3_500_000)  # a cycle that takes 3.5 periods: d0+T, d0+2T, d0+3T pass
    wake, d1, skipped = s.wait()
    assert skipped == 3  # skipped, not run late
    assert d1 - d0 == 4 * PERIOD_NS and wake >= d1
    assert s.deadline_misses == 1 and s.skipped_cycles == 3
    _, d2, skipped2 = s.wait()  # and no burst of catch-up cycles afterwards
    assert d2 - d1 == PERIOD_NS and skipped2 == 0 and s.slot == 6


def test_a_wake_up_later_than_a_period_is_one_deadline_miss():
    """A sleep that comes back 5.2 ms late (the host stalled in it) is a miss on that
    wake-up; the slots it skips afterwards are the same event, not a second miss. A wake-up
    late by less than a period is no miss."""
    s, clk = _fake_scheduler()
    s.wait()
    s.sleep = lambda x: (clk.sleep(x), clk.work(5_200_000))[0]
    wake, d, _ = s.wait()
    assert wake - d > 5_000_000 and s.deadline_misses == 1 and s.skipped_cycles == 0
    s.sleep = clk.sleep
    _, _, skipped = s.wait()  # the next deadlines passed during the stall: skipped
    assert skipped == 5 and s.deadline_misses == 1 and s.skipped_cycles == 5
    s.sleep = lambda x: (clk.sleep(x), clk.work(900_000))[0]
    wake, d, _ = s.wait()
    assert 0 < wake - d < PERIOD_NS and s.deadline_misses == 1


def test_a_stall_into_the_end_is_capped_and_not_slept_on():
    """With the end slot, an overrun past the end counts only the slots up to the end and
    returns at once: the final safe command is not held back until a deadline after it."""
    s, clk = _fake_scheduler()
    for _ in range(8):
        s.wait(10)
    clk.work(50 * PERIOD_NS)  # slot 7 stalls far past the end of a 10-slot run
    n_sleeps = len(clk.slept)
    before = clk.now
    wake, d, skipped = s.wait(10)
    assert skipped == 2  # slots 8 and 9, not the ~50 whose deadlines passed
    assert d == s.t0 + 10 * PERIOD_NS and s.slot == 10
    assert len(clk.slept) == n_sleeps and wake - before <= clk.tick  # no sleep, no spin
    assert 8 + s.skipped_cycles == 10 and s.deadline_misses == 1
    # an overrun that ends before the last slot still runs it
    s, clk = _fake_scheduler()
    for _ in range(8):
        s.wait(10)
    clk.work(int(1.5 * PERIOD_NS))
    _, d, skipped = s.wait(10)
    assert skipped == 1 and d == s.t0 + 9 * PERIOD_NS and s.slot == 10


def test_timing_summary_has_the_documented_keys():
    tm = TimingRecord(10, PERIOD_NS)
    tm.interval_ns[:5] = [PERIOD_NS, PERIOD_NS + 2000, PERIOD_NS - 1000, PERIOD_NS, PERIOD_NS]
    tm.compute_ns[:5] = [10_000, 20_000, 30_000, 40_000, 50_000]
    tm.n = 5
    s = tm.summary(1, 2)
    assert (s["cycles"], s["deadline_misses"], s["skipped_cycles"]) == (5, 1, 2)
    assert set(s["period_error_us"]) == {"p50", "p99", "p999", "max"}
    assert set(s["compute_us"]) == {"p50", "p99", "max"}
    assert s["period_error_us"]["max"] == pytest.approx(2.0)
    assert s["compute_us"]["p50"] == pytest.approx(30.0)


def test_recorder_hands_over_every_row_in_order_across_ring_wraps(tmp_path):
    """Through shared memory to the logging process and back, and into a file it writes."""
    rec = Recorder([sink_for_path(tmp_path / "log.npz")], ring_rows=64,
                   drain_interval_s=0.001)
    n = 1000
    for i in range(n):
        while not rec.push(*_row(i)):
            time.sleep(0.0005)  # the loop would drop instead; the test waits to see all rows
    res = rec.close({"timing_x": np.arange(3)})
    assert res.error is None and res.pushed == res.taken == n  # (dropped: the retries)
    assert np.array_equal(res.rows["cycle"], np.arange(n))
    assert np.array_equal(records.load(tmp_path / "log.npz"), res.rows)
    with np.load(tmp_path / "log.npz") as d:
        assert d["timing_x"].tolist() == [0, 1, 2] and d["cycle"].dtype == np.int64


def test_recorder_never_blocks_a_full_ring_drops_and_counts():
    """The logging process held (SIGSTOP): the ring fills, pushes return at once, counted."""
    rec = Recorder([], ring_rows=8, drain_interval_s=0.001)
    time.sleep(0.05)
    os.kill(rec.pid, signal.SIGSTOP)
    try:
        results = [rec.push(*_row(i)) for i in range(12)]
    finally:
        os.kill(rec.pid, signal.SIGCONT)
    assert results == [True] * 8 + [False] * 4 and rec.dropped == 4
    res = rec.close()
    assert res.rows.shape == (8,) and res.dropped == 4 and res.lost == 4


def test_a_dead_logging_process_costs_rows_not_the_run():
    """The child killed mid-run: pushing goes on (full ring: counted), close() reports it."""
    rec = Recorder([], ring_rows=16, drain_interval_s=0.001)
    for i in range(10):
        rec.push(*_row(i))
    time.sleep(0.05)  # taken by the child
    os.kill(rec.pid, signal.SIGKILL)
    time.sleep(0.05)
    ok = [rec.push(*_row(i)) for i in range(10, 40)]
    assert ok.count(True) == 16 and ok.count(False) == 14
    res = rec.close()
    assert res.rows is None and "died (signal 9)" in res.error
    assert res.taken == 10 and res.lost == 30


def _loop(plant_cfg, name: str, n: int, seed: int = 0) -> tuple[ControlLoop, Rows]:
    cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
    tr = create_transport("virtual", VirtualOptions(seed=seed, free_run=True),
                          LinkContext(plant=plant_cfg))
    tr.open()
    tr.arm()
    mem = Rows()
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       Supervisor(SafetyConfig()), mem, 1e-3, n, free_run=True)
    return loop, mem


@pytest.mark.parametrize("name", ["ppi", "ft_ppi_experiment"])
def test_free_run_loop_matches_the_sampled_simulator(plant_cfg, name):
    """The loop's cycle is the simulator's sample: same commands, same true states."""
    loop, mem = _loop(plant_cfg, name, 1500, seed=5)
    res = loop.run()
    loop.transport.close()
    assert res.stopped_by == "completed" and res.cycles == 1500
    cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
    sim = simulate(plant_cfg, cc, RunSpec(duration_s=1.5, seed=5))
    rows = mem.array()
    used = rows[rows["flags"] == FLAG_FRAME]
    assert np.array_equal(used["u_cmd_v"], sim.u[:1500])
    assert np.array_equal(used["x1_true_m"], sim.x1[:1500])
    assert np.array_equal(used["z"], sim.z[:1500])
    assert rows[-1]["flags"] == FLAG_FINAL and rows[-1]["u_cmd_v"] == 0.0


def test_stop_request_ends_the_run_with_the_safe_command(plant_cfg):
    loop, mem = _loop(plant_cfg, "ppi", 10_000)
    read = loop.transport.read
    seen = [0]

    def read_then_maybe_stop(deadline_ns: int, now_ns: int = 0):
        seen[0] += 1
        if seen[0] > 400:
            loop.request_stop("test")
        return read(deadline_ns, now_ns)

    loop.transport.read = read_then_maybe_stop
    res = loop.run()
    assert res.stopped_by == "signal" and res.cycles == 401 and res.slots == 401
    last = loop.transport.last_command
    assert last is not None and not last.enable and last.upper_v == 0.0
    loop.transport.close()


@pytest.mark.parametrize("inject, first", [("stuck@500", 500), ("knock@300", 300)])
def test_free_run_slots_count_the_cycles_when_a_fault_stops_it(plant_cfg, inject, first):
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = create_transport("virtual", VirtualOptions(free_run=True),
                          LinkContext(plant=plant_cfg, inject=(inject,)))
    tr.open()
    tr.arm()
    sup = Supervisor(SafetyConfig())
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       sup, Rows(), 1e-3, 2000, free_run=True)
    res = loop.run()
    tr.close()
    assert res.stopped_by == "fault" and sup.fault is not None and sup.fault.cycle >= first
    cycles = sup.fault.cycle + 1  # a count, not the last index
    assert (res.cycles, res.slots) == (cycles, cycles)


class _Recording:
    """An estimator wrapper that records the `steps` the loop passes."""

    def __init__(self, inner) -> None:
        self.inner, self.steps = inner, []

    def update(self, y_m: float, u_prev: float, steps: int = 1):
        self.steps.append(steps)
        return self.inner.update(y_m, u_prev, steps)


def test_free_run_ignores_host_time_and_tells_the_estimator_about_gaps(plant_cfg):
    """A host pause longer than max_frame_age_s does not make a free-run frame stale; frames
    that do not arrive make the next estimate cover every period since the last one."""
    loop, mem = _loop(plant_cfg, "ppi", 60)
    est = loop.estimator = _Recording(loop.estimator)
    read = loop.transport.read
    calls = [0]

    def read_with_pause_and_drops(deadline_ns: int, now_ns: int = 0):
        i = calls[0]
        calls[0] += 1
        f = read(deadline_ns, now_ns)
        if i == 10:  # the frame is stamped at read; then the host pauses 5 ms (> 3 ms)
            time.sleep(0.005)
        return None if i in (20, 21) else f

    loop.transport.read = read_with_pause_and_drops
    res = loop.run()
    loop.transport.close()
    assert res.stopped_by == "completed" and loop.supervisor.stale_frames == 0
    flags = mem.array()[:-1]["flags"]
    assert np.flatnonzero(flags != FLAG_FRAME).tolist() == [20, 21]
    assert len(est.steps) == 58 and est.steps[20] == 3  # cycle 22: 3 periods after cycle 19
    assert set(est.steps[:20] + est.steps[21:]) == {1}


def test_a_stale_frame_is_logged_as_not_used(plant_cfg, resting_rig_cfg):
    """Real time: a frame older than max_frame_age_s when the loop gets it is not used (the
    command is held) and its row does not carry FLAG_FRAME."""
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    # the test's own stall is no rig fault; the disc rests (no stall can throw it)
    tr = VirtualTransport(plant_cfg, watchdog_ms=250, rig_plant=resting_rig_cfg)
    tr.open()
    tr.arm()
    mem = Rows()
    est = _Recording(build_estimator(cc, plant_cfg))
    # an age limit no host hiccup reaches, and a stall far beyond it (the test's own)
    sup = Supervisor(SafetyConfig(max_frame_age_s=0.03))
    loop = ControlLoop(tr, est, build_controller(cc, plant_cfg), sup, mem,
                       1e-3, 200)
    read = tr.read
    calls = [0]

    def read_then_stall(deadline_ns: int, now_ns: int = 0):
        f = read(deadline_ns, now_ns)
        calls[0] += 1
        if calls[0] == 11:
            time.sleep(0.05)  # the frame is >= 50 ms old when the loop gets it
        return f

    tr.read = read_then_stall
    res = loop.run()
    tr.close()
    rows = mem.array()[:-1]
    assert loop.supervisor.stale_frames == 1 and res.stopped_by == "completed"
    stale = rows[10]
    assert stale["flags"] == 0 and np.isnan(stale["x1_hat_m"])
    assert stale["u_cmd_v"] == rows[9]["u_cmd_v"]  # the previous command held
    # the next estimate covers the periods of rig time since cycle 9's sample (the stall's)
    gap = round((rows[11]["t_s"] - rows[9]["t_s"]) * 1e3)
    assert est.steps[10] == gap >= 50
    assert res.cycles + res.skipped_cycles == 200


def test_the_estimator_is_told_the_periods_of_rig_time_not_of_slots(plant_cfg,
                                                                     resting_rig_cfg):
    """Real time: a wake-up 12 ms late takes its sample 12 ms into its slot, and the next
    cycle, after the skipped slots, samples 1 ms after it. The estimator is told 13 periods
    and then 1 (the rig's clock), not 1 and then 13 (the slots), which threw the disc out of
    the envelope when such wake-ups came during the transient."""
    cc = load_controller(CONFIG_DIR / "controllers" / "ft_ppi_tuned.yaml")
    tr = VirtualTransport(plant_cfg, rig_plant=resting_rig_cfg)  # (no stall can throw it)
    tr.open()
    tr.arm()
    mem = Rows()
    est = _Recording(build_estimator(cc, plant_cfg))
    sup = Supervisor(SafetyConfig(max_frame_age_s=0.05))
    loop = ControlLoop(tr, est, build_controller(cc, plant_cfg, estimator=est.inner), sup, mem,
                       1e-3, 100)
    read, calls = tr.read, [0]

    def late_read(deadline_ns: int, now_ns: int = 0):
        calls[0] += 1
        if calls[0] == 20:
            time.sleep(0.012)  # the wake-up came late: the sample is taken now
            now_ns = time.monotonic_ns()
            deadline_ns = now_ns + 500_000
        return read(deadline_ns, now_ns)

    tr.read = late_read
    loop.run()
    tr.close()
    rows = mem.array()[:-1]
    used = rows[(rows["flags"] & FLAG_FRAME) != 0]
    t_us = np.round(used["t_s"] * 1e6).astype(np.int64)
    by_clock = np.maximum(1, np.round(np.diff(t_us) / 1000.0)).astype(int)
    assert est.steps[1:] == by_clock.tolist()  # every estimate: the rig time since the last
    # the 20th read's sample and the next one, as the estimator and the slots count them
    is_used = (rows["flags"] & FLAG_FRAME) != 0
    assert is_used[18:21].all()
    late = int(is_used[:19].sum())  # its index among the estimates
    assert est.steps[late] >= 12 and rows["slot"][19] - rows["slot"][18] == 1
    assert est.steps[late + 1] <= 2 < rows["slot"][20] - rows["slot"][19]


def test_a_stall_at_the_end_of_a_real_time_run_counts_only_its_slots(plant_cfg,
                                                                     resting_rig_cfg):
    """The last cycles stall past the end: the skips stop at n_slots, and the safe command
    is the next thing written."""
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = VirtualTransport(plant_cfg, rig_plant=resting_rig_cfg)  # (no stall can throw it)
    tr.open()
    tr.arm()
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       Supervisor(SafetyConfig(max_frame_age_s=1.0)), Rows(),
                       1e-3, 20)
    read = tr.read
    calls = [0]

    def read_stall_near_the_end(deadline_ns: int, now_ns: int = 0):
        calls[0] += 1
        f = read(deadline_ns, now_ns)
        if calls[0] == 16:  # cycle 15 (slot >= 15) ends >= 30 ms later: past slot 45
            time.sleep(0.030)
        return f

    tr.read = read_stall_near_the_end
    res = loop.run()
    tr.close()
    # (16 cycles unless a host stall already skipped 5 slots before cycle 15)
    assert res.stopped_by == "completed" and res.cycles <= 16
    assert res.slots == 20 and res.cycles + res.skipped_cycles == 20


def test_the_estimators_cover_a_gap_of_several_periods():
    """steps = 3 after a 3-period gap: the Kalman filter on a trajectory of its own model
    (held input, x2 = 2.1e-3 m/s at the gap) stays exact (measured error 0.0); told steps = 1
    it predicts one period where three passed (measured: 2.7 um and 4.8e-4 m/s off, 23 % of
    the velocity). The dirty derivative of a ramp takes the difference over 3 periods."""
    p = PlantParams()
    pr = Predictor.for_period(1e-3, p.mu)
    u = hold_input(p) + 1e-3

    def model_step(x1, x2):
        acc = input_gain_at(x1, p) * u - p.g0_mps2
        return x1 + pr.phi * x2 + pr.psi * acc, pr.decay * x2 + pr.phi * acc

    xs = [(0.0, 0.0)]
    for _ in range(600):
        xs.append(model_step(*xs[-1]))
    x = np.array(xs)
    errs = {}
    for steps in (3, 1):
        est = KalmanEstimator(1e-3, p, 4.32e-6)
        for k in range(500):
            est.update(float(x[k, 0]), u if k else 0.0)
        x1h, x2h = est.update(float(x[502, 0]), u, steps)  # samples 500 and 501 missing
        errs[steps] = (abs(x1h - x[502, 0]), abs(x2h - x[502, 1]))
    assert abs(x[502, 1]) > 2e-3 and errs[3][0] < 1e-12 and errs[3][1] < 1e-9
    assert errs[1][0] > 1e-6 and errs[1][1] > 0.1 * abs(x[502, 1])  # one period: far off
    d = DirtyDerivative(1e-3, 0.0)
    d.update(0.0, 0.0)
    d.update(0.02e-3, 0.0)
    assert d.update(0.08e-3, 0.0, 3)[1] == pytest.approx(0.02, rel=1e-12)


def test_a_short_real_time_run_keeps_its_slots(plant_cfg, resting_rig_cfg):
    """Real time: every slot is either run or counted as skipped; the plant clock follows.
    (A long rig watchdog: this is about slot accounting, not the rig's reaction to a stall
    of the test process, which tests/test_rig_faults_run.py covers.)"""
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = VirtualTransport(plant_cfg, watchdog_ms=250, rig_plant=resting_rig_cfg)
    tr.open()
    tr.arm()
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       Supervisor(SafetyConfig()), Rows(), 1e-3, 300)
    res = loop.run()
    tr.close()
    assert res.stopped_by == "completed" and res.slots == 300
    assert res.cycles + res.skipped_cycles == 300
    assert tr.t_s == pytest.approx(0.3, abs=0.01)  # plant time = wall time of the run


class _LinkDiesAt(VirtualTransport):
    """A virtual rig whose link fails for good at a given read (a device unplugged)."""

    def __init__(self, plant, at: int) -> None:
        super().__init__(plant, free_run=True)
        self.at, self.reads, self.writes_after = at, 0, []

    def _read_internal(self, deadline_ns: int, now_ns: int):
        self.reads += 1
        if self.reads > self.at:
            raise LinkLostError("virtual: link lost")
        return super()._read_internal(deadline_ns, now_ns)

    def _write(self, cmd) -> None:
        if self.reads > self.at:
            self.writes_after.append(cmd)
        super()._write(cmd)


def test_a_link_lost_mid_run_ends_it_as_a_link_error_after_the_safe_command(plant_cfg):
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = _LinkDiesAt(plant_cfg, 100)
    tr.open()
    tr.arm()
    sup = Supervisor(SafetyConfig(timeout_s=0.004))
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       sup, Rows(), 1e-3, 1000, free_run=True)
    res = loop.run()
    assert res.stopped_by == "link" and isinstance(loop.link_error, LinkLostError)
    assert res.cycles == 100 and sup.fault is None  # a link error, not a safety fault
    assert [c.enable for c in tr.writes_after] == [False]  # the safe command was still sent
    tr.close()


# -- what the estimator is told: the command as the coil gets it ----------------------------------
class _Told:
    """An estimator wrapper that records the voltage the loop tells it (`u_prev`)."""

    def __init__(self, inner) -> None:
        self.inner, self.told = inner, []

    def update(self, y_m: float, u_prev: float, steps: int = 1):
        self.told.append(u_prev)
        return self.inner.update(y_m, u_prev, steps)


def test_the_estimator_is_told_the_command_clamped_to_the_rigs_bounds(plant_cfg, tmp_path):
    """A virtual rig whose driver is bounded to [5, 50] mV under a model bounded at +-10 V:
    the controller commands 108 mV at the start and less than 5 mV after it, the coil gets
    the bounds, and the estimator is told what the coil got (free-run: no timing in it)."""
    import dataclasses

    rig = dataclasses.replace(plant_cfg, params=dataclasses.replace(plant_cfg.params,
                                                                    u_min=0.005, u_max=0.05))
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = VirtualTransport(plant_cfg, free_run=True, rig_plant=rig)
    assert tr.traits.command_resolution_v == 0.0
    assert tr.traits.command_limits_v == (0.005, 0.05)
    tr.open()
    tr.arm()
    est = _Told(build_estimator(cc, plant_cfg))
    mem = Rows()
    coil: list[float] = []
    write = tr.write

    def write_and_look(cmd):  # the voltage the rig's driver holds after each command
        write(cmd)
        coil.append(tr.u)

    tr.write = write_and_look
    loop = ControlLoop(tr, est, build_controller(cc, plant_cfg, estimator=est.inner),
                       Supervisor(SafetyConfig()), mem, 1e-3, 200, free_run=True)
    loop.run()
    tr.close()
    rows = mem.array()[:-1]
    n = len(est.told)
    assert n == rows.size and n > 20
    u_cmd = rows["u_cmd_v"]
    # the controller asked for more, and for less, than the rig can give
    assert u_cmd.max() > 0.1 and u_cmd[1:20].min() < 0.003
    # each estimate is told the coil's voltage after the previous cycle's command
    assert est.told[0] == 0.0 and est.told[1:] == coil[: n - 1]
    assert est.told[1:] == np.clip(u_cmd[: n - 1], 0.005, 0.05).tolist()
    assert max(est.told) == 0.05 and min(est.told[1:]) == 0.005


def test_over_a_pty_the_estimator_is_told_the_command_as_the_wire_carries_it(plant_cfg,
                                                                            resting_rig_cfg):
    """The serial link carries a command in 1 mV counts: the estimator is told each command
    as the codec encodes it, which is what the rig received and drove, never the unrounded
    voltage. The rig (in a thread, on a pty) holds a disc too heavy to lift, and the
    controller's gains are small, so its commands stay a few mV with sub-mV parts whatever
    the machine's timing does; the test compares commands, never times."""
    import dataclasses

    from rig_helpers import RigThread

    from maglev_hil.link.codec import volts_on_wire
    from maglev_hil.rig.ports import SerialPort
    from maglev_hil.transport.serial import SerialFactory, SerialOptions

    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    cc = dataclasses.replace(cc, gains=dataclasses.replace(cc.gains, k1=1.0, k2=1.0, k3=0.01))
    with RigThread(SerialPort(None), plant=resting_rig_cfg, watchdog_ms=250) as rig:
        tr = SerialFactory.create(SerialOptions(port=rig.port.path, watchdog_ms=250),
                                  LinkContext(plant=plant_cfg))
        assert tr.traits.command_resolution_v == 1e-3
        assert tr.traits.command_limits_v == (-10.0, 10.0)
        tr.open()
        tr.arm()
        est = _Told(build_estimator(cc, plant_cfg))
        mem = Rows()
        loop = ControlLoop(tr, est, build_controller(cc, plant_cfg, estimator=est.inner),
                           Supervisor(SafetyConfig(max_frame_age_s=0.1, timeout_s=0.2)),
                           mem, 1e-3, 1000)
        loop.run()
        tr.close()
        received = {int(mv) for mv, on in zip(rig.endpoint.record.rx.window()["upper_mv"],
                                              rig.endpoint.record.rx.window()["enable"],
                                              strict=True) if on}
    rows = mem.array()[:-1]
    sent = rows[rows["enable"]]["u_cmd_v"]
    assert sent.size > 10  # (1000 slots: a stall of the machine may skip many)
    assert any(volts_on_wire(u) != u for u in sent.tolist())  # the rounding was real
    told = est.told[1:]  # (the first estimate follows no command)
    assert len(told) > 10
    assert all(volts_on_wire(v) == v for v in told)  # on the wire's 1 mV grid
    assert {round(v * 1000.0) for v in told} <= received | {0}  # what the rig was sent
    # and each is the command before it, encoded: the estimates follow written commands
    wrote = {volts_on_wire(u) for u in sent.tolist()}
    assert set(told) <= wrote | {0.0}
