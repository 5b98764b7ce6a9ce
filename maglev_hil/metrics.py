"""Performance metrics of Hirota/Nakamura/Katayama (Tables II and III), as pure numpy functions.

Every function takes plain arrays sampled on a common time base ``t`` (seconds) and returns
plain floats, so the same code scores a simulation, a hardware-in-the-loop run and a replayed
rig log. Positions are ``x1 = xi - xi*`` in metres; the set point is ``x1 = 0``, so the
control error is ``e = x1``.

Definitions (the paper's, made precise where it is vague):

* Settling time: ``band = band_frac * |x1_0|`` (5 % of 5 mm = 0.25 mm). A sample is inside
  when ``|x1| <= band`` (closed band; a nan sample is outside). The settling index is the
  first sample from which every later sample is inside until the end of the record, i.e. the
  sample right after the last exit; the settling time is ``t[k] - t[0]``. Never settled
  (last sample outside) -> nan; always inside -> 0.0.
* Residual statistics: mean (signed) and standard deviation with ``ddof=0`` of ``e`` over the
  closed window ``w0 <= t <= w1``: the paper's 8 s .. 10 s for a 10 s run; for a run of
  another length (``window=None``, `residual_window`) the last RESIDUAL_SPAN_S of it once
  settled, or from the settling time if the run settled later than that, and none (nan) if
  it never settled or settled less than MIN_RESIDUAL_S before its end. The paper's tables
  print "[m^2]" for the standard deviation, but the values are metres.
* Mechanical energy (16): ``E = sum_{i=0}^{k-1} F_u[i] * (x1[i+1] - x1[i])`` with ``k`` the
  settling index: the left-point (zero-order-hold) sum of the work done while moving from
  ``x1[0]`` to ``x1[k]``. ``F_u[k]`` and later samples are not used.
* Overshoot: the largest excursion past 0 on the side opposite to ``x1_0``, >= 0.
* Rise time: with progress ``p = 1 - x1 / x1_0`` (the fraction of the travel to 0, equal to
  ``|x1 - x1_0| / |x1_0|`` while x1 moves toward 0), the time from the first sample with
  ``p >= lo`` to the first sample with ``p >= hi``.
* IAE: trapezoidal integral of ``|e|`` over the whole record.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from maglev_hil.plant import PlantParams, coil_force
from maglev_hil.records import FLAG_FRAME

__all__ = [
    "Metrics",
    "aggregate",
    "compute_metrics",
    "iae",
    "mechanical_energy",
    "overshoot",
    "percentiles",
    "residual_stats",
    "rise_time",
    "settling_index",
    "settling_time",
    "timing_summary",
]

FloatArray = NDArray[np.float64]

#: The paper's residual window (Tables II, III) of its 10 s runs [s].
PAPER_WINDOW = (8.0, 10.0)
#: A run of another length: the residual over its last this many seconds, once settled.
RESIDUAL_SPAN_S = 2.0
#: Less settled time than this is too little for a residual [s].
MIN_RESIDUAL_S = 0.1


def residual_window(t_end_s: float, settling_s: float | None) -> tuple[float, float] | None:
    """The residual window of a run that is not the paper's 10 s: its last RESIDUAL_SPAN_S
    once settled (from the settling time when that came later); None when it never settled
    or settled less than MIN_RESIDUAL_S before t_end_s."""
    if settling_s is None or not math.isfinite(settling_s):
        return None
    w0 = max(t_end_s - RESIDUAL_SPAN_S, settling_s)
    return (w0, t_end_s) if t_end_s - w0 >= MIN_RESIDUAL_S else None


# --------------------------------------------------------------------------- input checks


def _vec(name: str, a: ArrayLike) -> FloatArray:
    """A non-empty 1-D float array, or a ValueError naming the argument."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty")
    return arr


def _series(t: ArrayLike, y: ArrayLike, yname: str) -> tuple[FloatArray, FloatArray]:
    """Check a time series: equal lengths, finite non-decreasing time."""
    tt = _vec("t", t)
    yy = _vec(yname, y)
    if tt.shape != yy.shape:
        raise ValueError(f"t and {yname} differ in length: {tt.size} != {yy.size}")
    if not np.all(np.isfinite(tt)):
        raise ValueError("t contains non-finite values")
    if tt.size > 1 and np.any(np.diff(tt) < 0):
        raise ValueError("t must be non-decreasing")
    return tt, yy


def _initial_offset(x1: FloatArray, x1_0: float | None) -> float:
    """The step's initial offset; metrics relative to it are undefined for 0 or nan."""
    x0 = float(x1[0]) if x1_0 is None else float(x1_0)
    if not math.isfinite(x0) or x0 == 0.0:
        raise ValueError(f"initial offset x1_0 must be finite and non-zero, got {x0!r}")
    return x0


# --------------------------------------------------------------------------- paper metrics


def settling_index(x1: ArrayLike, x1_0: float | None = None, band_frac: float = 0.05) -> int | None:
    """Index of the first sample from which |x1| <= band_frac*|x1_0| holds to the end.

    Returns None if the last sample is outside the band (never settled) and 0 if every sample
    is inside. ``x1_0`` defaults to ``x1[0]``; pass the nominal offset (-5 mm) when scoring a
    noisy measured signal. Exposed separately because (16) sums up to this index.
    """
    x = _vec("x1", x1)
    if not band_frac > 0.0:
        raise ValueError(f"band_frac must be > 0, got {band_frac!r}")
    band = band_frac * abs(_initial_offset(x, x1_0))
    inside = np.abs(x) <= band  # nan compares False: counted as outside
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return 0 if outside.size == 0 else int(outside[-1]) + 1


def settling_time(
    t: ArrayLike, x1: ArrayLike, x1_0: float | None = None, band_frac: float = 0.05
) -> float:
    """Time, from ``t[0]``, of the first sample after the last exit from the +-5 % band.

    This is the time of the first sample *inside* after the last exit (not the exit instant
    itself), so it is quantised to the sampling grid. nan if never settled, 0.0 if always in.
    """
    tt, x = _series(t, x1, "x1")
    k = settling_index(x, x1_0, band_frac)
    return math.nan if k is None else float(tt[k] - tt[0])


def residual_stats(
    t: ArrayLike, e: ArrayLike, window: tuple[float, float] = (8.0, 10.0)
) -> tuple[float, float]:
    """(mean, std) of the error over the closed window ``w0 <= t <= w1``; std uses ddof=0.

    The mean is signed (a steady offset shows its side). Raises ValueError if the window is
    reversed or holds no samples, naming the window and the record's span.
    """
    tt, ee = _series(t, e, "e")
    w0, w1 = float(window[0]), float(window[1])
    if not w0 <= w1:
        raise ValueError(f"window must satisfy w0 <= w1, got {window!r}")
    sel = (tt >= w0) & (tt <= w1)
    if not np.any(sel):
        raise ValueError(
            f"window [{w0:g}, {w1:g}] s holds no samples; record spans [{tt[0]:g}, {tt[-1]:g}] s"
        )
    es = ee[sel]
    return float(np.mean(es)), float(np.std(es, ddof=0))


def mechanical_energy(x1: ArrayLike, f_u: ArrayLike, settle_index: int) -> float:
    """Supplied mechanical energy (16), in joules for F_u in newtons and x1 in metres.

    ``E = sum_{i=0}^{k-1} f_u[i] * (x1[i+1] - x1[i])`` with ``k = settle_index``: the work of
    the zero-order-held force from ``x1[0]`` to ``x1[k]`` (the sample where settling is
    declared). Samples ``x1[0..k]`` and ``f_u[0..k-1]`` are used; ``k = 0`` gives 0.0.
    """
    x = _vec("x1", x1)
    f = _vec("f_u", f_u)
    if x.shape != f.shape:
        raise ValueError(f"x1 and f_u differ in length: {x.size} != {f.size}")
    k = int(settle_index)
    if k != settle_index or not 0 <= k < x.size:
        raise ValueError(
            f"settle_index must be an integer in [0, {x.size - 1}], got {settle_index!r}"
        )
    return float(np.dot(f[:k], np.diff(x[: k + 1])))


def overshoot(x1: ArrayLike, x1_0: float | None = None) -> float:
    """Largest excursion past 0 on the side opposite to ``x1_0`` (metres, >= 0; 0 if none)."""
    x = _vec("x1", x1)
    side = math.copysign(1.0, _initial_offset(x, x1_0))
    past = -side * x  # positive where x1 is beyond 0 on the far side
    peak = np.nanmax(past) if np.any(~np.isnan(past)) else 0.0
    return float(max(peak, 0.0))


def rise_time(
    t: ArrayLike,
    x1: ArrayLike,
    lo: float = 0.1,
    hi: float = 0.9,
    x1_0: float | None = None,
) -> float:
    """Time from the first sample at ``lo`` of the travel to 0 to the first at ``hi``.

    Progress is ``1 - x1/x1_0``, so moving away from 0 counts as negative progress rather than
    as travel. Sample times, no interpolation. nan if either level is never reached.
    """
    tt, x = _series(t, x1, "x1")
    if not 0.0 <= lo < hi:
        raise ValueError(f"need 0 <= lo < hi, got lo={lo!r}, hi={hi!r}")
    progress = 1.0 - x / _initial_offset(x, x1_0)
    i_lo = np.flatnonzero(progress >= lo)
    i_hi = np.flatnonzero(progress >= hi)
    if i_lo.size == 0 or i_hi.size == 0:
        return math.nan
    return float(tt[i_hi[0]] - tt[i_lo[0]])


def iae(t: ArrayLike, e: ArrayLike) -> float:
    """Integral of |e| dt by the trapezoid rule (m*s); 0.0 for a single sample."""
    tt, ee = _series(t, e, "e")
    a = np.abs(ee)
    return float(np.sum(0.5 * (a[1:] + a[:-1]) * np.diff(tt)))


# --------------------------------------------------------------------------- one run


def _nan_to_none(v: Any) -> Any:
    return None if isinstance(v, float) and math.isnan(v) else v


@dataclass(frozen=True)
class Metrics:
    """One run's scores. nan marks "not defined for this run" (never settled, no force, ...).

    ``mean_residual_m``/``std_residual_m`` are on the measured position (what a rig sees);
    ``*_true_m`` on the true position (simulation only). ``trajectory_source`` says which
    signal the trajectory metrics (settling, overshoot, rise, energy, IAE, final) used.
    """

    settling_time_s: float
    mean_residual_m: float
    std_residual_m: float
    energy_j: float
    overshoot_m: float
    rise_time_s: float
    iae_m_s: float
    final_abs_x1_m: float
    mean_residual_true_m: float
    std_residual_true_m: float
    trajectory_source: str
    #: [w0, w1] of the residual statistics [s], None when there is none (module docstring)
    residual_window_s: tuple[float, float] | None = PAPER_WINDOW

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict: nan becomes None."""
        return {k: _nan_to_none(v) for k, v in dataclasses.asdict(self).items()}


NUMERIC_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(Metrics) if f.type in ("float", float)
)


def _covers(t: FloatArray, window: tuple[float, float]) -> bool:
    """Whether the record spans the whole window (to half a sample interval)."""
    tol = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return bool(t[0] <= window[0] + tol and t[-1] >= window[1] - tol)


def compute_metrics(
    t: ArrayLike,
    x1_true: ArrayLike | None,
    x1_measured: ArrayLike | None = None,
    f_u: ArrayLike | None = None,
    window: tuple[float, float] | None = PAPER_WINDOW,
    *,
    x1_0: float | None = None,
    band_frac: float = 0.05,
) -> Metrics:
    """All metrics for one run (`window` None: `residual_window` of the record's end).

    Trajectory metrics use ``x1_true`` when given, else ``x1_measured`` (a rig knows only
    that). Residual stats use ``x1_measured`` when given, else ``x1_true`` (a noise-free
    simulation measures the truth); ``*_true_m`` need ``x1_true``. If the record does not
    cover ``window`` (to half a sample), the residual stats are nan rather than an error, so
    short runs still score. ``energy_j`` is nan without ``f_u`` (newtons) or if never settled.
    ``x1_0`` defaults to the first sample of the trajectory signal; when it is 0 (no step)
    the step metrics (settling, energy, overshoot, rise time) are nan.
    """
    if x1_true is None and x1_measured is None:
        raise ValueError("need x1_true or x1_measured")
    tt = _vec("t", t)
    xt = None if x1_true is None else _series(tt, x1_true, "x1_true")[1]
    xm = None if x1_measured is None else _series(tt, x1_measured, "x1_measured")[1]
    traj, source = (xt, "true") if xt is not None else (xm, "measured")
    assert traj is not None

    x0 = float(traj[0]) if x1_0 is None else float(x1_0)
    step = math.isfinite(x0) and x0 != 0.0  # the step metrics are relative to x1(0)
    k = settling_index(traj, x1_0, band_frac) if step else None
    energy = math.nan if f_u is None or k is None else mechanical_energy(traj, f_u, k)

    settling_s = None if k is None else float(tt[k] - tt[0])
    if window is None:
        window = residual_window(float(tt[-1] - tt[0]), settling_s)
        if window is not None:
            window = (window[0] + float(tt[0]), window[1] + float(tt[0]))
    if window is None or not _covers(tt, window):
        window = None
        mean_m = std_m = mean_t = std_t = math.nan
    else:
        mean_m, std_m = residual_stats(tt, xm if xm is not None else traj, window)
        mean_t, std_t = (math.nan, math.nan) if xt is None else residual_stats(tt, xt, window)

    return Metrics(
        settling_time_s=math.nan if settling_s is None else settling_s,
        mean_residual_m=mean_m,
        std_residual_m=std_m,
        energy_j=energy,
        overshoot_m=overshoot(traj, x1_0) if step else math.nan,
        rise_time_s=rise_time(tt, traj, x1_0=x1_0) if step else math.nan,
        iae_m_s=iae(tt, traj),
        final_abs_x1_m=float(abs(traj[-1])),
        mean_residual_true_m=mean_t,
        std_residual_true_m=std_t,
        trajectory_source=source,
        residual_window_s=window,
    )


# --------------------------------------------------------------------------- many runs


def aggregate(
    runs: Iterable[Metrics | Mapping[str, Any]], ddof: int = 1
) -> dict[str, dict[str, float | int | None]]:
    """Per numeric field: mean, std, min, max over runs (Table III: ten experiments).

    nan-aware: nan/None values are skipped and ``n`` counts the rest. ``std`` is the
    run-to-run spread with ``ddof=1`` by default (None when ``n <= ddof``). Table III's
    entries are the ``mean`` of ``mean_residual_m`` and of ``std_residual_m``. Output is
    JSON-friendly (None for undefined). Accepts Metrics or their ``to_dict()`` form.
    """
    rows = [r.to_dict() if isinstance(r, Metrics) else dict(r) for r in runs]
    out: dict[str, dict[str, float | int | None]] = {}
    for name in NUMERIC_FIELDS:
        vals = np.array(
            [math.nan if r.get(name) is None else float(r[name]) for r in rows], dtype=float
        )
        vals = vals[~np.isnan(vals)]
        n = int(vals.size)
        out[name] = {
            "mean": float(np.mean(vals)) if n else None,
            "std": float(np.std(vals, ddof=ddof)) if n > ddof else None,
            "min": float(np.min(vals)) if n else None,
            "max": float(np.max(vals)) if n else None,
            "n": n,
        }
    return out


# --------------------------------------------------------------------------- loop timing


def percentiles(values: ArrayLike, qs: Sequence[float] = (50, 99, 99.9)) -> dict[float, float]:
    """{q: q-th percentile} of the non-nan values (numpy's linear interpolation).

    Raises ValueError if nothing is left, since a latency report over no samples is a bug.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[~np.isnan(v)]
    if v.size == 0:
        raise ValueError("percentiles of an empty (or all-nan) sample")
    qa = np.asarray(qs, dtype=np.float64)
    if np.any((qa < 0) | (qa > 100)):
        raise ValueError(f"percentiles must lie in [0, 100], got {tuple(qs)!r}")
    res = np.percentile(v, qa)
    return {float(q): float(r) for q, r in zip(qa, res, strict=True)}


def timing_summary(samples: ArrayLike) -> dict[str, float | int]:
    """p50/p99/p999/max (and n) of loop timings, in the input's unit (ns or us).

    p999 is the 99.9th percentile; ``max`` is reported too because one overrun in a 1 ms loop
    matters even when the percentiles look fine.
    """
    v = np.asarray(samples, dtype=np.float64).ravel()
    p = percentiles(v, (50.0, 99.0, 99.9))
    return {
        "p50": p[50.0],
        "p99": p[99.0],
        "p999": p[99.9],
        "max": float(np.nanmax(v)),
        "n": int(np.count_nonzero(~np.isnan(v))),
    }


def record_metrics(rows: np.ndarray, params: PlantParams, x1_0: float,
                   period_s: float) -> dict[str, Any] | None:
    """The paper's metrics of a run's record (`records.DTYPE` rows), from the cycles that
    used a sample; None if none did. The true position is used where every such row has it
    (a virtual rig), else the measured one with the nominal initial offset `x1_0`. The
    live summary and the offline tools both call this, so they agree digit for digit."""
    r = rows[(rows["flags"] & FLAG_FRAME) != 0]
    if r.size == 0:
        return None
    t, y, x1t, u = r["t_s"], r["y_m"], r["x1_true_m"], r["u_cmd_v"]
    have_truth = bool(np.all(np.isfinite(x1t)))
    f_u = coil_force(x1t if have_truth else y, u, params)
    # a 10 s run's last sample is at 10 s - T: it covers the paper's 8..10 s window; a run of
    # another length gets the last 2 s once settled (`residual_window`)
    ten_s = abs(float(t[-1]) - (10.0 - period_s)) <= 1.5 * period_s
    window = (8.0, float(t[-1])) if ten_s else None
    try:
        m = compute_metrics(t, x1t if have_truth else None, y, f_u, window=window,
                            x1_0=None if have_truth else x1_0)
    except ValueError:
        return None
    return m.to_dict()
