"""Identification of a rig from a closed-loop record: what `maglev-hil identify` estimates.

The rig is model (10) with a first-order coil lag, a constant force and a sensor delay, the
same plant `plant.advance_rig` integrates:

    x2' = -mu x2 - g0 + accel + ue / (m a d(x1)^4),  tau ue' = u - ue,  y_k = x1_{k-delay} + noise

From the record's commanded voltage u and measured position y this fits, with
scipy.optimize.least_squares, the coil constant (as 1/(m a)), the gap b - xi*, mu, the extra
acceleration and tau by **multiple shooting**: the record is cut into short segments
(SEGMENT_S), each simulated from its own initial state (x1, x2: fitted too) under the
recorded input. Short segments keep the attracting sign, open-loop unstable, well posed;
the exact lag filter of u gives each segment its initial coil state. The gap sign and the
delay are discrete: every combination is fitted briefly on a quarter of the segments, both
delays of the leading sign then to convergence on all of them, and the smallest residual
wins (the margin is reported as a chi-square difference). The sensor noise sigma is the
residual's RMS corrected for the fitted parameters, and each continuous parameter's
uncertainty comes from the Jacobian at the solution, sigma^2 (J^T J)^-1 (white residuals
assumed: no process noise in the fit's model).

The mass is not identifiable: only 1/(m a) enters the input term and F/m the force term.
It is taken as known (weighed) from the plant config, or `mass_kg`; a and the force follow
from it, and a mass error e moves a by -e (m a is what is measured).

Functions here take plain arrays and a PlantConfig; reading files other than .npz / .csv
and the command line are `maglev_hil.commands.identify`'s.
"""

from __future__ import annotations

import dataclasses
import math
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil import records
from maglev_hil.config import PlantConfig
from maglev_hil.plant import DEFAULT_SUBSTEPS, GapSign, advance_rig

#: length of one multiple-shooting segment [s]: short enough that the attracting sign's
#: open-loop growth (e-folding ~26 ms on Table I) stays modest, long enough that the two
#: initial states per segment cost little (2 % of the samples at 1 kHz)
SEGMENT_S = 0.1
#: RK4 steps per period in the fit: the simulator's and the virtual rig's, so that the fit
#: is exact on their records (measured: with 1 or 2 steps a coil lag of 0.02-0.1 ms moves a
#: segment by 0.1-1 mm: RK4 samples the lag's fast start coarsely)
FIT_SUBSTEPS = DEFAULT_SUBSTEPS
#: a lag fitted below this is tried against no lag at all (tau = 0: the input acts at
#: once, which no small tau reproduces exactly in the integrator), and the better kept
NO_LAG_BELOW_MS = 0.3
#: samples dropped at the record's start (the first reading of a delayed sensor is undelayed)
SKIP_SAMPLES = 1
#: the declared uncertainty range is the estimate +- this many standard deviations...
RANGE_SIGMAS = 3.0
#: ... but never narrower than this relative margin (the fit's figures assume the model holds)
RANGE_FLOOR = 0.02

#: the fit's global parameters, in this order: 1/(m a) and b - xi* relative to the model's,
#: mu [1/s], the extra acceleration [m/s^2], the lag parameter q (tau = _tau_ms(q) [ms])
_GLOBAL = ("c_rel", "gap_rel", "mu", "accel", "lag")
#: the lag's smooth positive map [ms]: tau = S ln(1 + e^(q/S)), so the fit is unbounded
#: (a clamp at 0 stalled Levenberg-Marquardt on rigs without lag); below ~S a lag is
#: indistinguishable from none at 1 kHz
_LAG_S = 0.1
#: forward-difference steps of the global parameters and of a segment's x1 [mm], x2 [m/s]
_STEP = np.array([1e-6, 1e-6, 1e-5, 1e-5, 1e-4])
_STATE_STEP = (1e-6, 1e-6)
_UM = 1e6  # residuals in micrometres
#: least_squares' tolerances: a relative cost change of 2e-6 is ~0.02 unit of chi-square
#: for 1e4 samples (a parameter moves < 0.1 of its standard deviation); tighter buys
#: nothing but iterations
FTOL = 2e-6
#: function evaluations per fit at most: the first pass, from the model, is cut short (a
#: wrong sign may never converge, and it loses by far: residuals 10-30x the right one's
#: after 30, measured), the whole-record pass goes on from it
MAX_NFEV_FIRST = 30
MAX_NFEV = 200
#: the first pass fits every STAGE1_EVERY-th segment (a quarter of the cost per
#: iteration, or less); the second pass starts from its result on every segment
STAGE1_EVERY = 4


class RecordError(ValueError):
    """A record that cannot be identified from: one line naming the file."""


@dataclass(frozen=True)
class Record:
    """The series identification needs: sample times [s], readings y [m], commands u [V]."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    source: str = "<arrays>"

    @property
    def period_s(self) -> float:
        return float(np.median(np.diff(self.t)))


def load_record(path: str | Path) -> Record:
    """A recording as written by the main job's --log or `simulate --out` (.npz or .csv of the
    record schema, `maglev_hil.records`), or an .npz with arrays t, y, u at the least."""
    p = Path(path)
    if not p.is_file():
        raise RecordError(f"{p}: no such file" if not p.exists() else f"{p}: not a file")
    suffix = p.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(p, allow_pickle=False) as d:
                keys = set(d.files)
                if {"t_s", "y_m", "u_cmd_v"} <= keys and set(records.NAMES) <= keys:
                    return record_from_rows(records.load(p), str(p))
                if {"t", "y", "u"} <= keys:
                    return _checked(d["t"], d["y"], d["u"], str(p))
                raise RecordError(f"{p}: neither a maglev-hil record nor an .npz with arrays "
                                  f"t, y, u (it has: {', '.join(sorted(keys)[:8])})")
        if suffix == ".csv":
            return record_from_rows(records.load(p), str(p))
    except RecordError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        detail = " ".join(str(exc).split())[:120] or type(exc).__name__
        raise RecordError(f"{p}: cannot read: {detail}") from None
    raise RecordError(f"{p}: unknown format {p.suffix!r} (use .npz, .csv or .rrd)")


def record_from_rows(rows: np.ndarray, source: str) -> Record:
    """The armed cycles of a record (`records.DTYPE` rows) that carry a reading: the final
    safe command and dry-run cycles (enable off) are left out."""
    keep = rows["enable"] & ((rows["flags"] & records.FLAG_FINAL) == 0)
    keep &= np.isfinite(rows["y_m"]) & np.isfinite(rows["u_cmd_v"])
    return _checked(rows["t_s"][keep], rows["y_m"][keep], rows["u_cmd_v"][keep], source)


def _checked(t: Any, y: Any, u: Any, source: str) -> Record:
    try:
        t, y, u = (np.asarray(v, dtype=float).ravel() for v in (t, y, u))
    except (TypeError, ValueError):
        raise RecordError(f"{source}: t, y, u must be numeric arrays") from None
    if not t.size == y.size == u.size:
        raise RecordError(f"{source}: t, y, u differ in length ({t.size}, {y.size}, {u.size})")
    ok = np.isfinite(t) & np.isfinite(y) & np.isfinite(u)
    t, y, u = t[ok], y[ok], u[ok]
    if t.size < 200:
        raise RecordError(f"{source}: {t.size} usable samples; identification needs at least "
                          "200 (0.2 s at 1 kHz) of an armed run")
    if not np.all(np.diff(t) > 0.0):
        raise RecordError(f"{source}: sample times are not increasing")
    return Record(t, y, u, source)


@dataclass(frozen=True)
class Estimate:
    value: float
    std: float  # one standard deviation


@dataclass(frozen=True)
class Identified:
    """The rig as identified; `fits` holds every (gap sign, delay) candidate's residual."""

    gap_sign: GapSign
    delay_samples: int
    a: Estimate
    b_m: Estimate
    mu: Estimate
    coil_tau_s: Estimate
    accel_mps2: Estimate
    force_n: Estimate
    noise_std_m: Estimate
    input_gain: Estimate  # l at the set point, 1/(m a (b - xi*)^4)
    m_kg: float  # taken as known
    xi_star_m: float  # known: the set point
    period_s: float
    samples: int
    segments: int
    fits: dict[str, float] = field(default_factory=dict)  # "paper/0" -> residual RMS [m]
    margins: dict[str, float] = field(default_factory=dict)  # sign/delay: chi-square margin
    source: str = ""
    elapsed_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict: each estimate as {value, std}."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            out[k] = {"value": v.value, "std": v.std} if isinstance(v, Estimate) else v
        out["margins"] = {k: v if math.isfinite(v) else None for k, v in self.margins.items()}
        return out


# -- the model over segments, vectorised over parameter sets and segments ----------------------
@dataclass(frozen=True)
class _Problem:
    """A record cut into segments for one (gap sign, delay) candidate."""

    pc: PlantConfig
    sign: float
    delay: int
    period: float
    u: np.ndarray  # whole record
    starts: np.ndarray  # (S,) first sample of each segment
    length: int  # samples per segment
    y_seg: np.ndarray  # (S, L) the readings each segment's x1 is compared with [m]
    u_seg: np.ndarray  # (L, S) the command held over each step
    no_lag: bool = False  # tau = 0 whatever the lag parameter

    @property
    def n_seg(self) -> int:
        return int(self.starts.size)


def _segments(rec: Record, delay: int, length: int) -> np.ndarray:
    """First samples of the segments: runs of evenly spaced samples (a skipped cycle or a
    gap in the log ends a run), cut into pieces of `length` samples; a short tail is dropped."""
    t = rec.t
    period = rec.period_s
    even = np.abs(np.diff(t) - period) <= 0.1 * period
    starts: list[int] = []
    k, n = SKIP_SAMPLES, t.size
    while k + length + delay <= n:
        window = even[k:k + length + delay - 1]
        if window.all():
            starts.append(k)
            k += length
        else:
            k += int(np.flatnonzero(~window)[-1]) + 1
    return np.asarray(starts, dtype=int)


def _problem(rec: Record, pc: PlantConfig, sign: GapSign, delay: int,
             segment_s: float, every: int = 1) -> _Problem:
    period = rec.period_s
    length = max(10, int(round(segment_s / period)))
    starts = _segments(rec, delay, length)[::every]
    if starts.size < 2:
        raise RecordError(f"{rec.source}: fewer than 2 evenly sampled segments of "
                          f"{length} samples; a longer record is needed")
    idx = starts[:, None] + np.arange(length)[None, :]
    return _Problem(pc, 1.0 if sign == "paper" else -1.0, delay, period, rec.u, starts,
                    length, rec.y[idx + delay], np.ascontiguousarray(rec.u[idx].T))


def _lag_states(u: np.ndarray, tau: float, period: float) -> np.ndarray:
    """The coil's effective input at every sample: the exact ZOH response of the first-order
    lag, from 0 at the record's start (as advance_rig integrates it)."""
    from scipy.signal import lfilter

    if tau <= 0.0:
        return u.copy()
    e = math.exp(-period / tau)
    return lfilter([0.0, 1.0 - e], [1.0, -e], u)


def _simulate(pr: _Problem, theta: np.ndarray, x1_0: np.ndarray, x2_0: np.ndarray
              ) -> np.ndarray:
    """x1 [m] of every segment for P parameter sets: theta (P, 5), x1_0 / x2_0 (P, S) in
    mm and m/s; returns (P, S, L)."""
    p = pr.pc.params
    n_p, n_s = x1_0.shape
    c0 = 1.0 / (p.m_kg * p.a)

    def per_column(v: np.ndarray) -> np.ndarray:
        return np.repeat(v, n_s)

    tau = _tau_ms(theta[:, 4]) * (0.0 if pr.no_lag else 1e-3)
    ue = np.concatenate([_lag_states(pr.u, float(tk), pr.period)[pr.starts] for tk in tau])
    kw = {"inv_ma": per_column(c0 * theta[:, 0]), "gap0": per_column(p.gap0_m * theta[:, 1]),
          "sign": pr.sign, "mu": per_column(theta[:, 2]), "g0": p.g0_mps2,
          "accel": per_column(theta[:, 3]), "tau": per_column(tau)}
    x1 = x1_0.ravel() * 1e-3
    x2 = x2_0.ravel().copy()
    out = np.empty((pr.length, n_p * n_s))
    u_seg = np.tile(pr.u_seg, (1, n_p))
    with np.errstate(all="ignore"):
        for i in range(pr.length):
            out[i] = x1
            x1, x2, ue = advance_rig(x1, x2, ue, u_seg[i], pr.period, substeps=FIT_SUBSTEPS,
                                     **kw)
    return out.T.reshape(n_p, n_s, pr.length)


def _tau_ms(q: Any) -> Any:
    """The lag [ms] of the fit's parameter q (softplus: smooth, positive, q for q >> S)."""
    return _LAG_S * np.logaddexp(0.0, np.asarray(q, dtype=float) / _LAG_S)


def _lag_param(tau_ms: float) -> float:
    """The inverse of _tau_ms, for tau > 0."""
    t = max(tau_ms, 1e-6)
    return t + _LAG_S * math.log(-math.expm1(-t / _LAG_S))


def _residuals(pr: _Problem, x1: np.ndarray) -> np.ndarray:
    """(P, S*L) residuals in micrometres; a blown-up simulation is a large finite residual."""
    r = (x1 - pr.y_seg[None]) * _UM
    r = np.nan_to_num(r, nan=1e4, posinf=1e4, neginf=-1e4)
    return np.clip(r, -1e4, 1e4).reshape(x1.shape[0], -1)


def _split(pr: _Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = pr.n_seg
    return x[:5], x[5:5 + s], x[5 + s:]


def _fun(pr: _Problem, x: np.ndarray) -> np.ndarray:
    g, s1, s2 = _split(pr, x)
    return _residuals(pr, _simulate(pr, g[None], s1[None], s2[None]))[0]


def _jac(pr: _Problem, x: np.ndarray, tau_space: bool = False) -> np.ndarray:
    """Forward differences in one batched simulation: a member per global parameter, and
    one per state component that moves every segment's state at once (a segment's
    residuals depend on its own initial state only). tau_space: the lag's column is the
    derivative in tau [ms] itself (for the covariance), not in the fit's parameter."""
    g, s1, s2 = _split(pr, x)
    n_s, n_l = pr.n_seg, pr.length
    steps = _STEP.copy()
    thetas = np.tile(g, (8, 1))
    thetas[1:6] += np.diag(steps)
    if tau_space:
        thetas[5, 4] = _lag_param(float(_tau_ms(g[4])) + steps[4])
    x1s, x2s = np.tile(s1, (8, 1)), np.tile(s2, (8, 1))
    x1s[6] += _STATE_STEP[0]
    x2s[7] += _STATE_STEP[1]
    r = _residuals(pr, _simulate(pr, thetas, x1s, x2s))
    from scipy.sparse import csr_matrix

    d = r[1:] - r[0]
    n_r = n_s * n_l
    rows = np.arange(n_r)
    seg = np.repeat(np.arange(n_s), n_l)
    data = np.concatenate([(d[:5] / steps[:, None]).T, (d[5] / _STATE_STEP[0])[:, None],
                           (d[6] / _STATE_STEP[1])[:, None]], axis=1)
    cols = np.concatenate([np.tile(np.arange(5), (n_r, 1)), (5 + seg)[:, None],
                           (5 + n_s + seg)[:, None]], axis=1)
    return csr_matrix((data.ravel(), (np.repeat(rows, 7), cols.ravel())),
                      shape=(n_r, 5 + 2 * n_s)).toarray()


def _initial_states(pr: _Problem) -> tuple[np.ndarray, np.ndarray]:
    """Each segment's x1 [mm] and x2 [m/s] from a straight line through its first readings."""
    n = min(10, pr.length)
    tt = np.arange(n) * pr.period
    slope, icept = np.polyfit(tt, pr.y_seg[:, :n].T, 1)
    return icept * 1e3, slope


def _fit_states(pr: _Problem, g: np.ndarray, x1_0: np.ndarray, x2_0: np.ndarray,
                passes: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Each segment's initial state for the globals g, by linear least squares on the
    segment's sensitivity to its state (the response is nearly linear in it): a start for
    the joint fit that is far better than the readings' slope when the noise is large."""
    h1, h2 = _STATE_STEP
    for _ in range(passes):
        x1s = np.stack([x1_0, x1_0 + h1, x1_0])
        x2s = np.stack([x2_0, x2_0, x2_0 + h2])
        r = _residuals(pr, _simulate(pr, np.tile(g, (3, 1)), x1s, x2s))
        r = r.reshape(3, pr.n_seg, pr.length)
        d1, d2 = (r[1] - r[0]) / h1, (r[2] - r[0]) / h2
        a11, a12, a22 = (d1 * d1).sum(1), (d1 * d2).sum(1), (d2 * d2).sum(1)
        b1, b2 = (d1 * r[0]).sum(1), (d2 * r[0]).sum(1)
        det = a11 * a22 - a12 * a12
        ok = det > 1e-12 * np.maximum(a11 * a22, 1e-300)
        det = np.where(ok, det, 1.0)
        x1_0 = x1_0 - np.where(ok, (a22 * b1 - a12 * b2) / det, 0.0)
        x2_0 = x2_0 - np.where(ok, (a11 * b2 - a12 * b1) / det, 0.0)
    return x1_0, x2_0


@dataclass(frozen=True)
class _Fit:
    sign: GapSign
    delay: int
    x: np.ndarray
    ssr: float  # sum of squared residuals [um^2]
    dof: int
    cov: np.ndarray  # (5, 5) of the global parameters, scaled units
    n_seg: int
    no_lag: bool = False


def _fit(rec: Record, pc: PlantConfig, sign: GapSign, delay: int, segment_s: float,
         every: int = 1, start: np.ndarray | None = None, max_nfev: int = MAX_NFEV,
         no_lag: bool = False) -> _Fit:
    """One candidate fitted by Levenberg-Marquardt (MINPACK) from the model's parameters (or
    `start`), on every `every`-th segment. The lag is the only bounded parameter; the
    model clamps it at 0, and the fit reports a negative optimum as 0."""
    from scipy.optimize import least_squares

    pr = dataclasses.replace(_problem(rec, pc, sign, delay, segment_s, every), no_lag=no_lag)
    g = np.array([1.0, 1.0, pc.params.mu, 0.0, _lag_param(0.5)]) if start is None else start
    x1_0, x2_0 = _fit_states(pr, g, *_initial_states(pr))
    res = least_squares(lambda x: _fun(pr, x), np.concatenate([g, x1_0, x2_0]),
                        jac=lambda x: _jac(pr, x), method="lm", x_scale="jac",
                        max_nfev=max_nfev, ftol=FTOL, xtol=FTOL, gtol=FTOL)
    x = res.x
    dof = res.fun.size - x.size
    ssr = float(res.fun @ res.fun)
    jac = _jac(pr, x, tau_space=True)
    cov_all = np.linalg.pinv(jac.T @ jac) * (ssr / dof)
    return _Fit(sign, delay, x, ssr, dof, cov_all[:5, :5], pr.n_seg, no_lag)


def identify(rec: Record, pc: PlantConfig, *, mass_kg: float | None = None,
             signs: tuple[GapSign, ...] = ("paper", "attracting"),
             delays: tuple[int, ...] = (0, 1), segment_s: float = SEGMENT_S,
             log: Callable[[str], None] | None = None) -> Identified:
    """Fit every (gap sign, delay) candidate to `rec` and keep the best.

    `pc` gives what is taken as known (g0, xi*, the mass unless `mass_kg`) and the starting
    point (a, b, mu); its own gap sign and sensor are not used."""
    t0 = time.perf_counter()
    if mass_kg is not None:
        pc = dataclasses.replace(pc, params=dataclasses.replace(pc.params, m_kg=mass_kg))
    cands = [(s, d) for s in signs for d in delays]
    n_seg = _problem(rec, pc, signs[0], max(delays), segment_s).n_seg
    every = max(1, min(STAGE1_EVERY, n_seg // 8))

    def fit_all(todo: list[tuple[GapSign, int]], stage: str, every: int,
                starts: dict[tuple[GapSign, int], np.ndarray],
                max_nfev: int = MAX_NFEV) -> list[_Fit]:
        out = []
        for i, (sign, delay) in enumerate(todo, 1):
            if log is not None:
                log(f"{stage}: gap sign {sign}, delay {delay} ({i}/{len(todo)}, "
                    f"{time.perf_counter() - t0:.1f} s)")
            try:
                out.append(_fit(rec, pc, sign, delay, segment_s, every,
                                starts.get((sign, delay)), max_nfev))
            except (ValueError, np.linalg.LinAlgError) as exc:  # a numerical breakdown
                raise RecordError(f"{rec.source}: the fit failed for gap sign {sign}, "
                                  f"delay {delay}: {' '.join(str(exc).split())[:120]}") from None
        return out

    part = f"1/{every} of the record" if every > 1 else "the record"
    first = fit_all(cands, f"first pass on {part}", every, {}, MAX_NFEV_FIRST)
    lead = min(first, key=lambda f: f.ssr)
    # the first pass is cut short (a wrong sign may never converge, and it loses by far):
    # every delay of the leading sign goes on to convergence on the whole record
    close = [f for f in first if f.sign == lead.sign]
    fits = fit_all([(f.sign, f.delay) for f in close], "whole record", 1,
                   {(f.sign, f.delay): f.x[:5] for f in close})
    # the other sign keeps its first-pass figures, scaled to the whole record
    scale = n_seg / max(lead.n_seg, 1)
    fits += [dataclasses.replace(f, ssr=f.ssr * scale, dof=int(f.dof * scale))
             for f in first if f.sign != lead.sign]
    best = min(fits, key=lambda f: f.ssr)
    if _tau_ms(best.x[4]) < NO_LAG_BELOW_MS:
        if log is not None:
            log(f"no coil lag: gap sign {best.sign}, delay {best.delay} "
                f"({time.perf_counter() - t0:.1f} s)")
        flat = _fit(rec, pc, best.sign, best.delay, segment_s, 1, best.x[:5], MAX_NFEV, True)
        if flat.ssr <= best.ssr:  # tau = 0, measured to the lag fit's resolution
            cov = flat.cov.copy()
            cov[4, :], cov[:, 4] = 0.0, 0.0
            cov[4, 4] = (NO_LAG_BELOW_MS / 3.0) ** 2  # what a lag fit cannot tell from none
            best = dataclasses.replace(flat, cov=cov)
            fits = [best if f.sign == best.sign and f.delay == best.delay else f for f in fits]
    var = best.ssr / best.dof

    def margin(alts: list[_Fit]) -> float:
        return min((f.ssr - best.ssr) / var for f in alts) if alts else math.inf

    margins = {"gap_sign": margin([f for f in fits if f.sign != best.sign]),
               "delay": margin([f for f in fits if f.sign == best.sign
                                and f.delay != best.delay])}
    result = _result(best, pc, rec, fits, margins, time.perf_counter() - t0)
    _check_plausible(result)
    return result


def _check_plausible(r: Identified) -> None:
    """A fit that found no levitating rig (a disc resting on its support, a record without
    motion) is an error, not a config: RecordError naming what is impossible."""
    g0 = 9.80665
    bad = [name for name, ok in (("a <= 0", r.a.value > 0), ("mu < 0", r.mu.value >= 0),
                                 ("b <= xi*", r.b_m.value > r.xi_star_m),
                                 ("|force| > m g0 / 2", abs(r.accel_mps2.value) < g0 / 2))
           if not ok]
    values = (r.a.value, r.b_m.value, r.mu.value, r.accel_mps2.value, r.noise_std_m.value)
    if not all(math.isfinite(v) for v in values):
        bad.append("a non-finite estimate")
    if bad:
        raise RecordError(f"{r.source}: the fit found no levitating rig in this record "
                          f"({', '.join(bad)}: a = {r.a.value:.4g}, force = "
                          f"{r.force_n.value:.3g} N); was the disc levitating, and excited "
                          "(--excite)?")


def _result(best: _Fit, pc: PlantConfig, rec: Record, fits: list[_Fit],
            margins: dict[str, float], elapsed: float) -> Identified:
    p = pc.params
    x, cov = best.x, best.cov
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    c_rel, gap_rel, mu, accel, q = (float(v) for v in x[:5])
    tau_ms = 0.0 if best.no_lag else float(_tau_ms(q))
    a = p.a / c_rel
    gap0 = p.gap0_m * gap_rel
    sigma = math.sqrt(best.ssr / best.dof) / _UM
    m = p.m_kg
    # l = c / gap0^4: relative variance from c and gap with their covariance
    rel_l = math.sqrt(max(cov[0, 0] / c_rel**2 + 16 * cov[1, 1] / gap_rel**2
                          - 8 * cov[0, 1] / (c_rel * gap_rel), 0.0))
    l_value = 1.0 / (m * a * gap0**4)
    n_res = best.dof + x.size
    return Identified(
        gap_sign=best.sign, delay_samples=best.delay,
        a=Estimate(a, a * sd[0] / c_rel),
        b_m=Estimate(p.xi_star_m + gap0, p.gap0_m * sd[1]),
        mu=Estimate(mu, float(sd[2])),
        coil_tau_s=Estimate(tau_ms * 1e-3, float(sd[4]) * 1e-3),
        accel_mps2=Estimate(accel, float(sd[3])),
        force_n=Estimate(m * accel, m * float(sd[3])),
        noise_std_m=Estimate(sigma, sigma / math.sqrt(2.0 * best.dof)),
        input_gain=Estimate(l_value, l_value * rel_l),
        m_kg=m, xi_star_m=p.xi_star_m, period_s=rec.period_s, samples=n_res, segments=best.n_seg,
        fits={f"{f.sign}/{f.delay}": math.sqrt(f.ssr / f.dof) / _UM for f in fits},
        margins=margins, source=rec.source, elapsed_s=elapsed)


def prbs(n: int, amplitude_v: float, seed: int, hold: int = 1) -> np.ndarray:
    """A bounded pseudo-random binary excitation: +-amplitude_v, a new random sign every
    `hold` samples (hold 1: a flat spectrum up to the Nyquist frequency, which separates a
    sample of sensor delay from a coil lag)."""
    rng = np.random.default_rng(seed)
    signs = np.where(rng.random(-(-n // hold)) < 0.5, -1.0, 1.0)
    return amplitude_v * np.repeat(signs, hold)[:n]


#: the excitation's two parts [V]: a white PRBS (separates a sample of delay from a coil lag)
#: and a slow one, held SLOW_HOLD_S, that moves the disc ~0.5 mm, over enough of the gap's
#: nonlinearity to tell the coil constant from the gap (measured: a's standard deviation
#: 4.6 % -> 0.6 % at 17 um of sensor noise)
FAST_V, SLOW_V, SLOW_HOLD_S = 0.01, 0.02, 0.05


def excitation(n: int, seed: int, period_s: float = 1e-3, fast_v: float = FAST_V,
               slow_v: float = SLOW_V) -> np.ndarray:
    """The input excitation for identification [V per sample], bounded by fast_v + slow_v."""
    hold = max(1, int(round(SLOW_HOLD_S / period_s)))
    return prbs(n, fast_v, seed) + prbs(n, slow_v, seed + 1, hold)


# -- output: a plant config, a rig file, a declared uncertainty set -----------------------------
def uncertainty_set(r: Identified) -> dict[str, float | bool]:
    """The declared range, in the keys of a controller config's `uncertainty:` section,
    relative to the identified model: each estimate +- RANGE_SIGMAS standard deviations (at
    least RANGE_FLOOR). The mass is taken as known (m_rel 0: its error is in a_rel); the
    force and the coil lag are not in model (10), so their range reaches from 0 past the
    estimate; the gap sign is identified (either_gap_sign false)."""

    def rel(std: float, value: float) -> float:
        v = abs(value)
        return round(min(max(RANGE_SIGMAS * std / v if v > 0 else 1.0, RANGE_FLOOR), 0.99), 4)

    g0 = 9.80665
    force = (abs(r.accel_mps2.value) + RANGE_SIGMAS * r.accel_mps2.std) / g0
    tau = r.coil_tau_s.value + RANGE_SIGMAS * r.coil_tau_s.std
    return {"m_rel": 0.0, "a_rel": rel(r.a.std, r.a.value), "mu_rel": rel(r.mu.std, r.mu.value),
            "gap_rel": rel(r.b_m.std, r.b_m.value - r.xi_star_m),
            "force_rel": round(min(force, 0.99), 5), "coil_tau_s": round(min(tau, 1.0), 6),
            "either_gap_sign": False}  # the sign is identified


def summary_lines(r: Identified) -> list[str]:
    """Each estimate +- one standard deviation, one per line (the YAML's comment block and
    the command's summary)."""
    other = "attracting" if r.gap_sign == "paper" else "paper"
    f = r.force_n
    return [
        f"gap sign        {r.gap_sign} ({other}: worse by chi-square "
        f"{r.margins['gap_sign']:.3g})",
        f"sensor delay    {r.delay_samples} sample{'s' * (r.delay_samples != 1)} "
        f"({1 - r.delay_samples}: worse by chi-square {r.margins['delay']:.3g})",
        f"coil constant a {r.a.value:.6g} +- {r.a.std:.2g} V/(N m^4) (mass {r.m_kg:g} kg "
        "taken as known: m*a is what is measured)",
        f"coil offset b   {r.b_m.value * 1e3:.4f} +- {r.b_m.std * 1e3:.2g} mm",
        f"friction mu     {r.mu.value:.4g} +- {r.mu.std:.2g} 1/s",
        f"coil lag tau    {r.coil_tau_s.value * 1e3:.3f} +- {r.coil_tau_s.std * 1e3:.2g} ms",
        f"sensor noise    {r.noise_std_m.value * 1e6:.3f} +- {r.noise_std_m.std * 1e6:.2g} um",
        f"constant force  {f.value * 1e3:+.3f} +- {f.std * 1e3:.2g} mN "
        f"({r.accel_mps2.value:+.4f} m/s^2 along +x1)",
        f"input gain l    {r.input_gain.value:.5g} +- {r.input_gain.std:.2g} at the set point",
    ]


def render_plant(r: Identified, pc: PlantConfig, *, rig: bool = False,
                 companions: str = "") -> str:
    """The identified rig as a plant config (`config.load_plant` reads it; the parts of pc
    identification does not touch, input bounds, initial state, quantisation, envelope, are
    pc's), or with rig=True as a rig file (`load_rig_plant`: plus the coil lag and force)."""
    p = pc.params
    head = [f"# Identified by `maglev-hil identify` from {r.source}:",
            f"# {r.samples} samples at {r.period_s * 1e3:.4g} ms in {r.segments} segments; "
            "each estimate +- one standard deviation",
            "# (least-squares Jacobian, white residuals assumed):"]
    head += [f"#   {line}" for line in summary_lines(r)]
    if not rig:
        head += ["# Model (10) has no coil lag and no constant force: they are above, in the "
                 "rig file", f"# for --rig-plant and in the declared range{companions}."]
    body = [
        "model:",
        f"  m_kg: {r.m_kg!r}",
        f"  mu: {r.mu.value:.6g}",
        f"  g0_mps2: {p.g0_mps2!r}",
        f"  a: {r.a.value:.7g}",
        f"  b_m: {r.b_m.value:.7g}",
        f"  gap_sign: {r.gap_sign}",
        f"xi_star_m: {p.xi_star_m!r}",
        f"input: {{u_min: {p.u_min!r}, u_max: {p.u_max!r}}}",
        f"initial_state: {{x1_m: {pc.x0[0]!r}, x2_mps: {pc.x0[1]!r}}}",
        f"sensor: {{noise_std_m: {r.noise_std_m.value:.4g}, quantization_m: "
        f"{pc.sensor.quantization_m!r}, delay_samples: {r.delay_samples}}}",
        f"envelope: {{x1_m: {pc.envelope.x1_m!r}, x2_mps: {pc.envelope.x2_mps!r}}}",
    ]
    if rig:
        body += [f"coil: {{tau_s: {r.coil_tau_s.value:.4g}}}",
                 f"disturbance: {{force_n: {r.force_n.value:.4g}}}"]
    return "\n".join(head + body) + "\n"


def render_uncertainty(r: Identified) -> str:
    """The declared range as a controller config's `uncertainty:` section (paste it into
    the config the rig runs, and the pre-arm check simulates its corners)."""
    u = uncertainty_set(r)
    lines = [f"# The range of the rig identified from {r.source}, relative to its identified",
             f"# model: each estimate +- {RANGE_SIGMAS:g} standard deviations (at least "
             f"{RANGE_FLOOR * 100:g} %); the mass is",
             "# taken as known (m_rel 0), the force and the lag reach from 0 past the "
             "estimate. In the form",
             "# of a controller config's `uncertainty:` section: paste it into the config "
             "the rig runs.",
             "uncertainty:"]
    lines += [f"  {k}: {str(v).lower() if isinstance(v, bool) else format(v, 'g')}"
              for k, v in u.items()]
    return "\n".join(lines) + "\n"
