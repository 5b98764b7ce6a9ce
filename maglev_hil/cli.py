"""Command-line entry: argument parsing only; the work is in run, sim and repro.

    maglev-hil [--transport virtual] [options]   the main job: the 1 ms loop against a rig
    maglev-hil simulate [options]                 an offline simulation of the paper's maths
    maglev-hil reproduce --out DIR                the paper's figures and tables

Every error a user can cause ends in one line on stderr and a documented exit status
(maglev_hil.exitcodes); never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from maglev_hil import exitcodes
from maglev_hil.config import (
    CONFIG_DIR,
    DEFAULT_CONTROLLER,
    DEFAULT_PLANT,
    ConfigError,
    load_controller,
    load_plant,
)

PROG = "maglev-hil"
SUBCOMMANDS = ("simulate", "reproduce")
EXIT_HELP = """exit status:
  0  the run completed (or was stopped by the user)
  1  simulate: the state left its envelope (diverged; the main job reports that as a
     safety fault, 3)
  2  bad input: a config, an option or a file
  3  a safety fault stopped the run
  4  the transport could not be opened or failed
"""


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (plus the usage) and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(exitcodes.BAD_INPUT)


def _finite_float(text: str, ok, requirement: str) -> float:
    """A finite float that satisfies `ok`, else argparse's one-line error."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and ok(v)):
        raise argparse.ArgumentTypeError(f"{requirement}, got {text!r}")
    return v


def _positive_float(text: str) -> float:
    return _finite_float(text, lambda v: v > 0.0, "must be a positive number")


def _non_negative_float(text: str) -> float:
    return _finite_float(text, lambda v: v >= 0.0, "must be >= 0")


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _runs(text: str) -> int:
    v = _seed(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


#: The most samples one simulation may hold (10 series of float64: ~8 GB); beyond this a
#: --duration / --period-s pair is a typo, not a plan.
MAX_SAMPLES = 100_000_000


def _x0(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        x1, x2 = (float(s) for s in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected X1,X2 in metres and m/s (e.g. -5e-3,0), got {text!r}") from None
    if not (math.isfinite(x1) and math.isfinite(x2)):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return x1, x2


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", type=Path, default=DEFAULT_PLANT, metavar="FILE",
                   help="plant config YAML (default: "
                        f"{DEFAULT_PLANT.relative_to(CONFIG_DIR.parent)})")
    p.add_argument("--controller", type=Path, default=DEFAULT_CONTROLLER, metavar="FILE",
                   help="controller config YAML (default: "
                        f"{DEFAULT_CONTROLLER.relative_to(CONFIG_DIR.parent)})")


def simulate_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog=f"{PROG} simulate",
        description="Simulate the closed loop offline. 'continuous' integrates the paper's "
        "continuous-time loop (consistent implicit scheme at a fine step, ideal sensor); "
        "'sampled' runs the controller at period T with zero-order hold, sensor noise and the "
        "velocity estimator, as on the rig.",
        epilog=EXIT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_arguments(p)
    p.add_argument("--mode", choices=("continuous", "sampled"), default="sampled",
                   help="default: sampled")
    p.add_argument("--feedback", choices=("true", "estimated"), default=None,
                   help="feed the controller the true state (ideal sensor) or the noisy "
                        "measured position and the estimated velocity (default: true in "
                        "continuous mode, estimated in sampled mode)")
    p.add_argument("--duration", type=_positive_float, default=10.0, metavar="S",
                   help="simulated time in seconds (default: 10)")
    p.add_argument("--period-s", type=_positive_float, default=None, metavar="T",
                   help="controller period (sampled; default: the controller config's) or "
                        "integration step (continuous; default: 1e-5)")
    p.add_argument("--discretization", choices=("explicit", "implicit"), default=None,
                   help="default: the controller config's (continuous mode: implicit)")
    p.add_argument("--noise-std", type=_non_negative_float, default=None, metavar="M",
                   help="sensor noise standard deviation in metres (default: the plant config's)")
    p.add_argument("--seed", type=_seed, default=0, help="noise seed, >= 0 (default: 0)")
    p.add_argument("--x0", type=_x0, default=None, metavar="X1,X2",
                   help="initial state in m and m/s (default: the plant config's)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="write the time series to FILE (.npz or .csv)")
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object on stdout instead of a summary")
    return p


def _simulate(argv: Sequence[str]) -> int:
    from maglev_hil.metrics import compute_metrics
    from maglev_hil.sim import RunSpec, simulate

    args = simulate_parser().parse_args(argv)
    if args.out is not None and args.out.suffix not in (".npz", ".csv"):
        return _fail(f"--out {args.out}: unknown format {args.out.suffix!r} (use .npz or .csv)")
    pc = load_plant(args.plant)
    cc = load_controller(args.controller)
    if args.x0 is not None and not (abs(args.x0[0]) < pc.envelope.x1_m
                                    and abs(args.x0[1]) < pc.envelope.x2_mps):
        return _fail(f"--x0: {args.x0[0]},{args.x0[1]} lies outside the envelope |x1| < "
                     f"{pc.envelope.x1_m} m, |x2| < {pc.envelope.x2_mps} m/s of {pc.source}")
    spec = RunSpec(mode=args.mode, duration_s=args.duration, period_s=args.period_s,
                   discretization=args.discretization, feedback=args.feedback,
                   noise_std_m=args.noise_std, seed=args.seed, x0=args.x0)
    step = spec.resolved(pc, cc).period_s
    if args.duration / step > MAX_SAMPLES:
        return _fail(f"--duration {args.duration:g} s at a {step:g} s step is "
                     f"{args.duration / step:.3g} samples (at most {MAX_SAMPLES:.0e})")
    if step > args.duration:
        return _fail(f"--period-s {step:g} is longer than --duration {args.duration:g}")
    rec = simulate(pc, cc, spec)
    metrics = compute_metrics(rec.t, rec.x1, rec.y, rec.f_u).to_dict()
    if args.out is not None:
        try:
            rec.save(args.out)
        except OSError as exc:
            return _fail(f"--out {args.out}: {exc.strerror}")
    result = {"diverged": rec.diverged, "diverged_at_s": rec.diverged_at_s,
              "metrics": metrics, "run": rec.info}
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        _print_summary(result, args.out)
    return exitcodes.DIVERGED if rec.diverged else exitcodes.OK


def _fmt(v: object, unit: str) -> str:
    return "n/a" if v is None else f"{v:.4g} {unit}"


def _print_summary(r: dict, out: Path | None) -> None:
    run, m = r["run"], r["metrics"]
    print(f"{run['controller']}: {run['mode']}, {run['discretization']}, "
          f"T = {run['period_s']:g} s, feedback {run['feedback']}, "
          f"noise {run['noise_std_m']:g} m, seed {run['seed']}, {run['duration_s']:g} s")
    if r["diverged"]:
        print(f"DIVERGED at t = {r['diverged_at_s']:.4f} s (state left the envelope)")
    print(f"  settling time (5 %)   {_fmt(m['settling_time_s'], 's')}")
    print(f"  overshoot             {_fmt(m['overshoot_m'], 'm')}")
    print(f"  mean residual 8-10 s  {_fmt(m['mean_residual_m'], 'm')} (measured)")
    print(f"  std residual 8-10 s   {_fmt(m['std_residual_m'], 'm')} (measured)")
    print(f"  energy (16)           {_fmt(m['energy_j'], 'J')}")
    print(f"  final |x1|            {_fmt(m['final_abs_x1_m'], 'm')}")
    if out is not None:
        print(f"  time series written to {out}")


def _reproduce(argv: Sequence[str]) -> int:
    from maglev_hil import repro

    p = _Parser(prog=f"{PROG} reproduce",
                description="Regenerate the paper's Figs. 3-8, 12, 13 as PNG files and a "
                "Markdown table of our metrics beside Tables II and III.", epilog=EXIT_HELP,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--runs", type=_runs, default=10,
                   help="seeded sampled-data runs per controller for the Table III "
                        "comparison (default: 10)")
    args = p.parse_args(argv)
    return repro.reproduce(args.out, runs=args.runs)


def _run(argv: Sequence[str]) -> int:
    from maglev_hil import run

    p = _Parser(
        prog=PROG,
        description="Run the 1 ms control loop against a rig (the main job). Subcommands: "
        f"'{PROG} simulate --help' (offline simulation), '{PROG} reproduce --help' "
        "(the paper's figures).",
        epilog=EXIT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_arguments(p)
    run.add_run_arguments(p)
    return run.run_main(p.parse_args(argv))


def _fail(message: str, status: int = exitcodes.BAD_INPUT) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "simulate":
            return _simulate(argv[1:])
        if argv and argv[0] == "reproduce":
            return _reproduce(argv[1:])
        return _run(argv)
    except ConfigError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return exitcodes.OK


if __name__ == "__main__":
    raise SystemExit(main())
