"""Robust tuning of gains and estimator parameters over a family of mismatched rigs (CMA-ES).

The search runs pycma's CMA-ES (`cma`, Hansen's reference implementation) in the logarithms
of k1, k2, k3 and the Kalman filter's accel_std and bias_std. Each generation's whole
population is evaluated in one vectorised batch per gap sign (`sim.simulate_family` with
per-column gains and Kalman gains): columns = candidates x rigs x seeds.

The cost of a candidate, over every run of the family:

    cost = w_settle * worst settling / settle_ref + w_dev * mean deviation / dev_ref
         + w_res * mean |mean residual| / res_ref + w_energy * mean energy / energy_ref

with the issue's targets as references (FT: 0.27 s, 6e-6 m, 2.32e-5 m; P-PI: 0.22 s,
9.13e-6 m, 4.87e-5 m: Table II's settling times and mean residuals, `paper.PAPER_TABLE_II`,
P-PI's deviation too; FT's deviation target is the issue's own, under Table II's 1.00e-5 m)
and energy_ref the paper gains' energy on the model (6e-3 J); a
candidate that diverges or fails to settle on any member costs PENALTY plus the share of
such runs (stability on every member is a constraint, not a weight). The family: random
rigs in the must-show box plus its four hardest corners (largest and smallest input gain,
with the largest coil lag and either force) on each gap sign of the rig, all under the one
model the controller is given (its printed sign on an attracting rig is a mismatch too).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from maglev_hil.config import ControllerConfig, EstimatorConfig, Gains, PlantConfig, SensorConfig
from maglev_hil.paper import PAPER_TABLE_II
from maglev_hil.plant import GapSign

PENALTY = 1.0e3

#: the paper's gains, where a search starts: (7)+(15) and (2)+(14)
START = {"ft_ppi": {"k1": 12.65, "k2": 3.45, "k3": 8.35, "alpha": 0.75},
         "ppi": {"k1": 40.0, "k2": 18.0, "k3": 180.0, "alpha": 1.0}}
#: the issue's targets per law: worst settling [s], deviation [m], |mean residual| [m]; all
#: Table II's but FT's deviation (the issue's 6e-6 m, under the table's 1.00e-5 m)
_FT, _PPI = PAPER_TABLE_II["ft_ppi_experiment"], PAPER_TABLE_II["ppi"]
TARGETS = {"ft_ppi": (_FT["settling_time_s"], 6.0e-6, _FT["mean_residual_m"]),
           "ppi": (_PPI["settling_time_s"], _PPI["std_residual_m"], _PPI["mean_residual_m"])}
ENERGY_REF_J = 6.0e-3
PARAMS = ("k1", "k2", "k3", "accel_std", "bias_std")
#: search bounds in the parameters themselves (log-uniform box)
BOUNDS = {"k1": (1.0, 200.0), "k2": (0.2, 100.0), "k3": (0.2, 2000.0),
          "accel_std": (1e-3, 50.0), "bias_std": (1e-4, 50.0)}


@dataclass(frozen=True)
class Weights:
    settle: float = 1.0
    dev: float = 2.0
    res: float = 1.0
    energy: float = 0.1


@dataclass(frozen=True)
class TuneFamily:
    """The rigs a candidate is scored on: {RigFamily field: array} per rig gap sign, seeds."""

    rigs: dict[GapSign, dict[str, np.ndarray]]  # the rigs' gap sign -> fields
    seeds_per_rig: int
    duration_s: float
    window: tuple[float, float]
    description: str


def hard_corners(box: dict[str, float]) -> dict[str, np.ndarray]:
    """The box's four hardest corners: input gain largest / smallest x force + / -, with the
    largest coil lag; mu at its low edge (least damping)."""
    m, a, g = box["m_rel"], box["a_rel"], box["gap_rel"]
    rows = []
    for sgn_l in (1.0, -1.0):  # +1: the largest input gain (m, a, gap at their low edges)
        for f in (1.0, -1.0):
            rows.append({"m_scale": 1 - sgn_l * m, "a_scale": 1 - sgn_l * a,
                         "mu_scale": 1 - box["mu_rel"], "gap_scale": 1 - sgn_l * g,
                         "force_rel": f * box["force_rel"], "coil_tau_s": box["coil_tau_s"]})
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def drawn_with_corners(n: int, seed: int, box: Mapping[str, float]) -> dict[str, np.ndarray]:
    """n rigs drawn in the box (`study.draw_family`) plus its four hardest corners:
    {RigFamily field: array}."""
    from maglev_hil.study import draw_family

    fam = draw_family(n, seed, box)
    c = hard_corners(dict(box))
    return {k: np.concatenate([v, c[k]]) for k, v in fam.items()}


def make_family(rigs: int, seed: int, box: dict[str, float], seeds_per_rig: int = 1,
                duration_s: float = 3.0, signs: tuple[GapSign, ...] = ("paper", "attracting"),
                corners: bool = True) -> TuneFamily:
    from maglev_hil.study import draw_family

    out = {sign: (drawn_with_corners if corners else draw_family)(rigs, seed + 1000 * i, box)
           for i, sign in enumerate(signs)}
    n = rigs + (4 if corners else 0)
    return TuneFamily(out, seeds_per_rig, duration_s, (0.5 * duration_s, duration_s),
                      f"{n} rigs per gap sign ({rigs} drawn with seed {seed} in the box "
                      f"{box}{' + its 4 hardest corners' if corners else ''}) x "
                      f"{seeds_per_rig} seed(s) x rig gap signs {list(signs)} (one model), "
                      f"{duration_s:g} s runs, residuals over "
                      f"{0.5 * duration_s:g}..{duration_s:g} s")


def evaluate(population: np.ndarray, law: str, model: PlantConfig, sensor: SensorConfig,
             period_s: float, noise_std_m: float, family: TuneFamily,
             weights: Weights = Weights(), alpha: float | None = None) -> tuple[np.ndarray,
                                                                                list[dict]]:
    """Costs of candidates (rows: k1, k2, k3, accel_std, bias_std) and their metrics."""
    from maglev_hil.control.ppi import GainArrays
    from maglev_hil.sim import RigFamily, RunSpec, simulate_family

    pop = np.atleast_2d(population)
    c = pop.shape[0]
    alpha = START[law]["alpha"] if alpha is None else alpha
    per: dict[str, list[np.ndarray]] = {"settle": [], "dev": [], "res": [], "energy": [],
                                        "stable": []}
    for sign, rigs in family.rigs.items():
        n_rigs = next(iter(rigs.values())).size
        reps = n_rigs * family.seeds_per_rig
        cols = {k: np.tile(np.repeat(v, family.seeds_per_rig), c) for k, v in rigs.items()}
        seeds = np.tile(np.arange(reps) + (0 if sign == "paper" else 50_000), c)
        cand = np.repeat(np.arange(c), reps)
        gains = GainArrays(pop[cand, 0], pop[cand, 1], pop[cand, 2], alpha)
        est = {"accel_std": pop[cand, 3], "bias_std": pop[cand, 4]}
        # the rig's sign, under the one model the controller is given (a rig's coil may
        # attract where the model's printed sign repels: the controller must hold both)
        cols["sign_rel"] = np.full(cand.size, 1.0 if sign == model.params.gap_sign else -1.0)
        pc = dataclasses.replace(model, sensor=sensor)
        cc = tuned_config("search", law, pop[0], period_s, alpha)
        spec = RunSpec(duration_s=family.duration_s, period_s=period_s,
                       noise_std_m=noise_std_m)
        r = simulate_family(pc, cc, RigFamily(**cols), seeds, spec, rig_sensor=sensor,
                            gains=gains, estimator_params=est, window=family.window)
        per["settle"].append(r.settling_time_s.reshape(c, reps))
        per["dev"].append(r.std_residual_m.reshape(c, reps))
        per["res"].append(np.abs(r.mean_residual_m).reshape(c, reps))
        per["energy"].append(r.energy_j.reshape(c, reps))
        per["stable"].append(r.stable.reshape(c, reps))
    st_ref, dev_ref, res_ref = TARGETS[law]
    arr = {k: np.concatenate(v, axis=1) for k, v in per.items()}
    costs = np.empty(c)
    info = []
    for i in range(c):
        stable = arr["stable"][i]
        m: dict[str, float] = {"stable": int(stable.sum()), "runs": int(stable.size)}
        if not stable.all():
            costs[i] = PENALTY * (1.0 + float(np.mean(~stable)))
        else:
            m.update(worst_settling_s=float(np.max(arr["settle"][i])),
                     mean_settling_s=float(np.mean(arr["settle"][i])),
                     mean_deviation_m=float(np.mean(arr["dev"][i])),
                     mean_abs_mean_residual_m=float(np.mean(arr["res"][i])),
                     mean_energy_j=float(np.mean(arr["energy"][i])))
            costs[i] = (weights.settle * m["worst_settling_s"] / st_ref
                        + weights.dev * m["mean_deviation_m"] / dev_ref
                        + weights.res * m["mean_abs_mean_residual_m"] / res_ref
                        + weights.energy * m["mean_energy_j"] / ENERGY_REF_J)
        m["cost"] = float(costs[i])
        info.append(m)
    return costs, info


def tuned_config(name: str, law: str, x: np.ndarray, period_s: float,
                 alpha: float | None = None, **extra: Any) -> ControllerConfig:
    alpha = START[law]["alpha"] if alpha is None else alpha
    k1, k2, k3, acc, bias = (float(v) for v in x)
    return ControllerConfig(name=name, gains=Gains(k1, k2, k3, alpha), period_s=period_s,
                            discretization="implicit",
                            estimator=EstimatorConfig("kalman", 0.003, acc, bias, True),
                            **extra)


def search(law: str, model: PlantConfig, sensor: SensorConfig, period_s: float,
           noise_std_m: float, family: TuneFamily, evaluations: int = 300,
           popsize: int = 10, seed: int = 1, weights: Weights = Weights(),
           alpha: float | None = None, sigma0: float = 0.5,
           log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """CMA-ES over log(k1, k2, k3, accel_std, bias_std) from the paper's gains; returns the
    best candidate, its cost and metrics, and the history."""
    import cma

    s = START[law]
    x0 = np.log([s["k1"], s["k2"], s["k3"], 0.05, 0.01])
    lo = np.log([BOUNDS[p][0] for p in PARAMS])
    hi = np.log([BOUNDS[p][1] for p in PARAMS])
    opts = {"seed": seed, "popsize": popsize, "bounds": [lo.tolist(), hi.tolist()],
            "maxfevals": evaluations, "verbose": -9, "tolfun": 1e-4}
    es = cma.CMAEvolutionStrategy(x0.tolist(), sigma0, opts)
    best: dict[str, Any] = {"cost": math.inf}
    history = []
    # the start itself is scored first: the result is never worse than the paper's gains
    c0, i0 = evaluate(np.exp(x0)[None, :], law, model, sensor, period_s, noise_std_m, family,
                      weights, alpha)
    best = {"x": np.exp(x0), "cost": float(c0[0]), "metrics": i0[0]}
    history.append({"generation": 0, "best": float(c0[0])})
    n_eval = 1
    t0 = time.perf_counter()
    gen = 0
    while not es.stop() and n_eval < evaluations:
        gen += 1
        xs = es.ask()
        pop = np.exp(np.array(xs))
        costs, info = evaluate(pop, law, model, sensor, period_s, noise_std_m, family,
                               weights, alpha)
        es.tell(xs, costs.tolist())
        n_eval += len(xs)
        i = int(np.argmin(costs))
        if costs[i] < best["cost"]:
            best = {"x": pop[i], "cost": float(costs[i]), "metrics": info[i]}
        history.append({"generation": gen, "best": float(costs[i])})
        if log is not None:
            log(f"generation {gen}: {n_eval} evaluations, best {best['cost']:.4f} "
                f"(this generation {costs[i]:.4f}), {time.perf_counter() - t0:.0f} s")
    best["evaluations"] = n_eval
    best["history"] = history
    best["cma_version"] = getattr(cma, "__version__", "?")
    return best


def stderr_log(msg: str) -> None:
    print(f"tune: {msg}", file=sys.stderr, flush=True)
