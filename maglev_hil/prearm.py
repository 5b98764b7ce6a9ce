"""The pre-arm check: a controller config simulated on the model before the coils are armed.

The main job calls `check` while it builds the run, before it touches the rig: the
controller config, with its estimator, is simulated on the controller's own model (the
`--plant` config) at the loop's period, from the model's initial state, with the readings
the model's sensor gives (its noise, one seeded draw; its quantisation and delay), for
`HORIZON_S`; and, if the config declares an `uncertainty:` set, at every corner of that set
at once (one vectorised batch: the rig's m, a, mu, gap b - xi* at their +- edges, the
constant force at +-, the coil lag at 0 and at its largest value, and, with
`either_gap_sign: true`, the rig's coil of either gap sign under the model's).

Each case is judged on what a rig would do, not on one sample: it is refused (`PrearmError`,
one line naming the case; the main job exits 2) if it leaves the model's envelope, if it
still oscillates about the set point in the last quarter of the horizon with an amplitude
above `LIMIT_CYCLE_M`, or if it ends neither settled nor approaching the set point. A case
that settles later than `SLOW_S`, or is still approaching at the horizon, is slow but stable:
a warning (`PrearmReport.warnings`), not a refusal.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from maglev_hil.config import UNCERTAINTY_KEYS, ControllerConfig, PlantConfig

#: The simulated time of the check [s]: several times the 0.27 s settling target, long
#: enough for a limit cycle to show as one (a slow approach looks the same for 0.3 s).
HORIZON_S = 2.0
#: An oscillation about the set point larger than this (half its peak to peak) at the
#: horizon is a limit cycle: refused.
LIMIT_CYCLE_M = 1.0e-4
#: Crossings of the set point in the last quarter that make a motion an oscillation.
OSCILLATION_CROSSINGS = 4
#: A case that settles later than this is slow: a warning.
SLOW_S = 0.5

#: uncertainty key -> RigFamily field and how an edge value maps to it
_EDGE = {"m_rel": "m_scale", "a_rel": "a_scale", "mu_rel": "mu_scale",
         "gap_rel": "gap_scale", "force_rel": "force_rel", "coil_tau_s": "coil_tau_s",
         "either_gap_sign": "sign_rel"}


class PrearmError(ValueError):
    """The config would not hold the disc: one line (which case, what it did, when)."""


@dataclass(frozen=True)
class PrearmReport:
    cases: int  # runs simulated: the model, plus the corners of the uncertainty set
    horizon_s: float
    period_s: float
    elapsed_s: float  # wall time of the check
    worst_final_abs_x1_m: float
    worst_settling_s: float  # nan if some case had not settled at the horizon
    warnings: tuple[str, ...] = ()  # slow but stable cases, one line each


def corners(uncertainty: dict[str, float]) -> list[dict[str, float]]:
    """The corners of a declared uncertainty set as RigFamily field values (the model first)."""
    keys = [k for k in UNCERTAINTY_KEYS if k in uncertainty and uncertainty[k]]
    out: list[dict[str, float]] = [{}]
    if not keys:
        return out
    for signs in itertools.product((-1.0, 1.0), repeat=len(keys)):
        c: dict[str, float] = {}
        for k, sgn in zip(keys, signs, strict=True):
            v = uncertainty[k]
            if k == "coil_tau_s":
                c[_EDGE[k]] = v if sgn > 0 else 0.0
            elif k == "either_gap_sign":
                c[_EDGE[k]] = sgn
            elif k == "force_rel":
                c[_EDGE[k]] = sgn * v
            else:
                c[_EDGE[k]] = 1.0 + sgn * v
        out.append(c)
    return out


def _describe(c: dict[str, float]) -> str:
    if not c:
        return "on the model"
    parts = []
    for key, field in _EDGE.items():
        if field in c:
            v = c[field]
            if key == "coil_tau_s":
                parts.append(f"coil lag {v * 1e3:g} ms")
            elif key == "either_gap_sign":
                parts.append("the model's gap sign" if v > 0 else "the other gap sign")
            elif key == "force_rel":
                parts.append(f"force {v * 100:+g} % m*g0")
            else:
                parts.append(f"{key.removesuffix('_rel')} {100 * (v - 1):+g} %")
    return "at the uncertainty edge " + ", ".join(parts)


def check(cc: ControllerConfig, pc: PlantConfig, period_s: float,
          horizon_s: float = HORIZON_S) -> PrearmReport:
    """Simulate `cc` on the model `pc` at `period_s` (and at its uncertainty set's corners);
    raises PrearmError on the first case that diverges, keeps a limit cycle or goes nowhere."""
    from maglev_hil.sim import RigFamily, RunSpec, simulate_family

    t0 = time.perf_counter()
    cs = corners(dict(cc.uncertainty))
    fam = RigFamily(**{f: np.array([c.get(f, RigFamily.__dataclass_fields__[f].default)
                                    for c in cs], dtype=float) for f in RigFamily.FIELDS})
    # two RK4 steps per period: the plant's own dynamics (38 rad/s open loop; the coil lag
    # is integrated exactly) need no more to judge stability, and the check is in every start
    spec = RunSpec(duration_s=horizon_s, period_s=period_s, substeps=2)
    late = ((0.5 * horizon_s, 0.75 * horizon_s), (0.75 * horizon_s, horizon_s))
    r = simulate_family(pc, cc, fam, [0] * len(cs), spec, window=late[1], extents=late)
    name = f"pre-arm check: {cc.name} ({cc.discretization}, T = {period_s * 1e3:g} ms)"
    (lo1, hi1), (lo2, hi2) = r.x1_extents
    amplitude = 0.5 * (hi2 - lo2)
    oscillates = r.x1_crossings[1] >= OSCILLATION_CROSSINGS
    far1 = np.maximum(np.abs(lo1), np.abs(hi1))
    far2 = np.maximum(np.abs(lo2), np.abs(hi2))
    settled = np.isfinite(r.settling_time_s)
    warnings = []
    for i, c in enumerate(cs):
        where = f"{name} {_describe(c)}"
        if np.isfinite(r.diverged_at_s[i]):
            raise PrearmError(f"{where} diverged: it left the envelope |x1| < "
                              f"{pc.envelope.x1_m:g} m, |x2| < {pc.envelope.x2_mps:g} m/s at "
                              f"t = {r.diverged_at_s[i] * 1e3:.0f} ms of a {horizon_s:g} s "
                              f"simulation; not arming")
        if oscillates[i] and amplitude[i] > LIMIT_CYCLE_M:
            raise PrearmError(f"{where} keeps a limit cycle: it still oscillates about the "
                              f"set point by +-{amplitude[i] * 1e3:.2g} mm after "
                              f"{0.75 * horizon_s:g} s (refused above "
                              f"{LIMIT_CYCLE_M * 1e3:g} mm); not arming")
        if not settled[i]:
            if far2[i] < far1[i]:
                warnings.append(f"{where} is slow: still approaching the set point at "
                                f"{horizon_s:g} s (|x1| = {far2[i] * 1e3:.2g} mm)")
                continue
            raise PrearmError(f"{where} does not settle: |x1| up to {far2[i] * 1e3:.2g} mm "
                              f"after {0.75 * horizon_s:g} s, no nearer the set point than "
                              f"before; not arming")
        if r.settling_time_s[i] > SLOW_S:
            warnings.append(f"{where} is slow: it settles in "
                            f"{r.settling_time_s[i]:.2f} s (> {SLOW_S:g} s)")
    return PrearmReport(len(cs), horizon_s, period_s, time.perf_counter() - t0,
                        float(np.max(r.final_abs_x1_m)), float(np.max(r.settling_time_s)),
                        tuple(warnings))
