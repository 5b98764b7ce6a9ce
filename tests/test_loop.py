"""Scheduler (absolute deadlines, skip-on-overrun), timing record, recorder, the cycle."""

from __future__ import annotations

import time

import numpy as np
import pytest

from maglev_hil.config import CONFIG_DIR, load_controller
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.logging_sink import COLUMNS, FLAG_FINAL, FLAG_FRAME, MemorySink, Recorder
from maglev_hil.loop import ControlLoop, Scheduler, TimingRecord
from maglev_hil.safety import SafetyConfig, Supervisor
from maglev_hil.sim import RunSpec, simulate
from maglev_hil.transport import TransportOptions, create_transport

PERIOD_NS = 1_000_000


def test_deadlines_are_absolute_and_do_not_drift():
    s = Scheduler(PERIOD_NS)
    s.start()
    deadlines = []
    for _ in range(30):
        wake, d, skipped = s.wait()
        assert wake >= d and skipped == 0
        deadlines.append(d)
        time.sleep(0.0003)  # work that varies would shift a relative-sleep loop
    assert np.all(np.diff(deadlines) == PERIOD_NS)
    assert deadlines[0] == s.t0


def test_overrun_skips_the_missed_slots_and_counts_one_miss():
    s = Scheduler(PERIOD_NS)
    s.start()
    _, d0, _ = s.wait()
    time.sleep(0.0035)  # a cycle that takes 3.5 periods
    wake, d1, skipped = s.wait()
    assert skipped >= 3  # slots d0+T .. d0+3T passed: skipped, not run late
    assert (d1 - d0) == (skipped + 1) * PERIOD_NS
    assert s.deadline_misses == 1 and s.skipped_cycles == skipped
    _, d2, skipped2 = s.wait()  # and no burst of catch-up cycles afterwards
    assert d2 - d1 == PERIOD_NS and skipped2 == 0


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
    calls = []

    def progress(lp: ControlLoop) -> None:
        calls.append(lp.cycle)
        if lp.cycle >= 400:
            lp.request_stop("test")

    loop.progress, loop.progress_every = progress, 100
    res = loop.run()
    assert res.stopped_by == "signal" and res.cycles == 400
    assert calls == [100, 200, 300, 400]
    last = loop.transport.last_command
    assert last is not None and not last.enable and last.upper_v == 0.0
    loop.transport.close()
    loop.recorder.close()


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
    assert res.stopped_by == "completed"
    assert res.cycles + res.skipped_cycles == 300
    assert tr.t_s == pytest.approx(0.3, abs=0.01)  # plant time = wall time of the run
    assert abs(tr.x1) < 1e-3  # and it is levitating near the set point
