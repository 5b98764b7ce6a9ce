"""Disturbances that are not constant (issue 15): before / after tables.

For each controller config, on a family of rigs drawn in the must-show box (printed gap
sign, the must-show sensor: 4.32 um noise, 1 um quantisation, one sample of delay, known to
the model), it prints the mean residual and the residual deviation of the measured position
over the last 2 s of each run, under

* a ramp force of 0.5, 1 and 2 % m g0 per second (from t = 0.5 s), and
* a sinusoidal force of 1 % m g0 at 5 Hz and at 20 Hz,

with the estimator as the config has it ("before": today's constant-bias Kalman filter) and
with the ramp bias model (`estimator.bias_model: ramp`, "after"), and with a resonator at
the sine's (known) frequency (`estimator.periodic_hz`); then the anti-windup
before (conditional integration) and after ("applied") on the model rig, under a driver
bound that noise touches and a force pulse that saturates it; and where offset removal ends
with an undithered quantised sensor.

    python tools/bench_disturbance.py [--controller ft_ppi_tuned --controller ppi_tuned]
        [--rigs 4] [--seeds 2] [--duration 6] [--bias-rate-std S]
        [--tables force,resonator,saturation,sensor]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time

import numpy as np

from maglev_hil.config import (
    DEFAULT_PLANT,
    ConfigError,
    ControllerConfig,
    PlantConfig,
    SensorConfig,
    load_controller,
    load_plant,
    resolve_config,
)
from maglev_hil.plant import hold_input
from maglev_hil.sim import RigFamily, RunSpec, simulate_family
from maglev_hil.study import MUST_SHOW_SENSOR, draw_family

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tool_args import OneLineParser, positive  # noqa: E402

#: (label, RigFamily fields) of the force cases; ramps in m g0 per second
CASES: list[tuple[str, dict[str, float]]] = [
    ("none", {}),
    ("ramp 0.5 %/s", {"ramp_rel_per_s": 0.005, "ramp_start_s": 0.5}),
    ("ramp 1 %/s", {"ramp_rel_per_s": 0.01, "ramp_start_s": 0.5}),
    ("ramp 2 %/s", {"ramp_rel_per_s": 0.02, "ramp_start_s": 0.5}),
    ("sine 1 % at 5 Hz", {"sine_rel": 0.01, "sine_hz": 5.0}),
    ("sine 1 % at 20 Hz", {"sine_rel": 0.01, "sine_hz": 20.0}),
]
FAMILY_SEED = 11


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 < v <= 1000:
        raise argparse.ArgumentTypeError(f"must be in 1..1000, got {text!r}")
    return v


def _duration(text: str) -> float:
    v = positive(text)
    if not 2.5 <= v <= 600.0:
        raise argparse.ArgumentTypeError(f"must be in 2.5..600 s (the window is the last "
                                         f"2 s), got {text!r}")
    return v


def default_rate_std(cc: ControllerConfig) -> float:
    """The ramp model's bias-rate noise for a config: its own if it has the ramp model, else
    max(0.01, 2 x bias_std) (measured: ft_ppi_tuned 0.01, +0.4 % deviation on the family;
    ppi_tuned 0.027; a larger one costs deviation, a smaller one leaves a slow tail)."""
    e = cc.estimator
    return e.bias_rate_std if e.bias_model == "ramp" else max(0.01, 2.0 * e.bias_std)


def before(cc: ControllerConfig) -> ControllerConfig:
    """The config as today's code ran it: constant bias, conditional integration."""
    return dataclasses.replace(cc, anti_windup="conditional", estimator=dataclasses.replace(
        cc.estimator, bias_model="constant"))


def after(cc: ControllerConfig, rate_std: float) -> ControllerConfig:
    """The config with the ramp bias model and anti-windup "applied"."""
    return dataclasses.replace(cc, anti_windup="applied", estimator=dataclasses.replace(
        cc.estimator, bias_model="ramp", bias_rate_std=rate_std))


def _columns(rigs: dict[str, np.ndarray], seeds: int) -> tuple[dict[str, np.ndarray], int]:
    """The family's rigs x the force cases x seeds, one column each."""
    n = next(iter(rigs.values())).size
    per_case = n * seeds
    cols: dict[str, list[float]] = {f: [] for f in RigFamily.FIELDS}
    for _, forces in CASES:
        for i in range(n):
            for _ in range(seeds):
                for f in RigFamily.FIELDS:
                    default = RigFamily.__dataclass_fields__[f].default
                    v = forces.get(f, rigs[f][i] if f in rigs else default)
                    cols[f].append(float(v))  # type: ignore[arg-type]
    return {f: np.array(v) for f, v in cols.items()}, per_case


def force_table(pc: PlantConfig, cc: ControllerConfig, args: argparse.Namespace) -> list[str]:
    rigs = draw_family(args.rigs, FAMILY_SEED)
    cols, per = _columns(rigs, args.seeds)
    seeds = list(range(len(cols["m_scale"])))
    spec = RunSpec(duration_s=args.duration)
    win = (args.duration - 2.0, args.duration)
    res = {}
    for label, c in (("before", before(cc)), ("after", after(cc, args.bias_rate_std))):
        res[label] = simulate_family(pc, c, RigFamily(**cols), seeds, spec, window=win)
    out = [f"**{cc.name}** ({args.rigs} rigs x {args.seeds} seeds per case; mean over the "
           f"runs of each run's mean residual / residual deviation over {win[0]:g}..{win[1]:g} "
           f"s, measured y; stable runs)", "",
           "| force | mean residual before [m] | after [m] | deviation before [um] | after "
           "[um] | stable before / after |", "|---|---|---|---|---|---|"]
    for j, (label, _) in enumerate(CASES):
        sl = slice(j * per, (j + 1) * per)
        b, a = res["before"], res["after"]
        out.append(f"| {label} | {np.mean(b.mean_residual_m[sl]):.2e} | "
                   f"{np.mean(a.mean_residual_m[sl]):.2e} | "
                   f"{1e6 * np.mean(b.std_residual_m[sl]):.2f} | "
                   f"{1e6 * np.mean(a.std_residual_m[sl]):.2f} | "
                   f"{int(b.stable[sl].sum())} / {int(a.stable[sl].sum())} of {per} |")
    return out


def resonator_table(pc: PlantConfig, cc: ControllerConfig,
                    args: argparse.Namespace) -> list[str]:
    """A resonator at the sine's frequency (known), on the ramp model: the rows no force (its
    cost), the sine at that frequency, and the sine 5 % off it (a resonator mistuned)."""
    rigs = draw_family(args.rigs, FAMILY_SEED)
    n = args.rigs * args.seeds
    base = {k: np.repeat(v, args.seeds) for k, v in rigs.items()}
    d = args.duration
    win = (d - 2.0, d)
    out = [f"**{cc.name}**, a resonator at a known frequency (`periodic_hz`, periodic_std "
           f"{cc.estimator.periodic_std:g}, on the ramp model; {n} runs per row; deviation "
           f"over {win[0]:g}..{win[1]:g} s)", "",
           "| resonator | force | deviation before [um] | ramp model [um] | ramp model + "
           "resonator [um] |", "|---|---|---|---|---|"]
    for hz in (5.0, 20.0):
        rows = [("none", 0.0, hz), (f"1 % at {hz:g} Hz", 0.01, hz),
                (f"1 % at {1.05 * hz:g} Hz (5 % off)", 0.01, 1.05 * hz)]
        cols = {k: np.tile(v, len(rows)) for k, v in base.items()}
        cols["sine_rel"] = np.repeat([r[1] for r in rows], n)
        cols["sine_hz"] = np.repeat([r[2] for r in rows], n)
        seeds = list(range(n)) * len(rows)
        ramp = after(cc, args.bias_rate_std)
        res = dataclasses.replace(ramp, estimator=dataclasses.replace(ramp.estimator,
                                                                      periodic_hz=hz))
        sd = [simulate_family(pc, c, RigFamily(**cols), seeds, RunSpec(duration_s=d),
                              window=win).std_residual_m for c in (before(cc), ramp, res)]
        for j, (label, _, _) in enumerate(rows):
            sl = slice(j * n, (j + 1) * n)
            out.append(f"| {hz:g} Hz | {label} | " + " | ".join(
                f"{1e6 * np.mean(v[sl]):.2f}" for v in sd) + " |")
    return out


def saturation_table(pc: PlantConfig, cc: ControllerConfig,
                     args: argparse.Namespace) -> list[str]:
    us = hold_input(pc.params)
    seeds = list(range(args.seeds * args.rigs))
    d = args.duration
    # from the set point: a bound near u* is a statement about the steady state (a lift from
    # -5 mm against u_min = 0.97 u* cannot brake the disc, whatever the anti-windup)
    set_point = RunSpec(duration_s=d, x0=(0.0, 0.0))
    win = (d - 2.0, d)
    pulse = {"pulse_rel": -1.0, "pulse_start_s": 1.0, "pulse_end_s": 1.04}
    rows = [
        ("controller bound u_min = 0.97 u* (noise touches it)", {"u_min": 0.97 * us}, {},
         False),
        ("controller bound u_min = 0.99 u*", {"u_min": 0.99 * us}, {}, False),
        ("rig-only bound u_min = 0.99 u* (before: the estimator told the command; after: "
         "told the applied input)", {}, {"rig_u_min": 0.99 * us}, True),
        ("the same, lifted from x1(0) = -5 mm (the lift saturates the rig's bound)", {},
         {"rig_u_min": 0.99 * us, "lift": 1.0}, True),
        ("controller bound u_max = 1.5 u*, pulse -100 % m g0 for 40 ms at 1 s",
         {"u_max": 1.5 * us}, pulse, False),
        ("rig-only bound u_max = 1.5 u*, the same pulse", {}, {"rig_u_max": 1.5 * us, **pulse},
         True),
    ]
    out = [f"**{cc.name}**, anti-windup on the model rig ({len(seeds)} seeds, from the set "
           f"point; u* = {us:.5f} V the hold input; mean residual over "
           f"{win[0]:g}..{win[1]:g} s; the pulse rows also the overshoot: the largest x1 above "
           "the set point after the pulse, true position)", "",
           "| case | mean residual before [m] | after [m] | overshoot after the pulse before / "
           "after [m] |", "|---|---|---|---|"]
    for label, bounds, forces, tell in rows:
        vals, peaks = [], []
        forces = dict(forces)
        spec = RunSpec(duration_s=d) if forces.pop("lift", 0.0) else set_point
        for which, c in (("before", before(cc)), ("after", after(cc, args.bias_rate_std))):
            c = dataclasses.replace(c, estimator=cc.estimator, **bounds)  # the config's bias
            r = simulate_family(pc, c, RigFamily(**forces), seeds, spec, window=win,
                                keep=len(seeds) if forces.get("pulse_rel") else 0,
                                tell_applied=tell and which == "after")
            # from the set point the settling band is empty: stable = stayed in the envelope
            held = ~np.isfinite(r.diverged_at_s)
            vals.append(f"{np.mean(r.mean_residual_m):.2e}" if held.all()
                        else f"{int((~held).sum())} of {len(seeds)} diverged")
            if "x1" in r.series:
                t = r.series["t"]
                peaks.append(f"{np.max(r.series['x1'][t >= 1.04]):.2e}")
        out.append(f"| {label} | {vals[0]} | {vals[1]} | {' / '.join(peaks) or '-'} |")
    return out


def sensor_table(pc: PlantConfig, cc: ControllerConfig, args: argparse.Namespace) -> list[str]:
    rigs = draw_family(args.rigs, FAMILY_SEED)
    n = args.rigs * args.seeds
    cols = {k: np.repeat(v, args.seeds) for k, v in rigs.items()}
    d = args.duration
    win = (d - 2.0, d)
    out = [f"**{cc.name}** (after), quantised sensors on the family ({n} runs; true = the "
           f"disc's mean position over {win[0]:g}..{win[1]:g} s)", "",
           "| sensor | mean \\|measured mean\\| [m] | mean \\|true mean\\| [m] | largest "
           "\\|true mean\\| [m] |", "|---|---|---|---|"]
    for label, sigma, q in (("noise 4.32 um, 1 um steps (dithered by its noise)", 4.32e-6,
                             1e-6),
                            ("noise 4.32 um, 10 um steps", 4.32e-6, 10e-6),
                            ("noise 0.2 um, 10 um steps (undithered)", 0.2e-6, 10e-6)):
        sensor = SensorConfig(noise_std_m=sigma, quantization_m=q, delay_samples=1)
        model = dataclasses.replace(pc, sensor=sensor)
        r = simulate_family(model, after(cc, args.bias_rate_std), RigFamily(**cols),
                            list(range(n)), RunSpec(duration_s=d), window=win, keep=n)
        t = r.series["t"]
        true = np.mean(r.series["x1"][(t >= win[0]) & (t <= win[1])], axis=0)
        out.append(f"| {label} | {np.mean(np.abs(r.mean_residual_m)):.2e} | "
                   f"{np.mean(np.abs(true)):.2e} | {np.max(np.abs(true)):.2e} |")
    return out


TABLES = {"force": force_table, "resonator": resonator_table, "saturation": saturation_table,
          "sensor": sensor_table}


def _tables(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",")]
    bad = [t for t in names if t not in TABLES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown table(s) {', '.join(bad) or text!r} "
                                          f"(expected some of {', '.join(TABLES)})")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(prog="bench_disturbance.py", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", action="append", default=None,
                    help="a controller config (packaged name or path); repeat for several "
                         "(default: ft_ppi_tuned and ppi_tuned)")
    ap.add_argument("--rigs", type=_positive_int, default=4, help="rigs of the family")
    ap.add_argument("--seeds", type=_positive_int, default=2, help="noise seeds per rig")
    ap.add_argument("--duration", type=_duration, default=6.0,
                    help="seconds per run; the window is the last 2 s")
    ap.add_argument("--bias-rate-std", type=positive, default=None,
                    help="the ramp model's bias-rate process noise (m/s^3 per sample); "
                         "default: the config's if it has the ramp model, else "
                         "max(0.01, 2 x its bias_std), what was measured to cost least")
    ap.add_argument("--tables", type=_tables, default=",".join(TABLES),
                    help=f"which tables, comma-separated (default: all of {','.join(TABLES)})")
    args = ap.parse_args(argv)
    try:
        pc = load_plant(DEFAULT_PLANT)
        ccs = [load_controller(resolve_config(c, "controllers"))
               for c in (args.controller or ["ft_ppi_tuned", "ppi_tuned"])]
    except ConfigError as e:
        ap.error(str(e))
    bad = [c.name for c in ccs if c.estimator.kind != "kalman"]
    if bad:
        ap.error(f"{', '.join(bad)}: the bias models need estimator.kind: kalman")
    model = dataclasses.replace(pc, sensor=MUST_SHOW_SENSOR)
    t0 = time.perf_counter()
    print(f"# bench_disturbance: {platform.node()}, {platform.processor() or platform.machine()}"
          f", {os.cpu_count()} CPUs, Python {platform.python_version()}, numpy {np.__version__}"
          f"; {' '.join(sys.argv[1:]) or '(defaults)'}\n")
    given = args.bias_rate_std
    for cc in ccs:
        args.bias_rate_std = given or default_rate_std(cc)
        print(f"## {cc.name}: the ramp model with bias_rate_std {args.bias_rate_std:g}\n")
        for name in args.tables:
            table = TABLES[name](pc if name == "sensor" else model, cc, args)
            print("\n".join(table) + "\n", flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
