"""Benchmark: the sampled-data simulator against the way a user would otherwise write it.

The reference is the same closed loop (same controller, estimator and seeded sensor objects)
with the plant integrated by scipy's solve_ivp called once per control period, its tolerances
chosen as the loosest on a ladder whose trajectory error is no larger than ours (both measured
against a 64-substep RK4 run). Prints, for each controller:
  * one 10 s, 1 kHz run: our time, the reference's, and the ratio;
  * a batch of N seeded runs (vectorised across runs): our time per simulated run-second
    against the reference's per run-second (measured on a few reference runs), and the ratio.

    python tools/bench_sim.py [--runs 100] [--ref-runs 2] [--duration 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import platform
import sys
import time
from typing import NoReturn

import numpy as np
from scipy.integrate import solve_ivp

from maglev_hil.config import (
    CONFIG_DIR,
    DEFAULT_PLANT,
    ConfigError,
    load_controller,
    load_plant,
)
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.plant import rhs
from maglev_hil.sensor import SimulatedSensor
from maglev_hil.sim import RunSpec, simulate, simulate_batch

TOLERANCES = [(1e-3, 1e-6), (1e-4, 1e-7), (1e-5, 1e-8), (1e-6, 1e-9), (1e-8, 1e-11),
              (1e-10, 1e-13), (1e-12, 1e-15)]
#: The most samples one batch may hold (runs x duration at 1 kHz), as `simulate`'s cap: beyond
#: this a --runs / --duration pair is a typo, not a plan.
MAX_SAMPLES = 100_000_000


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _controllers(text: str) -> list[str]:
    """Comma-separated names of configs/controllers/NAME.yaml."""
    names = text.split(",")
    known = sorted(p.stem for p in (CONFIG_DIR / "controllers").glob("*.yaml"))
    for name in names:
        if name not in known:
            raise argparse.ArgumentTypeError(
                f"unknown controller {name!r} (known: {', '.join(known)})")
    return names


def reference_run(pc, cc, spec: RunSpec, rtol: float, atol: float) -> np.ndarray:
    """The closed loop with solve_ivp once per period; returns x1 at every sample."""
    spec = spec.resolved(pc, cc)
    p, period = pc.params, spec.period_s
    ctrl = build_controller(cc, pc, period, spec.discretization)
    est = build_estimator(cc, pc, period, spec.noise_std_m)
    sensor = SimulatedSensor(pc.sensor, spec.seed, spec.noise_std_m)
    n = int(round(spec.duration_s / period)) + 1
    x1s = np.empty(n)
    x = np.array(spec.x0, dtype=float)
    u = 0.0
    for k in range(n):
        x1s[k] = x[0]
        xh, vh = est.update(sensor.measure(float(x[0])), u)
        if spec.feedback == "true":
            xh, vh = float(x[0]), float(x[1])
        u = ctrl.update(xh, vh)
        sol = solve_ivp(
            lambda _t, s, u=u: rhs(s[0], s[1], u, p),
            (0.0, period),
            x,
            method="RK45",
            rtol=rtol,
            atol=atol,
        )
        x = sol.y[:, -1]
    return x1s


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=_positive_int, default=100,
                    help="batch size, >= 1 (default 100)")
    ap.add_argument("--ref-runs", type=_positive_int, default=2,
                    help="reference runs timed for the per-run-second figure, >= 1 (default 2)")
    ap.add_argument("--duration", type=_positive_seconds, default=10.0,
                    help="seconds per run, > 0 (default 10)")
    ap.add_argument("--controllers", type=_controllers, default="ft_ppi_experiment,ppi",
                    help="comma-separated names from configs/controllers/ "
                         "(default ft_ppi_experiment,ppi)")
    args = ap.parse_args(argv)
    if args.runs * args.duration * 1e3 > MAX_SAMPLES:
        ap.error(f"--runs {args.runs} x --duration {args.duration:g} s at 1 kHz is "
                 f"{args.runs * args.duration * 1e3:.3g} samples (at most {MAX_SAMPLES:.0e})")
    try:
        return _bench(args)
    except ConfigError as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")


def _bench(args: argparse.Namespace) -> int:
    pc = load_plant(DEFAULT_PLANT)
    print(
        f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}, "
        f"numpy {np.__version__}"
    )
    spec = RunSpec(duration_s=args.duration, seed=0)
    for name in args.controllers:
        cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
        # accuracy: ours and each tolerance against a 64-substep RK4 run, over 1 s
        short = dataclasses.replace(spec, duration_s=1.0)
        truth = simulate(pc, cc, dataclasses.replace(short, substeps=64)).x1
        ours_err = float(np.max(np.abs(simulate(pc, cc, short).x1 - truth)))
        rtol, atol = TOLERANCES[-1]
        for rt, at in TOLERANCES:
            err = float(np.max(np.abs(reference_run(pc, cc, short, rt, at) - truth)))
            if err <= ours_err:
                rtol, atol, ref_err = rt, at, err
                break
        else:
            ref_err = err
        print(
            f"\n[{name}] trajectory error over 1 s vs 64-substep RK4: ours {ours_err:.2e} m, "
            f"solve_ivp(RK45, rtol={rtol:g}, atol={atol:g}) {ref_err:.2e} m"
        )

        rec, t_ours = timed(lambda cc=cc: simulate(pc, cc, spec))
        _, t_ref = timed(lambda cc=cc, r=rtol, a=atol: reference_run(pc, cc, spec, r, a))
        print(
            f"  single {args.duration:g} s run at 1 kHz: ours {t_ours:.3f} s, "
            f"reference {t_ref:.3f} s, ratio {t_ref / t_ours:.1f}x"
        )

        seeds = list(range(args.runs))
        batch, t_batch = timed(lambda cc=cc, seeds=seeds: simulate_batch(pc, cc, seeds, spec))
        diverged = int(np.isfinite(batch.diverged_at_s).sum())
        ref_times = [t_ref]
        for s in range(1, args.ref_runs):
            ref_times.append(
                timed(
                    lambda cc=cc, s=s, r=rtol, a=atol: reference_run(
                        pc, cc, dataclasses.replace(spec, seed=s), r, a
                    )
                )[1]
            )
        ref_per = float(np.mean(ref_times)) / args.duration
        ours_per = t_batch / (args.runs * args.duration)
        print(
            f"  batch of {args.runs} seeded runs ({diverged} diverged): ours {t_batch:.2f} s = "
            f"{ours_per * 1e3:.3f} ms per run-second; reference {ref_per * 1e3:.1f} ms per "
            f"run-second (mean of {len(ref_times)} runs); ratio {ref_per / ours_per:.0f}x"
        )
        assert not rec.diverged
    return 0


if __name__ == "__main__":
    sys.exit(main())
