"""Benchmark: `maglev-hil identify` on a family of simulated rigs, true against estimated.

Each rig differs from the model (configs/plant/paper.yaml) as the must-show box does (m
+-10 %, a +-20 %, mu +-30 %, gap b - xi* +-5 %, a force of +-1 % m g0), has either gap sign,
a coil lag of 0-4 ms, 0 or 1 sample of sensor delay and a sensor noise of 2-20 um (1 um
quantisation). Its record: a closed-loop run (ppi_commission on the model, from (-5 mm, 0)) with
`identify.excitation` added to the input (a white PRBS of +-10 mV plus one of +-20 mV held
50 ms; the hold input is 12 mV).
Identification takes the rig's mass as weighed (known) and the model as its starting point.
Prints a row per rig (true / estimated, pass or fail) and the pass count for each bound:
sign right, a within 5 %, coil lag within 0.3 ms, delay exact, sigma within 10 %, b within
2 %. Exit status 0 when every rig passes every bound, 1 otherwise.

    python tools/bench_identify.py [--rigs 16] [--duration 10] [--seed 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time

import numpy as np
from tool_args import OneLineParser

from maglev_hil import identify
from maglev_hil.config import CONFIG_DIR, PlantConfig, SensorConfig, load_controller, load_plant
from maglev_hil.sim import RunSpec, simulate

#: the bounds of the issue: (name, test of a rig's true and identified values)
BOUNDS = ("sign", "a 5 %", "tau 0.3 ms", "delay", "sigma 10 %", "b 2 %")
CONTROLLER = "ppi_commission"  # the conservative controller: it holds every rig of the family


def make_rigs(n: int, seed: int, model: PlantConfig) -> list[PlantConfig]:
    """n rigs: signs alternate, delays alternate in pairs, lag and noise spread over their
    ranges, the box's mismatches drawn uniformly."""
    rng = np.random.default_rng(seed)
    p = model.params
    rigs = []
    for i in range(n):
        m_s, a_s, mu_s, gap_s = (1.0 + rng.uniform(-1, 1) * w for w in (0.1, 0.2, 0.3, 0.05))
        force = rng.uniform(-0.01, 0.01) * p.m_kg * p.g0_mps2
        params = dataclasses.replace(
            p, m_kg=p.m_kg * m_s, a=p.a * a_s, mu=p.mu * mu_s,
            b_m=p.xi_star_m + p.gap0_m * gap_s,
            gap_sign="paper" if i % 2 == 0 else "attracting")
        sensor = SensorConfig(noise_std_m=2e-6 * 10 ** ((i * 7 % n) / max(n - 1, 1)),
                              quantization_m=1e-6, delay_samples=(i // 2) % 2)
        rigs.append(dataclasses.replace(model, params=params, sensor=sensor,
                                        coil_tau_s=4e-3 * ((i * 5 % n) / max(n - 1, 1)),
                                        force_n=force, source=f"rig {i}"))
    return rigs


def record(model: PlantConfig, rig: PlantConfig, duration: float, seed: int
           ) -> identify.Record:
    """The rig's closed-loop record under the conservative controller and the PRBS."""
    cc = load_controller(CONFIG_DIR / "controllers" / f"{CONTROLLER}.yaml")
    n = int(round(duration / cc.period_s)) + 1
    exc = identify.excitation(n, seed, cc.period_s)
    spec = RunSpec(duration_s=duration, seed=seed, noise_std_m=rig.sensor.noise_std_m)
    rec = simulate(model, cc, spec, rig, excitation=exc)
    if rec.diverged:
        raise RuntimeError(f"{rig.source}: the closed loop diverged at {rec.diverged_at_s} s")
    return identify.Record(rec.t, rec.y, rec.u, rig.source)


def passes(rig: PlantConfig, r: identify.Identified) -> dict[str, bool]:
    p = rig.params
    return {"sign": r.gap_sign == p.gap_sign,
            "a 5 %": abs(r.a.value / p.a - 1.0) <= 0.05,
            "tau 0.3 ms": abs(r.coil_tau_s.value - rig.coil_tau_s) <= 0.3e-3,
            "delay": r.delay_samples == rig.sensor.delay_samples,
            "sigma 10 %": abs(r.noise_std_m.value / rig.sensor.noise_std_m - 1.0) <= 0.10,
            "b 2 %": abs(r.b_m.value / p.b_m - 1.0) <= 0.02}


def row(i: int, rig: PlantConfig, r: identify.Identified, ok: dict[str, bool]) -> str:
    p = rig.params
    cells = [
        f"{i:>2}", f"{p.gap_sign[:5]}/{r.gap_sign[:5]}",
        f"{p.a:.0f}/{r.a.value:.0f}", f"{rig.coil_tau_s * 1e3:.2f}/{r.coil_tau_s.value * 1e3:.2f}",
        f"{rig.sensor.delay_samples}/{r.delay_samples}",
        f"{rig.sensor.noise_std_m * 1e6:.2f}/{r.noise_std_m.value * 1e6:.2f}",
        f"{p.b_m * 1e3:.3f}/{r.b_m.value * 1e3:.3f}", f"{p.mu:.2f}/{r.mu.value:.2f}",
        f"{rig.force_n * 1e3:+.2f}/{r.force_n.value * 1e3:+.2f}", f"{r.elapsed_s:.1f}",
        "pass" if all(ok.values()) else "FAIL " + ",".join(k for k, v in ok.items() if not v),
    ]
    return "| " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rigs", type=int, default=16, help="rigs in the family (default 16)")
    parser.add_argument("--duration", type=float, default=10.0,
                        help="record length per rig [s] (default 10, at most 10)")
    parser.add_argument("--seed", type=int, default=7, help="the family's draw (default 7)")
    args = parser.parse_args(argv)
    if not 1 <= args.rigs <= 1000 or not 0.5 <= args.duration <= 10.0:
        parser.exit(2, f"{parser.prog}: error: --rigs in 1..1000, --duration in 0.5..10 s\n")
    model = load_plant(CONFIG_DIR / "plant" / "paper.yaml")
    rigs = make_rigs(args.rigs, args.seed, model)
    print(f"# {args.rigs} rigs, {args.duration:g} s records, seed {args.seed}; "
          f"{platform.machine()}, {platform.python_version()}, {_cpus()} CPUs")
    print("| rig | sign true/est | a | tau [ms] | delay | sigma [um] | b [mm] | mu | "
          "force [mN] | fit [s] | result |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    counts = dict.fromkeys(BOUNDS, 0)
    t0 = time.perf_counter()
    for i, rig in enumerate(rigs):
        rec = record(model, rig, args.duration, args.seed * 1000 + i)
        r = identify.identify(rec, model, mass_kg=rig.params.m_kg)
        ok = passes(rig, r)
        for k, v in ok.items():
            counts[k] += v
        print(row(i, rig, r, ok), flush=True)
    wall = time.perf_counter() - t0
    print("\n" + ", ".join(f"{k}: {v}/{len(rigs)}" for k, v in counts.items())
          + f"; {wall:.0f} s in all")
    return 0 if all(v == len(rigs) for v in counts.values()) else 1


def _cpus() -> int | None:
    import os

    return os.cpu_count()


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
