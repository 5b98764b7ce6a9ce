"""Every shipped controller x plant pair on rigs of both gap signs, beside its pre-arm verdict.

For each pair: the pre-arm check (accepted or refused, its time, its warnings), then the
family of `maglev_hil.families` (N rigs drawn in the issue's box + its 4 hardest corners,
per rig gap sign, x seeds; the model unchanged): runs stable, worst and mean settling, mean
residual sd and |mean residual|. "agree": the check accepts exactly when every run of the
family the config declares is stable (the box on both rig signs with `either_gap_sign`, on the
model's sign with a box alone, the model itself without `uncertainty:`). Then the paper's
experiment: an attracting rig under the printed-sign
model with a 3.75 ms coil lag (docs/control-study.md).

    python tools/bench_sign_family.py                 # every pair, 12 + 4 rigs, 2 seeds, 10 s
    python tools/bench_sign_family.py --controller ft_ppi_tuned --plant paper --duration 3
    python tools/bench_sign_family.py --prearm-only      # the check's time per pair, 3 rounds
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tool_args import OneLineParser, positive  # noqa: E402

from maglev_hil.config import (  # noqa: E402
    CONFIG_DIR,
    ControllerConfig,
    PlantConfig,
    load_controller,
    load_plant,
)
from maglev_hil.families import SignRow, run_both_signs  # noqa: E402
from maglev_hil.prearm import PrearmError, check  # noqa: E402
from maglev_hil.sim import RigFamily, RunSpec, simulate_family  # noqa: E402

CONTROLLERS = sorted(p.stem for p in (CONFIG_DIR / "controllers").glob("*.yaml"))
PLANTS = sorted(p.stem for p in (CONFIG_DIR / "plant").glob("*.yaml"))


def _ms(v: float) -> str:
    return "-" if math.isnan(v) else f"{v * 1e3:.0f}"


def _holds_what_it_declares(pc: PlantConfig, cc: ControllerConfig, rows: list[SignRow],
                            duration_s: float) -> bool:
    """Stable on the family the config declares: the box on both rig signs
    (`either_gap_sign`), on the model's sign (a box alone), or the model itself (none)."""
    if cc.uncertainty.get("either_gap_sign"):
        return all(r.stable == r.runs for r in rows)
    if cc.uncertainty:
        return rows[0].stable == rows[0].runs
    r = simulate_family(pc, cc, RigFamily(), [0, 1, 2, 3],
                        RunSpec(duration_s=duration_s, period_s=cc.period_s),
                        window=(0.5 * duration_s, duration_s))
    return bool(r.stable.all())


def _time_prearm(controllers: list[str], plants: list[str], rounds: int) -> int:
    """The check's wall time per pair, each of `rounds` rounds."""
    print(f"{'controller':18s} {'plant':14s} cases  verdict  wall time per round [s]")
    for plant in plants:
        pc = load_plant(CONFIG_DIR / "plant" / f"{plant}.yaml")
        for name in controllers:
            cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
            times, verdict, cases = [], "accepts", 0
            for _ in range(rounds):
                t0 = time.perf_counter()
                try:
                    cases = check(cc, pc, cc.period_s).cases
                except PrearmError:
                    verdict = "refuses"
                times.append(time.perf_counter() - t0)
            print(f"{name:18s} {plant:14s} {cases:5d}  {verdict:8s} "
                  + " ".join(f"{t:.2f}" for t in times))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--controller", action="append", choices=CONTROLLERS,
                   help="a shipped controller (repeatable; default: all)")
    p.add_argument("--plant", action="append", choices=PLANTS,
                   help="a shipped plant (repeatable; default: all)")
    p.add_argument("--rigs", type=int, default=12, help="rigs drawn per gap sign (+4 corners)")
    p.add_argument("--seeds", type=int, default=2, help="noise seeds per rig (default: 2)")
    p.add_argument("--seed", type=int, default=7, help="the family's draw (default: 7)")
    p.add_argument("--duration", type=positive, default=10.0, help="seconds per run")
    p.add_argument("--prearm-only", action="store_true",
                   help="only time the pre-arm check of each pair (--rounds times)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of --prearm-only")
    args = p.parse_args(argv)
    if args.prearm_only:
        return _time_prearm(args.controller or CONTROLLERS, args.plant or PLANTS, args.rounds)
    print(f"rigs: {args.rigs} drawn (seed {args.seed}) + 4 corners per rig gap sign, "
          f"x {args.seeds} seeds, {args.duration:g} s; settling in ms, residuals over the "
          f"second half")
    print(f"{'controller':18s} {'plant':14s} {'pre-arm':9s} {'s':>5s} {'rig sign':12s} "
          f"{'stable':>7s} {'worst':>6s} {'mean':>5s} {'sd um':>6s} {'|mean| um':>9s} agree")
    for plant in args.plant or PLANTS:
        pc = load_plant(CONFIG_DIR / "plant" / f"{plant}.yaml")
        for name in args.controller or CONTROLLERS:
            cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
            t0 = time.perf_counter()
            try:
                rep = check(cc, pc, cc.period_s)
                verdict = "accepts" + ("*" if rep.warnings else "")
            except PrearmError:
                verdict = "refuses"
            spent = time.perf_counter() - t0
            rows = run_both_signs(pc, cc, args.rigs, args.seeds, args.seed, args.duration)
            agree = (verdict != "refuses") == _holds_what_it_declares(pc, cc, rows,
                                                                      args.duration)
            for i, r in enumerate(rows):
                head = (f"{name:18s} {plant:14s} {verdict:9s} {spent:5.2f}" if i == 0
                        else " " * 49)
                print(f"{head} {r.sign:12s} {r.stable:3d}/{r.runs:<3d} "
                      f"{_ms(r.worst_settling_s):>6s} {_ms(r.mean_settling_s):>5s} "
                      f"{r.mean_std_residual_m * 1e6:6.2f} "
                      f"{r.mean_abs_mean_residual_m * 1e6:9.4f} "
                      f"{('yes' if agree else 'NO') if i == 0 else ''}")
    print("\nthe paper's experiment: an attracting rig under the printed-sign model "
          "(configs/plant/paper.yaml), 3.75 ms coil lag, 10 s, seeds 0-1, sd over 8-10 s")
    pc = load_plant(CONFIG_DIR / "plant" / "paper.yaml")
    for name in args.controller or CONTROLLERS:
        cc = load_controller(CONFIG_DIR / "controllers" / f"{name}.yaml")
        r = simulate_family(pc, cc, RigFamily(sign_rel=-1.0, coil_tau_s=3.75e-3), [0, 1],
                            RunSpec(duration_s=10.0, period_s=cc.period_s), window=(8.0, 10.0))
        if np.isfinite(r.diverged_at_s).any():
            print(f"  {name:18s} diverges at {np.nanmin(r.diverged_at_s):.3f} s")
        else:
            print(f"  {name:18s} settling {np.max(r.settling_time_s):.3f} s, sd "
                  f"{np.mean(r.std_residual_m):.3g} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
