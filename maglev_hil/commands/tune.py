"""`maglev-hil tune`: gains and estimator parameters by CMA-ES over a family of mismatched rigs."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from maglev_hil import exitcodes
from maglev_hil.commands._common import (
    bounded_int,
    config_file,
    config_help,
    fail,
    non_negative_float,
    positive_float,
)
from maglev_hil.config import DEFAULT_PLANT
from maglev_hil.deps import require
from maglev_hil.files import check_writable, write_text

DESCRIPTION = ("Tune a controller for rigs that differ from the model. Searches the gains "
               "k1, k2, k3 and the Kalman filter's accel_std and bias_std "
               "with CMA-ES (pycma) for a weighted cost (worst settling, deviation, |mean "
               "residual|, energy) over a seeded family of rigs that differ from --plant "
               "(the issue's box: m +-10 %, a +-20 %, mu +-30 %, gap +-5 %, coil lag 0-1 ms, "
               "force +-1 % of m*g0, both gap signs), subject to stability on every member; "
               "writes a controller config that records how it was tuned.")
#: 1: even the best candidate was unstable on some rig of the family (the config is written).
EXIT_STATUSES = (exitcodes.OK, exitcodes.DIVERGED, exitcodes.BAD_INPUT)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", type=config_file("plant"), default=DEFAULT_PLANT,
                   metavar="CONFIG", help=config_help("the controller's model", "plant",
                                                      default=DEFAULT_PLANT))
    p.add_argument("--controller-type", choices=("ft_ppi", "ppi"), required=True,
                   help="ft_ppi: (7), alpha = 3/4; ppi: (2)")
    p.add_argument("--period-s", type=positive_float, default=1e-3, metavar="T",
                   help="the controller period the gains are tuned for, written into the "
                        "config (default: 1e-3)")
    p.add_argument("--noise-std", type=non_negative_float, default=4.32e-6, metavar="M",
                   help="sensor noise std [m] (default: 4.32e-6)")
    p.add_argument("--quantization", type=non_negative_float, default=1e-6, metavar="M",
                   help="sensor quantisation [m] (default: 1e-6)")
    p.add_argument("--delay", type=bounded_int(0, 1), default=1, metavar="N",
                   help="sensor delay in samples, known to the model (default: 1)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.yaml",
                   help="the controller config to write (required); run it with --controller")
    p.add_argument("--name", default=None, help="the config's name (default: from --out)")
    p.add_argument("--evaluations", type=bounded_int(1, 100_000), default=300, metavar="N",
                   help="candidate evaluations (default: 300)")
    p.add_argument("--popsize", type=bounded_int(2, 200), default=10, metavar="N",
                   help="CMA-ES population: candidates per generation (default: 10)")
    p.add_argument("--rigs", type=bounded_int(1, 1000), default=12, metavar="N",
                   help="random rigs per gap sign, plus the box's 4 hardest corners "
                        "(default: 12)")
    p.add_argument("--seeds-per-rig", type=bounded_int(1, 100), default=1, metavar="N",
                   help="sensor-noise seeds per rig of the family (default: 1)")
    p.add_argument("--duration", type=positive_float, default=3.0, metavar="S",
                   help="run length of the search's runs; residuals over its second half "
                        "(default: 3)")
    p.add_argument("--seed", type=bounded_int(0), default=1, metavar="N",
                   help="the family's draw and the optimiser's seed (default: 1)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def main(args: argparse.Namespace) -> int:
    import dataclasses

    from maglev_hil import tuning
    from maglev_hil.config import SensorConfig, load_plant
    from maglev_hil.study import MUST_SHOW_BOX

    require("cma", "cma>=3.3")  # DependencyError: one line, before any work
    if args.out.suffix not in (".yaml", ".yml"):
        return fail(f"--out {args.out}: expected a .yaml file")
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        check_writable(args.out)  # fail now; written whole after the search
    except OSError as exc:
        return fail(f"--out {args.out}: {exc.strerror}")
    pc = load_plant(args.plant)
    sensor = SensorConfig(args.noise_std, args.quantization, args.delay)
    model = dataclasses.replace(pc, sensor=sensor)
    fam = tuning.make_family(args.rigs, args.seed, dict(MUST_SHOW_BOX), args.seeds_per_rig,
                             args.duration)
    t0 = time.perf_counter()
    best = tuning.search(args.controller_type, model, sensor, args.period_s, args.noise_std,
                         fam, evaluations=args.evaluations, popsize=args.popsize,
                         seed=args.seed, log=None if args.quiet else tuning.stderr_log)
    wall = time.perf_counter() - t0
    name = args.name or args.out.stem
    command = "maglev-hil tune " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    write_text(args.out, render(name, args.controller_type, best, args, fam, command, wall))
    m = best["metrics"]
    print(f"{name}: cost {best['cost']:.4f} after {best['evaluations']} evaluations in "
          f"{wall:.0f} s; stable {m['stable']}/{m['runs']}; wrote {args.out}", file=sys.stderr)
    return exitcodes.OK if best["cost"] < tuning.PENALTY else exitcodes.DIVERGED


def render(name: str, law: str, best: dict, args: argparse.Namespace, fam, command: str,
           wall: float) -> str:  # noqa: ANN001
    from maglev_hil.study import MUST_SHOW_BOX
    from maglev_hil.tuning import START, Weights

    k1, k2, k3, acc, bias = (float(v) for v in best["x"])
    m = best["metrics"]
    w = Weights()
    alpha = START[law]["alpha"]
    res = ", ".join(f"{k} {v:.4g}" for k, v in m.items() if k != "cost")
    family = (f"{fam.description}; sensor noise {args.noise_std:g} m, quantisation "
              f"{args.quantization:g} m, delay {args.delay}; T = {args.period_s:g} s")
    cost = (f"{w.settle} worst settling/ref + {w.dev} mean deviation/ref + {w.res} mean "
            f"|mean residual|/ref + {w.energy} mean energy/6e-3 J; refs = the issue's "
            f"targets; any unstable run: penalty {tuning_penalty()}")
    lines = [
        f"# {'Finite-time P-PI (7), alpha = 3/4' if law == 'ft_ppi' else 'Traditional P-PI (2)'}"
        f", tuned by `maglev-hil tune` (CMA-ES) for rigs that differ from the model.",
        "# The estimator's acceleration bias is fed into the implicit law's prediction",
        "# (feed_bias): zero steady-state error under mismatch (docs/control-study.md).",
        f"name: {name}",
        f"law: {law}",
    ]
    if law == "ft_ppi":
        lines.append(f"alpha: {alpha}")
    lines += [
        f"gains: {{k1: {k1:.6g}, k2: {k2:.6g}, k3: {k3:.6g}}}",
        f"period_s: {args.period_s:g}",
        "discretization: implicit",
        "bumpless: false",
        "estimator:",
        "  kind: kalman",
        f"  accel_std: {acc:.6g}",
        f"  bias_std: {bias:.6g}",
        "  feed_bias: true",
        "uncertainty:   # the family it was tuned on; the pre-arm check simulates its corners",
    ]
    lines += [f"  {k}: {v:g}" for k, v in MUST_SHOW_BOX.items()]
    lines += ["  either_gap_sign: true   # tuned on rigs of both gap signs under this model"]
    lines += [
        "tuning:",
        "  tool: maglev-hil tune",
        f"  optimiser: CMA-ES (pycma {best['cma_version']}), popsize {args.popsize}, in the "
        "logarithms of k1 k2 k3 accel_std bias_std, from the paper's gains",
        f"  command: {_q(command)}",
        f"  family: {_q(family)}",
        f"  cost: {_q(cost)}",
        f"  evaluations: {best['evaluations']}",
        f"  seed: {args.seed}",
        f"  best_cost: {best['cost']:.6g}",
        f"  result: {_q(res + f' (search family; {wall:.0f} s wall)')}",
    ]
    return "\n".join(lines) + "\n"


def tuning_penalty() -> str:
    from maglev_hil.tuning import PENALTY

    return f"{PENALTY:g}"


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'
