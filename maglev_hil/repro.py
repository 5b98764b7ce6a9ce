"""Reproduce the paper's simulation figures and put our metrics beside its tables.

`reproduce(out_dir)` writes Figs. 3-8, 12 and 13 (continuous-time simulations, ideal sensor)
as PNG files, figures of the 1 ms sampled-data runs that docs/paper/errata.md discusses, and
`results.md` (plus `results.json`) with every figure we compute next to the paper's. Nothing
in the tables is typed in by hand except the paper's own numbers and the independent RK4
reference, which are labelled as such. The tables depend only on the configs and `runs`
(`write_tables`), so a rerun on the same machine rewrites them byte for byte; the run's
wall time goes to stdout.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil import exitcodes
from maglev_hil.config import CONFIG_DIR, DEFAULT_PLANT, load_controller, load_plant
from maglev_hil.files import check_writable, save_figure, write_text
from maglev_hil.metrics import aggregate, compute_metrics
from maglev_hil.paper import PAPER_TABLE_II, PAPER_TABLE_III
from maglev_hil.plant import hold_input
from maglev_hil.sim import RunSpec, SimRecord, simulate, simulate_batch

# The paper's numbers (Tables II and III, section V), for the side-by-side tables only.
SIGMA_DEFAULT, SIGMA_STRESS = 4.32e-6, 1.87e-5
LABEL = {"ft_ppi_sim": "finite-time P-PI (7), gains (13)",
         "ft_ppi_experiment": "finite-time P-PI (7), gains (15)",
         "ppi": "P-PI (2), gains (14)"}


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _fig(plt, path: Path, title: str, panels: list[tuple], xlabel: str = "t [s]",
         sharex: bool = True) -> None:
    """panels: (t, series list of (y, label), ylabel, kwargs) drawn one above the other.

    kwargs: log (log y axis), ylim, legend, label (the panel's own heading), xlabel (under
    this panel too), hline ((y, label): a dashed reference level)."""
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 2.6 * len(panels)), sharex=sharex,
                             squeeze=False)
    fig.suptitle(title, fontsize=10)
    for ax, (t, series, ylabel, kw) in zip(axes[:, 0], panels, strict=True):
        for y, label in series:
            ax.plot(t, y, label=label, lw=1.2)
        if "hline" in kw:
            ax.axhline(kw["hline"][0], color="0.4", ls="--", lw=0.9, label=kw["hline"][1])
        ax.set_ylabel(ylabel)
        if kw.get("log"):
            ax.set_yscale("log")
        if "ylim" in kw:
            ax.set_ylim(*kw["ylim"])
        if "label" in kw:
            ax.set_title(kw["label"], fontsize=9, loc="left")
        if "xlabel" in kw:
            ax.set_xlabel(kw["xlabel"])
        ax.grid(True, alpha=0.3)
        if len(series) > 1 or kw.get("legend") or "hline" in kw:
            ax.legend(fontsize=8)
    if "xlabel" not in panels[-1][3]:
        axes[-1, 0].set_xlabel(xlabel)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _span(*arrays: np.ndarray, margin: float = 0.08) -> tuple[float, float]:
    """y limits that hold every value of `arrays`, with a margin of the range each side."""
    lo = min(float(np.min(a)) for a in arrays)
    hi = max(float(np.max(a)) for a in arrays)
    pad = margin * (hi - lo) or margin * max(abs(lo), abs(hi), 1e-30)
    return lo - pad, hi + pad


def _window(rec: SimRecord, t0: float, t1: float) -> slice:
    i, j = np.searchsorted(rec.t, [t0, t1])
    return slice(int(i), int(j) + 1)


def _first_time_below(rec: SimRecord, level: float) -> float | None:
    """The time from which |x1| stays at or below `level` to the end."""
    above = np.flatnonzero(np.abs(rec.x1) > level)
    if above.size == 0:
        return 0.0
    return None if above[-1] + 1 >= len(rec) else float(rec.t[above[-1] + 1])


def _metrics(rec: SimRecord) -> dict[str, Any]:
    return compute_metrics(rec.t, rec.x1, rec.y, rec.f_u).to_dict()


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    return format(v, spec)


def reproduce(out_dir: str | Path, runs: int = 10) -> int:
    """Write the figures and tables into out_dir; returns an exit status."""
    try:
        return _reproduce(out_dir, runs)
    except OSError as exc:  # the disk filled or the directory went away mid-run
        print(f"maglev-hil: error: --out {out_dir}: {exc.strerror or exc}", file=sys.stderr)
        return exitcodes.BAD_INPUT


def _reproduce(out_dir: str | Path, runs: int) -> int:
    from maglev_hil.deps import pyplot

    plt = pyplot()  # DependencyError: one line, before any work
    out = Path(out_dir)
    try:  # fail now, not after the runs: make the directory and prove it takes a file
        out.mkdir(parents=True, exist_ok=True)
        check_writable(out / "results.md")
    except OSError as exc:
        print(f"maglev-hil: error: --out {out}: {exc.strerror}", file=sys.stderr)
        return exitcodes.BAD_INPUT
    t_start = time.perf_counter()
    pc = load_plant(DEFAULT_PLANT)
    cc = {n: load_controller(CONFIG_DIR / "controllers" / f"{n}.yaml")
          for n in ("ft_ppi_sim", "ppi", "ft_ppi_experiment")}
    results: dict[str, Any] = {"runs": runs, "continuous": {}, "sampled_true": {},
                               "table_ii": {}, "table_iii": {}, "stress": {}}

    # -- continuous time: Figs. 3-8, 12, 13 ------------------------------------------------
    cont = {}
    for name in cc:
        _say(f"reproduce: continuous-time run of {name} (1 s at a 1e-5 s step)")
        rec = simulate(pc, cc[name], RunSpec(mode="continuous", duration_s=1.0))
        cont[name] = rec
        m = _metrics(rec)
        results["continuous"][name] = {
            "settling_time_s": m["settling_time_s"], "overshoot_m": m["overshoot_m"],
            "final_abs_x1_m": m["final_abs_x1_m"],
            "abs_x1_at_0_1_s": float(abs(rec.x1[np.searchsorted(rec.t, 0.1)])),
            "below_1e-20_from_s": _first_time_below(rec, 1e-20),
            "u0_v": float(rec.u[0]), "energy_j": m["energy_j"]}
    figs = [("fig03_ft_state.png", "ft_ppi_sim", "Fig. 3"), ("fig05_ppi_state.png", "ppi",
            "Fig. 5"), ("fig12_ft_new_gains_state.png", "ft_ppi_experiment", "Fig. 12")]
    for fname, name, fig in figs:
        rec = cont[name]
        w = _window(rec, 0.0, 0.5)
        _fig(plt, out / fname, f"{fig}: {LABEL[name]}, state (continuous time)",
             [(rec.t[w], [(rec.x1[w], "x1")], "x1 [m]", {}),
              (rec.t[w], [(rec.x2[w], "x2")], "x2 [m/s]", {})])
    u_hold = hold_input(pc.params)
    for fname, name, fig in [("fig04_ft_input.png", "ft_ppi_sim", "Fig. 4"),
                             ("fig06_ppi_input.png", "ppi", "Fig. 6"),
                             ("fig13_ft_new_gains_input.png", "ft_ppi_experiment", "Fig. 13")]:
        rec = cont[name]
        w, after, first = (_window(rec, 0.0, 0.5), _window(rec, 1e-3, 0.5),
                           _window(rec, 0.0, 1e-3))
        hold = (u_hold, f"hold input u* = {u_hold:.5f} V")
        _fig(plt, out / fname, f"{fig}: {LABEL[name]}, input u (continuous time)",
             [(rec.t[w], [(rec.u[w], "u")], "u [V]",
               {"label": f"(a) 0-0.5 s: the t = 0 spike, u(0) = {rec.u[0]:.3f} V"}),
              (rec.t[w], [(rec.u[w], "u")], "u [V]",
               {"label": "(b) the same, zoomed in on the input after the spike",
                "ylim": _span(rec.u[after], np.array([u_hold])), "hline": hold}),
              (rec.t[first] * 1e3, [(rec.u[first], "u")], "u [V]",
               {"label": "(c) the spike: the first millisecond", "xlabel": "t [ms]",
                "hline": hold})],
             sharex=False)
    rec = cont["ft_ppi_sim"]
    # the paper's Fig. 7 shows x1 from -4e-7 m to 0 over 0.084-0.11 s; ours gets there
    # earlier, so the window starts 5 ms before |x1| last exceeds 4e-7 m
    t_in = float(rec.t[np.flatnonzero(np.abs(rec.x1) > 4e-7)[-1]])
    w = _window(rec, t_in - 0.005, 0.11)
    _fig(plt, out / "fig07_ft_state_zoom.png",
         f"Fig. 7: finite-time P-PI, x1 from -4e-7 m to 0 ({t_in - 0.005:.3f}-0.11 s; "
         "below: |x1|, log scale)",
         [(rec.t[w], [(rec.x1[w], "x1")], "x1 [m]", {"ylim": (-4e-7, 0.5e-7)}),
          (rec.t[w], [(np.abs(rec.x1[w]) + 1e-30, "|x1|")], "|x1| [m]", {"log": True})])
    rec = cont["ppi"]
    w = _window(rec, 0.8, 1.0)
    # the axis is fitted to the data and holds 0: at 0.8-1 s x1 is ~1e-8 m, which the paper's
    # -4e-7..0 range of Fig. 7 would flatten into its top edge
    _fig(plt, out / "fig08_ppi_state_zoom.png",
         "Fig. 8: P-PI, x1 between 0.8 s and 1 s (below: |x1|, log scale)",
         [(rec.t[w], [(rec.x1[w], "x1")], "x1 [m]", {"ylim": _span(rec.x1[w], np.zeros(1))}),
          (rec.t[w], [(np.abs(rec.x1[w]), "|x1|")], "|x1| [m]", {"log": True})])

    # -- sampled at 1 ms, true state: explicit vs implicit ---------------------------------
    panels = []
    for letter, name in zip("abc", cc, strict=True):
        row: dict[str, dict[str, Any]] = {}
        for disc in ("explicit", "implicit"):
            rec = simulate(pc, cc[name], RunSpec(duration_s=1.0, feedback="true",
                                                 discretization=disc))
            row[disc] = {"diverged": rec.diverged, "diverged_at_s": rec.diverged_at_s,
                         "final_abs_x1_m": float(abs(rec.x1[-1]))}
        results["sampled_true"][name] = row
        ex = row["explicit"]
        ex_s = (f"diverges at {ex['diverged_at_s'] * 1e3:.0f} ms" if ex["diverged"]
                else "stable")
        panels.append((rec.t, [(np.abs(rec.x1) + 1e-30, "implicit")], "|x1| [m]",
                       {"log": True, "label": f"({letter}) {LABEL[name]}; explicit (forward "
                                              f"Euler) {ex_s}"}))
    _fig(plt, out / "sampled_1ms_implicit.png",
         "Sampled at 1 ms, true state fed back, implicit discretization: |x1|, log scale",
         panels)

    # -- sampled at 1 ms with sensor noise: Table II and III -------------------------------
    for sigma, key in ((SIGMA_DEFAULT, "table_ii"), (SIGMA_STRESS, "stress")):
        for name in ("ft_ppi_experiment", "ppi"):
            _say(f"reproduce: 10 s sampled run of {name}, sigma = {sigma:g} m, seed 0")
            rec = simulate(pc, cc[name], RunSpec(duration_s=10.0, noise_std_m=sigma, seed=0))
            results[key][name] = _metrics(rec) | {"diverged": rec.diverged}
            if sigma == SIGMA_DEFAULT:
                w = _window(rec, 0.0, 1.0)
                w2 = _window(rec, 8.0, 10.0)
                _fig(plt, out / f"sampled_noisy_{name}.png",
                     f"{LABEL[name]}: 1 ms, implicit, Kalman estimator, sigma = {sigma:g} m",
                     [(rec.t[w], [(rec.y[w], "measured"), (rec.x1[w], "true")], "x1 [m]", {}),
                      (rec.t[w2], [(rec.y[w2], "measured"), (rec.x1[w2], "true")],
                       "x1 [m], 8-10 s", {}),
                      (rec.t[w], [(rec.u[w], "u")], "u [V]", {})], sharex=False)
        for name in ("ft_ppi_experiment", "ppi"):
            if key != "table_ii":
                continue
            _say(f"reproduce: {runs} seeded 10 s runs of {name} (batch)")
            batch = simulate_batch(pc, cc[name], list(range(runs)),
                                   RunSpec(duration_s=10.0, noise_std_m=sigma))
            ms = []
            for i in range(runs):
                r = batch.run(i)
                ms.append(compute_metrics(r["t"], r["x1"], r["y"], r["f_u"]))
            results["table_iii"][name] = aggregate(ms)

    write_tables(out, results)
    print(f"reproduce: wrote {len(list(out.glob('*.png')))} figures, results.md and "
          f"results.json to {out} in {time.perf_counter() - t_start:.1f} s", flush=True)
    return exitcodes.OK


def write_tables(out: Path, results: dict[str, Any]) -> None:
    """Write results.json and results.md into `out`: functions of `results` alone (no clock,
    no path), so the same runs give the same bytes."""
    write_text(out / "results.json", json.dumps(results, indent=2, allow_nan=False) + "\n")
    write_text(out / "results.md", render_markdown(results))


def render_markdown(r: dict[str, Any]) -> str:
    """results.md from the results dict that `reproduce` builds (or reads from results.json)."""
    c, runs = r["continuous"], r["runs"]
    lines = [
        "# The paper's results beside ours",
        "",
        "Generated by `maglev-hil reproduce --out docs/paper` (`maglev_hil/repro.py`); every "
        "number in the *ours* columns is computed by that run. The plant is (10) with "
        "Table I, the sign printed in (10), x0 = (-5 mm, 0). The paper's typos and how we "
        "read them, and the *reference* figures (an independent fixed-step RK4 computation), "
        "are in [errata.md](errata.md).",
        "",
        "## Continuous time (Figs. 3-8, 12, 13): ideal sensor, consistent implicit scheme, "
        "step 1e-5 s",
        "",
        "| controller | 5 % settling, ours | reference (RK4 1e-5 s) | \\|x1(0.1 s)\\| | "
        "\\|x1\\| <= 1e-20 m from | \\|x1(1 s)\\| | u(0) |",
        "|---|---|---|---|---|---|---|",
    ]
    # the independent fixed-step RK4 reference (its script is in docs/paper/errata.md)
    rk4_settle = {"ft_ppi_sim": "0.0445 s", "ppi": "0.0758 s", "ft_ppi_experiment": "0.0444 s"}
    for name, row in c.items():
        below = row["below_1e-20_from_s"]
        lines.append(
            f"| {LABEL[name]} | {_fmt(row['settling_time_s'], '.4f')} s | {rk4_settle[name]} "
            f"| {_fmt(row['abs_x1_at_0_1_s'], '.2e')} m | "
            f"{'never' if below is None else _fmt(below, '.4f') + ' s'} | "
            f"{_fmt(row['final_abs_x1_m'], '.2e')} m | {_fmt(row['u0_v'], '.3f')} V |")
    lines += [
        "",
        "The paper: with (7) and (13), x1 reaches +-4.435e-21 m after 0.092 s (\"the limit of "
        "numerical calculation\"); (2) with (14) is still converging exponentially at "
        "0.8-1 s (Fig. 8). u(0) is the implicit law's first input, at the state predicted "
        "one step ahead; it tends to the explicit value (6.13 V for (13), 3.6 V for (14), "
        "1.32 V for (15)) as the step shrinks.",
        "",
        "## Sampled at 1 ms, true state fed back",
        "",
        "| controller | explicit (forward Euler) | implicit | \\|x1(1 s)\\|, implicit |",
        "|---|---|---|---|",
    ]
    for name, row in r["sampled_true"].items():
        ex, im = row["explicit"], row["implicit"]
        ex_s = (f"diverged at {ex['diverged_at_s'] * 1e3:.0f} ms" if ex["diverged"]
                else "stable")
        im_s = f"diverged at {im['diverged_at_s']:.3f} s" if im["diverged"] else "stable"
        lines.append(f"| {LABEL[name]} | {ex_s} | {im_s} | "
                     f"{_fmt(im['final_abs_x1_m'], '.2e')} m |")
    lines += [
        "",
        "## Table II: one run, 1 ms, implicit law, Kalman estimator, sigma = 4.32e-6 m, "
        "seed 0, 10 s",
        "",
        "Residuals are over 8-10 s on the *measured* position (as a rig sees it); the true "
        "position's are given too.",
        "",
        "| metric | FT P-PI (15), ours | paper | P-PI (14), ours | paper |",
        "|---|---|---|---|---|",
    ]
    t2 = r["table_ii"]
    for key, unit in (("settling_time_s", "s"), ("mean_residual_m", "m"),
                      ("std_residual_m", "m"), ("mean_residual_true_m", "m"),
                      ("std_residual_true_m", "m"), ("energy_j", "J"), ("overshoot_m", "m")):
        p_ft = PAPER_TABLE_II["ft_ppi_experiment"].get(key)
        p_pi = PAPER_TABLE_II["ppi"].get(key)
        lines.append(f"| {key} [{unit}] | {_fmt(t2['ft_ppi_experiment'][key])} | "
                     f"{_fmt(p_ft)} | {_fmt(t2['ppi'][key])} | {_fmt(p_pi)} |")
    lines += [
        "",
        f"## Table III: {runs} seeded runs (mean +- sample standard deviation)",
        "",
        "| metric | FT P-PI (15), ours | paper | P-PI (14), ours | paper |",
        "|---|---|---|---|---|",
    ]
    t3 = r["table_iii"]

    def agg(name: str, key: str) -> str:
        a = t3[name][key]
        if a["mean"] is None:
            return "—"
        sd = "" if a["std"] is None else f" +- {a['std']:.2g}"
        return f"{a['mean']:.3g}{sd}"

    for key, unit in (("settling_time_s", "s"), ("mean_residual_m", "m"),
                      ("std_residual_m", "m"), ("energy_j", "J")):
        lines.append(f"| {key} [{unit}] | {agg('ft_ppi_experiment', key)} | "
                     f"{_fmt(PAPER_TABLE_III['ft_ppi_experiment'].get(key))} | "
                     f"{agg('ppi', key)} | {_fmt(PAPER_TABLE_III['ppi'].get(key))} |")
    s = r["stress"]
    lines += [
        "",
        "## Stress case: sigma = 1.87e-5 m (the paper's noise figure read as a standard "
        "deviation in metres, see errata.md), one run, seed 0",
        "",
        "| metric | FT P-PI (15) | P-PI (14) |",
        "|---|---|---|",
    ]
    for key in ("settling_time_s", "mean_residual_m", "std_residual_m",
                "std_residual_true_m", "energy_j"):
        lines.append(f"| {key} | {_fmt(s['ft_ppi_experiment'][key])} | "
                     f"{_fmt(s['ppi'][key])} |")
    lines += [
        "",
        "## Reading the comparison",
        "",
        "- Our runs are simulations of the model the paper identified, with an estimator the "
        "paper does not describe, so they bound what the control law can do on that model; "
        "the paper's Tables II/III are measurements on a rig with its own disturbances.",
        "- Energy (16) with F_u in newtons from (9) is m*g*5 mm ~ 6e-3 J for this plant; the "
        "paper's 3.1559 J and 3.4207 J are about 500 times larger and cannot be reproduced "
        "from its own definitions as printed ([errata.md](errata.md)). Its *ratio* FT/P-PI "
        "(0.92, the finite-time law 7.7 % cheaper) is the figure that could be compared; "
        f"ours is {t2['ft_ppi_experiment']['energy_j'] / t2['ppi']['energy_j']:.2f} "
        "(Table II runs above).",
        "- The paper's settling times (0.22-0.27 s) are 3-5 times our model's; the "
        "continuous-time settling times agree with the independent RK4 reference.",
        "",
    ]
    return "\n".join(lines)
