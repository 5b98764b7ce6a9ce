"""Metrics on hand-made signals whose answers are known in closed form."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from maglev_hil.metrics import (
    Metrics,
    aggregate,
    compute_metrics,
    iae,
    mechanical_energy,
    overshoot,
    percentiles,
    residual_stats,
    rise_time,
    settling_index,
    settling_time,
    timing_summary,
)

X0 = -5.0e-3  # the paper's initial offset [m]
DT = 1e-3  # the rig's sampling interval [s]
TAU = 0.05


def exp_decay(
    t_end: float = 1.0, dt: float = DT, tau: float = TAU
) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(round(t_end / dt) + 1) * dt
    return t, X0 * np.exp(-t / tau)


# --------------------------------------------------------------------------- settling time


def test_settling_time_of_exponential_is_tau_ln20_to_one_sample() -> None:
    t, x = exp_decay()
    ts = settling_time(t, x)
    exact = TAU * math.log(20.0)  # |x| = 0.05 |x0|
    # first sample inside: at or after the exact crossing, less than one sample later
    assert exact - 1e-12 <= ts < exact + DT
    k = settling_index(x)
    assert k is not None
    assert abs(x[k]) <= 0.25e-3 < abs(x[k - 1])
    assert ts == pytest.approx(t[k])


def test_settling_time_is_measured_from_record_start() -> None:
    t, x = exp_decay()
    assert settling_time(t + 3.0, x) == pytest.approx(settling_time(t, x), abs=1e-9)


def test_late_reexit_counts_last_exit() -> None:
    t, x = exp_decay()
    x = x.copy()
    x[600:610] = 0.3e-3  # leaves the 0.25 mm band for 10 samples at 0.6 s
    assert settling_index(x) == 610
    assert settling_time(t, x) == pytest.approx(0.610)


def test_never_settling_is_nan() -> None:
    t = np.arange(1001) * DT
    x = X0 * np.cos(2 * np.pi * 3 * t)  # undamped: ends outside the band
    assert math.isnan(settling_time(t, x))
    assert settling_index(x) is None
    x_end_out = exp_decay()[1].copy()
    x_end_out[-1] = 1e-3  # only the last sample outside
    assert math.isnan(settling_time(t, x_end_out))


def test_always_inside_is_zero_and_band_is_closed() -> None:
    t = np.arange(11) * DT
    band = 0.05 * abs(X0)
    x = np.full(t.size, band)  # exactly on the band edge: inside
    assert settling_time(t, x, x1_0=X0) == 0.0
    assert settling_time(t, -x, x1_0=X0) == 0.0
    assert math.isnan(settling_time(t, x * (1 + 1e-9), x1_0=X0))


def test_settling_band_frac_and_nan_samples() -> None:
    t, x = exp_decay()
    ts2 = settling_time(t, x, band_frac=0.02)
    assert TAU * math.log(50.0) - 1e-12 <= ts2 < TAU * math.log(50.0) + DT
    x = x.copy()
    x[700] = np.nan  # a dropped sample is not "inside"
    assert settling_index(x) == 701


def test_settling_rejects_bad_input() -> None:
    t, x = exp_decay()
    with pytest.raises(ValueError, match="x1_0"):
        settling_time(t, np.zeros_like(x))
    with pytest.raises(ValueError, match="length"):
        settling_time(t[:-1], x)
    with pytest.raises(ValueError, match="non-decreasing"):
        settling_time(t[::-1], x)
    with pytest.raises(ValueError, match="band_frac"):
        settling_time(t, x, band_frac=0.0)


# --------------------------------------------------------------------------- residual stats


def test_residual_stats_known_mean_and_std_in_window() -> None:
    t = np.arange(10001) * DT  # 0..10 s
    m, s = 2.0e-5, 1.0e-5
    e = np.full(t.size, 1.0)  # garbage outside the window
    sel = (t >= 8.0) & (t <= 10.0)
    n = int(sel.sum())
    assert n == 2001  # closed window: both 8.000 and 10.000 included
    k = np.arange(n)
    # 1000 x (m+s), 1000 x (m-s), last sample exactly m: mean m, population std
    # s*sqrt(2000/2001) (ddof=1 would give s exactly)
    e[sel] = m + s * np.where(k % 2 == 0, 1.0, -1.0)
    e[np.flatnonzero(sel)[-1]] = m
    mean, std = residual_stats(t, e)
    assert mean == pytest.approx(m, rel=1e-12)
    assert std == pytest.approx(s * math.sqrt(2000 / 2001), rel=1e-12)


def test_residual_stats_exact_two_level_window() -> None:
    t = np.arange(10) * 1.0
    e = np.array([9, 9, 1, 3, 1, 3, 9, 9, 9, 9], dtype=float)
    mean, std = residual_stats(t, e, window=(2.0, 5.0))
    assert mean == 2.0
    assert std == 1.0  # ddof=0; ddof=1 would give sqrt(4/3)


def test_residual_stats_mean_is_signed() -> None:
    t = np.arange(5) * 1.0
    mean, std = residual_stats(t, np.full(5, -3e-5), window=(0.0, 4.0))
    assert mean == pytest.approx(-3e-5)
    assert std == pytest.approx(0.0, abs=1e-20)


def test_residual_stats_window_errors() -> None:
    t = np.arange(5001) * DT  # 0..5 s
    e = np.zeros_like(t)
    with pytest.raises(ValueError, match=r"window \[8, 10\] s holds no samples.*\[0, 5\] s"):
        residual_stats(t, e)
    with pytest.raises(ValueError, match="w0 <= w1"):
        residual_stats(t, e, window=(3.0, 2.0))
    with pytest.raises(ValueError, match="no samples"):
        residual_stats(t, e, window=(1.0001, 1.0009))  # between two samples


# --------------------------------------------------------------------------- energy (16)


def test_energy_constant_force_linear_ramp_is_force_times_displacement() -> None:
    x = np.linspace(X0, 0.0, 501)
    force = 1.176
    f = np.full(x.size, force)
    for k in (0, 1, 123, 500):
        assert mechanical_energy(x, f, k) == pytest.approx(force * (x[k] - x[0]), rel=1e-12, abs=0)
    assert mechanical_energy(x, f, 0) == 0.0


def test_energy_is_left_point_and_stops_at_settle_index() -> None:
    x = np.array([0.0, 1.0, 3.0, 6.0, 10.0])
    f = np.array([2.0, 3.0, 5.0, 1e9, 1e9])  # f[k] and later must not be used
    # E = 2*1 + 3*2 + 5*3
    assert mechanical_energy(x, f, 3) == 23.0
    assert mechanical_energy(x, f, 2) == 8.0


def test_energy_rejects_bad_index_and_lengths() -> None:
    x = np.zeros(5)
    with pytest.raises(ValueError, match="settle_index"):
        mechanical_energy(x, x, 5)
    with pytest.raises(ValueError, match="settle_index"):
        mechanical_energy(x, x, -1)
    with pytest.raises(ValueError, match="settle_index"):
        mechanical_energy(x, x, 2.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="length"):
        mechanical_energy(x, x[:-1], 1)


# --------------------------------------------------------------------------- overshoot / rise


def damped_step(sigma: float, omega: float, t: np.ndarray, x0: float = X0) -> np.ndarray:
    """Underdamped 2nd-order response from x0 to 0 with zero initial velocity."""
    return x0 * np.exp(-sigma * t) * (np.cos(omega * t) + sigma / omega * np.sin(omega * t))


def test_overshoot_of_damped_sinusoid() -> None:
    sigma, omega = 8.0, 2 * np.pi * 5
    t = np.arange(20001) * 1e-4  # has a sample at the first peak t = pi/omega = 0.1 s
    x = damped_step(sigma, omega, t)
    peak = abs(X0) * math.exp(-sigma * math.pi / omega)
    assert overshoot(x) == pytest.approx(peak, rel=1e-6)
    # the mirror image (start above 0) overshoots below 0 by the same amount
    assert overshoot(-x) == pytest.approx(peak, rel=1e-6)


def test_overshoot_zero_when_monotone() -> None:
    _, x = exp_decay()
    assert overshoot(x) == 0.0
    assert overshoot(np.array([X0, X0])) == 0.0
    assert overshoot(np.array([X0, 1e-4, np.nan]), x1_0=X0) == pytest.approx(1e-4)


def test_rise_time_of_exponential_is_tau_ln9() -> None:
    t, x = exp_decay()
    # 10 % of travel at tau*ln(10/9), 90 % at tau*ln(10)
    assert rise_time(t, x) == pytest.approx(TAU * math.log(9.0), abs=DT)
    assert rise_time(t, x, lo=0.0, hi=0.5) == pytest.approx(TAU * math.log(2.0), abs=DT)


def test_rise_time_nan_when_never_reached_and_away_motion_is_not_progress() -> None:
    t = np.arange(101) * DT
    assert math.isnan(rise_time(t, np.full(t.size, X0)))
    away = X0 * (1 + 2 * t)  # moves away from 0: |x1 - x1_0| grows but it is not rising
    assert math.isnan(rise_time(t, away))
    with pytest.raises(ValueError, match="lo < hi"):
        rise_time(t, away, lo=0.9, hi=0.1)


# --------------------------------------------------------------------------- IAE


def test_iae_trapezoid() -> None:
    t = np.linspace(0.0, 2.0, 201)
    assert iae(t, np.full(t.size, -3.0)) == pytest.approx(6.0)
    assert iae(t, t) == pytest.approx(2.0)  # exact for a linear error
    assert iae(np.array([0.0]), np.array([5.0])) == 0.0
    tt, x = exp_decay(t_end=1.0, dt=1e-4)
    assert iae(tt, x) == pytest.approx(abs(X0) * TAU * (1 - math.exp(-1 / TAU)), rel=1e-5)


# --------------------------------------------------------------------------- compute_metrics


def _run(t_end: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t, x = exp_decay(t_end=t_end)
    noise = 4.0e-6 * np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    f = np.full(t.size, 1.2)
    return t, x, x + noise + 1e-5, f


def test_compute_metrics_true_and_measured() -> None:
    t, x, xm, f = _run()
    m = compute_metrics(t, x, xm, f)
    assert isinstance(m, Metrics)
    assert m.trajectory_source == "true"
    k = settling_index(x)
    assert k is not None
    assert m.settling_time_s == pytest.approx(t[k])
    assert m.energy_j == pytest.approx(1.2 * (x[k] - x[0]), rel=1e-12)
    assert m.overshoot_m == 0.0
    assert m.rise_time_s == pytest.approx(TAU * math.log(9.0), abs=DT)
    assert m.iae_m_s == pytest.approx(iae(t, x))
    assert m.final_abs_x1_m == pytest.approx(abs(x[-1]))
    # measured: offset 1e-5 plus +-4e-6 alternation (2001 samples: mean carries 4e-6/2001)
    assert m.mean_residual_m == pytest.approx(1e-5 + 4e-6 / 2001, rel=1e-6)
    assert m.std_residual_m == pytest.approx(4e-6, rel=1e-3)
    assert abs(m.mean_residual_true_m) < 1e-30
    assert m.std_residual_true_m < 1e-30
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.energy_j = 0.0  # type: ignore[misc]


def test_compute_metrics_measured_only_and_defaults() -> None:
    t, _, xm, f = _run()
    m = compute_metrics(t, None, xm, f, x1_0=X0)
    assert m.trajectory_source == "measured"
    assert math.isnan(m.mean_residual_true_m) and math.isnan(m.std_residual_true_m)
    assert m.mean_residual_m == pytest.approx(1e-5 + 4e-6 / 2001, rel=1e-6)
    k = settling_index(xm, x1_0=X0)
    assert k is not None and m.energy_j == pytest.approx(1.2 * (xm[k] - xm[0]))
    # simulation without a sensor: residuals on the truth, no force -> no energy
    t, x, _, _ = _run()
    m2 = compute_metrics(t, x)
    assert m2.mean_residual_m == m2.mean_residual_true_m
    assert math.isnan(m2.energy_j)
    with pytest.raises(ValueError, match="x1_true or x1_measured"):
        compute_metrics(t, None)


def test_compute_metrics_short_record_gives_nan_residuals() -> None:
    t, x, xm, f = _run(t_end=9.0)  # does not reach the 10 s end of the window
    m = compute_metrics(t, x, xm, f)
    assert math.isnan(m.mean_residual_m) and math.isnan(m.std_residual_m)
    assert math.isnan(m.mean_residual_true_m)
    assert not math.isnan(m.settling_time_s)
    d = m.to_dict()
    assert d["mean_residual_m"] is None and d["std_residual_true_m"] is None
    assert d["settling_time_s"] == m.settling_time_s
    json.dumps(d)  # JSON-friendly


def test_compute_metrics_never_settled_has_nan_energy() -> None:
    t = np.arange(10001) * DT
    x = X0 * np.cos(2 * np.pi * t)
    m = compute_metrics(t, x, f_u=np.ones_like(t))
    assert math.isnan(m.settling_time_s) and math.isnan(m.energy_j)
    assert m.to_dict()["energy_j"] is None


# --------------------------------------------------------------------------- aggregate


def _metrics(**kw: float) -> Metrics:
    base = {f.name: math.nan for f in dataclasses.fields(Metrics)}
    base["trajectory_source"] = "true"
    base.update(kw)
    return Metrics(**base)  # type: ignore[arg-type]


def test_aggregate_known_lists() -> None:
    runs = [
        _metrics(settling_time_s=0.2, mean_residual_m=1e-5),
        _metrics(settling_time_s=0.3, mean_residual_m=3e-5),
        _metrics(settling_time_s=0.4, mean_residual_m=math.nan),
        _metrics(settling_time_s=math.nan, mean_residual_m=5e-5),
    ]
    agg = aggregate(runs)
    st = agg["settling_time_s"]
    assert st["n"] == 3
    assert st["mean"] == pytest.approx(0.3)
    assert st["std"] == pytest.approx(0.1)  # ddof=1: sqrt((0.01 + 0 + 0.01) / 2)
    assert st["min"] == pytest.approx(0.2) and st["max"] == pytest.approx(0.4)
    mr = agg["mean_residual_m"]
    assert mr["n"] == 3 and mr["mean"] == pytest.approx(3e-5) and mr["std"] == pytest.approx(2e-5)
    assert aggregate(runs, ddof=0)["settling_time_s"]["std"] == pytest.approx(math.sqrt(0.02 / 3))
    e = agg["energy_j"]
    assert e == {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    assert "trajectory_source" not in agg
    json.dumps(agg)
    # the to_dict() form (None for nan) aggregates the same
    assert aggregate([r.to_dict() for r in runs]) == agg


def test_aggregate_single_run_has_no_spread() -> None:
    agg = aggregate([_metrics(overshoot_m=1e-4)])
    assert agg["overshoot_m"] == {"mean": 1e-4, "std": None, "min": 1e-4, "max": 1e-4, "n": 1}
    assert aggregate([])["overshoot_m"]["n"] == 0


# --------------------------------------------------------------------------- timing


def test_percentiles_known_values() -> None:
    v = np.arange(1, 1001)
    p = percentiles(v)
    assert p == pytest.approx({50.0: 500.5, 99.0: 990.01, 99.9: 999.001})
    assert percentiles([3.0, np.nan, 1.0], qs=(0, 100)) == {0.0: 1.0, 100.0: 3.0}
    with pytest.raises(ValueError, match="empty"):
        percentiles([])
    with pytest.raises(ValueError, match="empty"):
        percentiles([np.nan])
    with pytest.raises(ValueError, match=r"\[0, 100\]"):
        percentiles([1.0], qs=(101,))


def test_timing_summary_ns() -> None:
    ns = np.full(10000, 1_000_000, dtype=np.int64)
    ns[-1] = 3_500_000  # one overrun
    s = timing_summary(ns)
    assert s["p50"] == 1e6 and s["p99"] == 1e6
    assert s["p999"] == 1e6  # a single overrun in 10 000 hides below p99.9 ...
    assert s["max"] == 3.5e6  # ... which is why max is reported
    assert s["n"] == 10000
    with pytest.raises(ValueError):
        timing_summary(np.array([], dtype=np.int64))
