"""A report of one or more recordings: PNG figures in the style of the paper's (position,
input with a zoom past the initial spike, the converged part, the loop's timing histogram)
and a Markdown summary (`report.md`: the metrics per recording and their mean and spread,
the timing, how each recording was made). The output depends only on the recordings: the
same files give the same report."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.files import save_figure
from maglev_hil.records import FLAG_FINAL, FLAG_FRAME

#: Where the converged part starts when no recording settled: the paper's residual window.
ZOOM_FROM_S = 8.0
#: The input figure's zoomed panel starts after the initial transient.
INPUT_ZOOM_FROM_S = 0.05
BAND_FRAC = 0.05


def _label(s: dict[str, Any]) -> str:
    return Path(s["file"]).stem


def _series(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The cycles that used a sample: time, the trajectory (true where known), measured,
    command."""
    r = rows[((rows["flags"] & FLAG_FRAME) != 0) & ((rows["flags"] & FLAG_FINAL) == 0)]
    x1t = r["x1_true_m"]
    traj = x1t if r.size and np.all(np.isfinite(x1t)) else r["y_m"]
    return {"t": r["t_s"], "x1": traj, "y": r["y_m"], "u": r["u_cmd_v"],
            "truth": np.array(r.size > 0 and bool(np.all(np.isfinite(x1t))))}


def _span(arrays: list[np.ndarray], margin: float = 0.08) -> tuple[float, float] | None:
    vals = [a[np.isfinite(a)] for a in arrays]
    vals = [v for v in vals if v.size]
    if not vals:
        return None
    lo = min(float(v.min()) for v in vals)
    hi = max(float(v.max()) for v in vals)
    pad = margin * (hi - lo) or margin * max(abs(lo), abs(hi), 1e-30)
    return lo - pad, hi + pad


def figures(plt: Any, scores: list[dict[str, Any]], out: Path) -> list[Path]:
    """Write the PNGs into `out`; their paths, in order."""
    series = [(_label(s), _series(s["_rows"]), s) for s in scores]
    paths = [_position(plt, series, out / "position.png"),
             _input(plt, series, out / "input.png"),
             _zoom(plt, series, out / "position_zoom.png")]
    if any(s["timing"] is not None for s in scores):
        paths.append(_timing(plt, scores, out / "timing.png"))
    return paths


def _finish(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _legend(ax: Any, n: int) -> None:
    if n > 1 or ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7 if n > 4 else 8, ncol=2 if n > 6 else 1)


def _position(plt: Any, series: list, path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.6))
    x0s = [abs(float(d["x1"][0])) for _, d, _ in series if d["x1"].size]
    settled = [s["metrics"].get("settling_time_s") for _, _, s in series if s["metrics"]]
    settled = [v for v in settled if v is not None and math.isfinite(v)]
    t_end = max((float(d["t"][-1]) for _, d, _ in series if d["t"].size), default=0.0)
    early = min(t_end, max(0.2, 4.0 * max(settled, default=0.05)))
    for ax, upto, title in ((axes[0], None, "(a) the whole run"),
                            (axes[1], early, f"(b) the transient, t ≤ {early:.3g} s")):
        for label, d, _ in series:
            m = slice(None) if upto is None else d["t"] <= upto
            ax.plot(d["t"][m], d["x1"][m] * 1e3, lw=1.1,
                    label=f"{label} ({'true' if d['truth'] else 'measured'} x1)")
        ax.axhline(0.0, color="0.3", ls="--", lw=0.9, label="set point")
        if x0s:
            band = BAND_FRAC * max(x0s) * 1e3
            ax.axhspan(-band, band, color="0.85", alpha=0.5, lw=0, label="±5 % band")
        ax.set_ylabel("x1 [mm]")
        ax.set_title(title, fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
    axes[1].set_xlabel("t [s]")
    fig.suptitle("position x1 = ξ − ξ* against the set point", fontsize=10)
    _legend(axes[0], len(series))
    return _finish(plt, fig, path)


def _input(plt: Any, series: list, path: Path) -> Path:
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5.2), sharex=True)
    for label, d, _ in series:
        a.plot(d["t"], d["u"], lw=1.0, label=label)
        b.plot(d["t"], d["u"], lw=1.0, label=label)
    a.set_title("(a) input u after the safety supervisor", fontsize=9, loc="left")
    b.set_title(f"(b) the same, y axis fitted to t ≥ {INPUT_ZOOM_FROM_S:g} s", fontsize=9,
                loc="left")
    lim = _span([d["u"][d["t"] >= INPUT_ZOOM_FROM_S] for _, d, _ in series])
    if lim is not None:
        b.set_ylim(*lim)
    for ax in (a, b):
        ax.set_ylabel("u [V]")
        ax.grid(True, alpha=0.3)
    b.set_xlabel("t [s]")
    _legend(a, len(series))
    return _finish(plt, fig, path)


def _zoom(plt: Any, series: list, path: Path) -> Path:
    settled = [s["metrics"].get("settling_time_s") for _, _, s in series if s["metrics"]]
    settled = [v for v in settled if v is not None and math.isfinite(v)]
    t_end = max((float(d["t"][-1]) for _, d, _ in series if d["t"].size), default=0.0)
    start = max(settled) if settled else ZOOM_FROM_S
    if start >= t_end:
        start = 0.0
    fig, ax = plt.subplots(figsize=(7, 3.2))
    shown = []
    for label, d, _ in series:
        m = d["t"] >= start
        ax.plot(d["t"][m], d["y"][m] * 1e6, lw=0.6, alpha=0.6, label=f"{label} measured")
        shown.append(d["y"][m])
        if d["truth"]:
            ax.plot(d["t"][m], d["x1"][m] * 1e6, lw=1.1, label=f"{label} true")
    ax.axhline(0.0, color="0.3", ls="--", lw=0.9)
    vals = np.concatenate(shown) if shown else np.empty(0)
    vals = vals[np.isfinite(vals)]
    if vals.size:  # the band edge the record starts at is not what this figure is about
        lo, hi = np.percentile(vals * 1e6, [0.05, 99.95])
        pad = 0.15 * (hi - lo) or 1.0
        ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x1 [µm]")
    ax.set_title(f"converged part (t ≥ {start:.3g} s{', the latest settling' if settled else ''})",
                 fontsize=10)
    ax.grid(True, alpha=0.3)
    _legend(ax, len(series))
    return _finish(plt, fig, path)


def _timing(plt: Any, scores: list[dict[str, Any]], path: Path) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.2))
    panels = (("compute_ns", "compute [µs]"), ("wake_latency_ns", "wake-up latency [µs]"),
              ("period_error", "|period error| [µs]"))
    for ax, (key, title) in zip(axes, panels, strict=True):
        for s in scores:
            t = s["_timing"]
            if not t:
                continue
            if key == "period_error":
                iv = t.get("timing_interval_ns")
                if iv is None or iv.size < 2 or s["run"].get("free_run"):
                    continue
                v = np.abs(iv[1:] - float(s["run"]["period_s"]) * 1e9) / 1e3
            else:
                a = t.get(f"timing_{key}")
                if a is None or (key == "wake_latency_ns" and s["run"].get("free_run")):
                    continue
                v = a / 1e3
            v = v[v > 0] if key != "compute_ns" else v
            if v.size:
                bins = np.logspace(np.log10(max(v.min(), 0.01)), np.log10(v.max() * 1.01), 60)
                ax.hist(v, bins=bins, histtype="step", label=_label(s))
        if ax.patches:
            ax.set_xscale("log")
            ax.set_yscale("log")
        else:
            ax.text(0.5, 0.5, "n/a (free run: no wall-clock period)", ha="center",
                    va="center", transform=ax.transAxes, fontsize=8, color="0.4")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("µs")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("cycles")
    _legend(axes[0], len(scores))
    return _finish(plt, fig, path)


def _f(v: Any, spec: str = ".4g") -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


#: The summary table's metric columns.
COLUMNS = (("settling_time_s", "settling [s]"), ("overshoot_m", "overshoot [m]"),
           ("mean_residual_m", "mean residual [m]"), ("std_residual_m", "std residual [m]"),
           ("energy_j", "energy (16) [J]"), ("iae_m_s", "IAE [m s]"))


#: Every file a report may write; report.md's last line lists those it did (`MANIFEST`), so a
#: later report into the same directory replaces or removes only those.
FILES = ("report.md", "position.png", "input.png", "position_zoom.png", "timing.png")
MANIFEST = "<!-- maglev-hil report files: "


def manifest(text: str) -> set[str] | None:
    """The files a report.md says its report wrote (of `FILES` only), or None: not one of
    ours. A report.md of ours from before the manifest: its heading, and every name."""
    lines = text.splitlines()
    for ln in reversed(lines[-3:]):
        if ln.startswith(MANIFEST) and ln.endswith("-->"):
            return set(ln[len(MANIFEST):-3].split()) & set(FILES)
    return set(FILES) if lines[:1] == ["# maglev-hil report"] else None


def markdown(scores: list[dict[str, Any]], agg: dict[str, Any], pngs: list[Path]) -> str:
    """report.md: the recordings, their metrics (and mean ± std), timing, figures, origin;
    last, the manifest of the files written."""
    out = ["# maglev-hil report", "",
           f"{len(scores)} recording(s). Metrics as `maglev-hil metrics` computes them (the "
           "run's own summary code); residuals over 8-10 s of the measured position.", "",
           "## Metrics", "",
           "| recording | kind | controller | cycles | "
           + " | ".join(h for _, h in COLUMNS) + " |",
           "|---|---|---|---|" + "---|" * len(COLUMNS)]
    for s in scores:
        m = s["metrics"] or {}
        out.append(f"| {_label(s)} | {s['kind']} | {s['run'].get('controller', '?')} | "
                   f"{s['cycles']} | " + " | ".join(_f(m.get(k)) for k, _ in COLUMNS) + " |")
    if len(scores) > 1:
        out.append("| **mean ± std** | | | | " + " | ".join(
            f"{_f((agg.get(k) or {}).get('mean'))} ± {_f((agg.get(k) or {}).get('std'), '.2g')}"
            for k, _ in COLUMNS) + " |")
    timed = [s for s in scores if s["timing"] is not None]
    if timed:
        out += ["", "## Timing", "",
                "| recording | period error p50 / p99 / max [µs] | compute p50 / p99 / max [µs] "
                "| wake latency p99 [µs] | deadline misses (skipped) |", "|---|---|---|---|---|"]
        for s in timed:
            t = s["timing"]
            pe, cu, wl = t["period_error_us"], t["compute_us"], t["wake_latency_us"]
            out.append(f"| {_label(s)} | {_f(pe['p50'], '.3g')} / {_f(pe['p99'], '.3g')} / "
                       f"{_f(pe['max'], '.4g')} | {_f(cu['p50'], '.3g')} / "
                       f"{_f(cu['p99'], '.3g')} / {_f(cu['max'], '.4g')} | "
                       f"{_f(wl['p99'], '.3g')} | {t['deadline_misses']} "
                       f"({t['skipped_cycles']}) |")
    out += ["", "## Figures", ""]
    out += [f"![{p.stem}]({p.name})" for p in pngs]
    out += ["", "## How each recording was made", ""]
    for s in scores:
        meta = s["_meta"]
        run = ", ".join(f"{k} {v}" for k, v in s["run"].items() if v not in (None, [], ""))
        files = ", ".join(f"{k}: `{v.get('file')}`" for k, v in (meta.get("configs") or {}).items())
        out += [f"- **{_label(s)}** (`{s['file']}`): maglev-hil {meta.get('version', '?')} "
                f"`{' '.join(meta.get('command') or [])}`; {run}; configs embedded ({files})"]
    out += ["", MANIFEST + " ".join(["report.md", *(p.name for p in pngs)]) + " -->"]
    return "\n".join(out) + "\n"
