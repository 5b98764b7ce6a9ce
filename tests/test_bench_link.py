"""tools/bench_link.py's arithmetic: rounds pooled from the rigs' 1 us histograms (not averaged
percentiles), and the verdicts against the targets and cyclictest."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import bench_link  # noqa: E402


def _run(hist: list[list[int]], mx: float) -> dict:
    return {"hist": hist, "rtt": {"max": mx}}


def test_rounds_are_pooled_from_their_histograms():
    """Two rounds, 100 round trips of 100 us and 1 of 5000 us, then 99 of 200 us: pooled,
    the median is the first round's bin, the p99 the second one's, the max the first's."""
    a = _run([[99, 100], [4999, 1]], 4999.5)
    b = _run([[199, 99]], 199.9)
    p = bench_link.pooled([a, b])
    assert p == {"p50": 100.0, "p99": 200.0, "max": 4999.5, "n": 200}
    assert bench_link.pooled([_run([], 0.0)])["n"] == 0


def test_the_verdicts_name_the_ratio_to_cyclictest():
    rows = [{"key": "serial", "p50": 150.0, "p99": 400.0},
            {"key": "slcan", "p50": 280.0, "p99": 900.0}]
    v = bench_link.verdicts(rows, {"wake_latency_us": {"p99": 500.0}})
    assert v["pty_p99"]["met"] is False and v["pty_p99"]["ratio_to_cyclictest_p99"] == 0.8
    assert v["pty_p99"]["machine_latency_above_target"] is True
    assert v["slcan_p50"]["met"] is True
    v = bench_link.verdicts(rows, None)
    assert v["pty_p99"]["ratio_to_cyclictest_p99"] is None
