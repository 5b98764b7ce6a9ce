"""Scheduler (absolute deadlines, skip-on-overrun), timing record, recorder, the cycle."""

from __future__ import annotations

import time

import numpy as np
import pytest

from maglev_hil.config import CONFIG_DIR, load_controller
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.control.estimators import DirtyDerivative, KalmanEstimator
from maglev_hil.control.ppi import Predictor
from maglev_hil.logging_sink import COLUMNS, FLAG_FINAL, FLAG_FRAME, MemorySink, Recorder
from maglev_hil.loop import ControlLoop, Scheduler, TimingRecord
from maglev_hil.plant import PlantParams, hold_input, input_gain_at
from maglev_hil.safety import SafetyConfig, Supervisor
from maglev_hil.sim import RunSpec, simulate
from maglev_hil.transport import TransportOptions, create_transport

PERIOD_NS = 1_000_000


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


def test_recorder_hands_over_every_row_in_order_across_ring_wraps():
    mem = MemorySink()
    rec = Recorder([mem], ring_rows=64, drain_interval_s=0.001)
    n = 1000
    for i in range(n):
        while not rec.push((i,) + (0.0,) * (len(COLUMNS) - 1)):
            time.sleep(0.0005)  # the loop would drop instead; the test waits to see all rows
    rec.close()
    got = mem.column("cycle")
    assert np.array_equal(got, np.arange(n))


def test_recorder_never_blocks_a_full_ring_drops_and_counts():
    mem = MemorySink()
    rec = Recorder([mem], ring_rows=8, drain_interval_s=60.0)
    row = (0.0,) * len(COLUMNS)
    results = [rec.push(row) for _ in range(12)]
    assert results == [True] * 8 + [False] * 4 and rec.dropped == 4
    rec.close()
    assert mem.array().shape == (8, len(COLUMNS))


def _loop(plant_cfg, name: str, n: int, seed: int = 0) -> tuple[ControlLoop, MemorySink]:
    cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
    tr = create_transport("virtual", TransportOptions(plant=plant_cfg, seed=seed,
                                                      free_run=True))
    tr.open()
    tr.arm()
    mem = MemorySink()
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       Supervisor(SafetyConfig()), Recorder([mem]), 1e-3, n, free_run=True)
    return loop, mem


@pytest.mark.parametrize("name", ["ppi", "ft_ppi_experiment"])
def test_free_run_loop_matches_the_sampled_simulator(plant_cfg, name):
    """The loop's cycle is the simulator's sample: same commands, same true states."""
    loop, mem = _loop(plant_cfg, name, 1500, seed=5)
    res = loop.run()
    loop.transport.close()
    loop.recorder.close()
    assert res.stopped_by == "completed" and res.cycles == 1500
    cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
    sim = simulate(plant_cfg, cc, RunSpec(duration_s=1.5, seed=5))
    rows = mem.array()
    c = {k: i for i, k in enumerate(COLUMNS)}
    used = rows[rows[:, c["flags"]] == FLAG_FRAME]
    assert np.array_equal(used[:, c["u_cmd_v"]], sim.u[:1500])
    assert np.array_equal(used[:, c["x1_true_m"]], sim.x1[:1500])
    assert rows[-1, c["flags"]] == FLAG_FINAL and rows[-1, c["u_cmd_v"]] == 0.0


def test_stop_request_ends_the_run_with_the_safe_command(plant_cfg):
    loop, mem = _loop(plant_cfg, "ppi", 10_000)
    loop.status_every = 100
    read = loop.transport.read
    seen = []

    def read_then_maybe_stop(deadline_ns: int, now_ns: int = 0):
        seen.append(loop.cycle)  # the stored progress values, as another thread sees them
        if loop.cycle >= 400:
            loop.request_stop("test")
        return read(deadline_ns, now_ns)

    loop.transport.read = read_then_maybe_stop
    res = loop.run()
    assert res.stopped_by == "signal" and res.cycles == 401 and res.slots == 401
    assert sorted(set(seen)) == [0, 100, 200, 300, 400]  # stored every status_every cycles
    last = loop.transport.last_command
    assert last is not None and not last.enable and last.upper_v == 0.0
    loop.transport.close()
    loop.recorder.close()


@pytest.mark.parametrize("inject, cycles", [("stuck@500", 550), ("knock@300", 301)])
def test_free_run_slots_count_the_cycles_when_a_fault_stops_it(plant_cfg, inject, cycles):
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = create_transport("virtual", TransportOptions(plant=plant_cfg, free_run=True,
                                                      inject=(inject,)))
    tr.open()
    tr.arm()
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       Supervisor(SafetyConfig()), Recorder([MemorySink()]), 1e-3, 2000,
                       free_run=True)
    res = loop.run()
    tr.close()
    loop.recorder.close()
    assert res.stopped_by == "fault"
    assert (res.cycles, res.slots) == (cycles, cycles)  # a count, not the last index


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
    loop.recorder.close()
    assert res.stopped_by == "completed" and loop.supervisor.stale_frames == 0
    flags = mem.array()[:-1, COLUMNS.index("flags")]
    assert np.flatnonzero(flags != FLAG_FRAME).tolist() == [20, 21]
    assert len(est.steps) == 58 and est.steps[20] == 3  # cycle 22: 3 periods after cycle 19
    assert set(est.steps[:20] + est.steps[21:]) == {1}


def test_a_stale_frame_is_logged_as_not_used(plant_cfg):
    """Real time: a frame older than max_frame_age_s when the loop gets it is not used (the
    command is held) and its row does not carry FLAG_FRAME."""
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = create_transport("virtual", TransportOptions(plant=plant_cfg))
    tr.open()
    tr.arm()
    mem = MemorySink()
    est = _Recording(build_estimator(cc, plant_cfg))
    # an age limit no host hiccup reaches, and a stall far beyond it (the test's own)
    sup = Supervisor(SafetyConfig(max_frame_age_s=0.03))
    loop = ControlLoop(tr, est, build_controller(cc, plant_cfg), sup, Recorder([mem]),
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
    loop.recorder.close()
    rows = mem.array()[:-1]
    c = {k: i for i, k in enumerate(COLUMNS)}
    assert loop.supervisor.stale_frames == 1 and res.stopped_by == "completed"
    stale = rows[10]
    assert stale[c["flags"]] == 0 and np.isnan(stale[c["x1_hat_m"]])
    assert stale[c["u_cmd_v"]] == rows[9, c["u_cmd_v"]]  # the previous command held
    # the next estimate covers the periods since cycle 9's (the stall's skips included)
    assert est.steps[10] == rows[11, c["slot"]] - rows[9, c["slot"]] >= 50
    assert res.cycles + res.skipped_cycles == 200


def test_a_stall_at_the_end_of_a_real_time_run_counts_only_its_slots(plant_cfg):
    """The last cycles stall past the end: the skips stop at n_slots, and the safe command
    is the next thing written."""
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = create_transport("virtual", TransportOptions(plant=plant_cfg))
    tr.open()
    tr.arm()
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       Supervisor(SafetyConfig(max_frame_age_s=1.0)), Recorder([MemorySink()]),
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
    loop.recorder.close()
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


def test_a_short_real_time_run_keeps_its_slots(plant_cfg):
    """Real time: every slot is either run or counted as skipped; the plant clock follows."""
    cc = load_controller(CONFIG_DIR / "controllers" / "ppi.yaml")
    tr = create_transport("virtual", TransportOptions(plant=plant_cfg))
    tr.open()
    tr.arm()
    loop = ControlLoop(tr, build_estimator(cc, plant_cfg), build_controller(cc, plant_cfg),
                       Supervisor(SafetyConfig()), Recorder([MemorySink()]), 1e-3, 300)
    res = loop.run()
    tr.close()
    loop.recorder.close()
    assert res.stopped_by == "completed" and res.slots == 300
    assert res.cycles + res.skipped_cycles == 300
    assert tr.t_s == pytest.approx(0.3, abs=0.01)  # plant time = wall time of the run
    assert abs(tr.x1) < 1e-3  # and it is levitating near the set point
