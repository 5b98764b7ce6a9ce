"""The report's figures, as a control engineer reads them: each recording in its own colour
in every figure; fault and deadline-miss markers on the time plots; the hold input; the
converged (residual) window with the mean, ±σ and the sensor's noise; the residual's power
spectral density; x1 against u; the loop's timing against the 1 ms deadline. Legends sit
beside the axes, never over the data. Pure functions of the recordings' scores
(`commands.metrics.load_scores`): the same files draw the same figures."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.files import save_figure
from maglev_hil.records import FLAG_FINAL, FLAG_FRAME

#: The input and XY figures' zoom starts after the initial transient.
INPUT_ZOOM_FROM_S = 0.05
BAND_FRAC = 0.05
DEADLINE_US = 1000.0
FAULT_COLOUR, MISS_COLOUR = "#d62728", "#ff7f0e"


@dataclass
class Run:
    """One recording as the figures draw it."""

    label: str
    colour: str
    t: np.ndarray  # the cycles that used a sample
    x1: np.ndarray  # the trajectory: true where known, else measured
    y: np.ndarray  # measured
    u: np.ndarray  # commanded, after the supervisor
    truth: bool
    fault_t: float | None  # rig time of the first faulted cycle
    miss_t: np.ndarray  # rig times of the cycles that followed skipped slots
    window: tuple[float, float] | None  # the metrics' residual window
    hold_v: float | None
    noise_m: float | None
    period_s: float
    flagged: bool  # faulted or diverged: not in means, not in the residual figure


def runs(scores: list[dict[str, Any]]) -> list[Run]:
    """The figures' view of each scored recording (colours: matplotlib's tab10, in order)."""
    out = []
    for i, s in enumerate(scores):
        rows = s["_rows"]
        cyc = rows[(rows["flags"] & FLAG_FINAL) == 0]
        r = cyc[(cyc["flags"] & FLAG_FRAME) != 0]
        x1t = r["x1_true_m"]
        truth = bool(r.size and np.all(np.isfinite(x1t)))
        faulted = np.flatnonzero(rows["fault"] != 0)
        t_f = float(rows["t_s"][faulted[0]]) if faulted.size else math.nan
        slot = cyc["slot"].astype(np.int64)
        miss = np.flatnonzero((np.diff(slot) > 1) & (np.diff(cyc["cycle"]) == 1)) + 1
        w = (s["metrics"] or {}).get("residual_window_s")
        out.append(Run(label=Path(s["file"]).stem + (" (faulted)" if s.get("fault") else ""),
                       colour=f"C{i % 10}", t=r["t_s"], x1=x1t if truth else r["y_m"],
                       y=r["y_m"], u=r["u_cmd_v"], truth=truth,
                       fault_t=t_f if math.isfinite(t_f) else None,
                       miss_t=cyc["t_s"][miss] if not s["run"].get("free_run") else cyc[:0]["t_s"],
                       window=(float(w[0]), float(w[1])) if w else None,
                       hold_v=s.get("_hold_v"), noise_m=s.get("_noise_m"),
                       period_s=float(s["run"].get("period_s") or 1e-3),
                       flagged=bool(s.get("fault"))))
    return out


def figures(plt: Any, scores: list[dict[str, Any]], out: Path) -> list[Path]:
    """Write the PNGs into `out`; their paths, in order."""
    rs = runs(scores)
    paths = [_position(plt, rs, out / "position.png"), _input(plt, rs, out / "input.png"),
             _residual(plt, rs, out / "residual.png"), _xy(plt, rs, out / "xy.png")]
    if any(s["timing"] is not None for s in scores):
        paths.append(_timing(plt, scores, rs, out / "timing.png"))
    return paths


def _finish(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _legend_beside(ax: Any) -> None:
    """The legend right of the axes: off the data."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)


def _markers(ax: Any, rs: list[Run], upto: float | None = None) -> None:
    """A fault: a solid red line; each deadline miss: a ▼ at the top, in its run's colour."""
    top = ax.get_xaxis_transform()  # x in data, y in axes fractions
    misses = 0
    for r in rs:
        t = r.miss_t if upto is None else r.miss_t[r.miss_t <= upto]
        if t.size:
            ax.plot(t, np.full(t.size, 0.97), "v", ms=4, color=r.colour, transform=top,
                    clip_on=False, label=None if misses else "deadline missed (its run's colour)")
            misses += t.size
        if r.fault_t is not None and (upto is None or r.fault_t <= upto):
            ax.axvline(r.fault_t, color=FAULT_COLOUR, lw=1.4,
                       label=f"fault: {r.label.split(' ')[0]}, t = {r.fault_t:.4g} s")


def _span(arrays: list[np.ndarray], margin: float = 0.08) -> tuple[float, float] | None:
    vals = [a[np.isfinite(a)] for a in arrays]
    vals = [v for v in vals if v.size]
    if not vals:
        return None
    lo = min(float(v.min()) for v in vals)
    hi = max(float(v.max()) for v in vals)
    pad = margin * (hi - lo) or margin * max(abs(lo), abs(hi), 1e-30)
    return lo - pad, hi + pad


def _position(plt: Any, rs: list[Run], path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(8.4, 5.8))
    t_end = max((float(r.t[-1]) for r in rs if r.t.size), default=0.0)
    early = min(t_end, 0.2) if t_end > 0 else 0.2
    x0s = [abs(float(r.x1[0])) for r in rs if r.x1.size]
    for ax, upto, title in ((axes[0], None, "(a) the whole run"),
                            (axes[1], early, f"(b) the transient, t ≤ {early:.3g} s")):
        for r in rs:
            m = slice(None) if upto is None else r.t <= upto
            ax.plot(r.t[m], r.x1[m] * 1e3, lw=1.0, alpha=0.85, color=r.colour,
                    label=f"{r.label}: {'true' if r.truth else 'measured'} x1")
        ax.axhline(0.0, color="0.3", ls="--", lw=0.9, label="set point")
        if x0s:
            band = BAND_FRAC * max(x0s) * 1e3
            ax.axhspan(-band, band, color="0.85", alpha=0.5, lw=0, label="±5 % band")
        _markers(ax, rs, upto)
        ax.set_ylabel("x1 [mm]")
        ax.set_title(title, fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
        _legend_beside(ax)
    axes[1].set_xlabel("rig time t [s]")
    fig.suptitle("position x1 = ξ − ξ* against the set point", fontsize=10)
    return _finish(plt, fig, path)


def _input(plt: Any, rs: list[Run], path: Path) -> Path:
    fig, (a, b) = plt.subplots(2, 1, figsize=(8.4, 5.4), sharex=True)
    holds = {round(r.hold_v, 9) for r in rs if r.hold_v is not None}
    for ax in (a, b):
        for r in rs:
            ax.plot(r.t, r.u * 1e3, lw=0.8, alpha=0.8, color=r.colour, label=r.label)
        for h in sorted(holds):
            ax.axhline(h * 1e3, color="0.2", ls="--", lw=0.9,
                       label=f"hold input u* = {h * 1e3:.4g} mV")
        _markers(ax, rs)
        ax.set_ylabel("u [mV]")
        ax.grid(True, alpha=0.3)
        _legend_beside(ax)
    a.set_title("(a) input u after the safety supervisor", fontsize=9, loc="left")
    b.set_title(f"(b) the same, y axis fitted to t ≥ {INPUT_ZOOM_FROM_S:g} s", fontsize=9,
                loc="left")
    lim = _span([r.u[r.t >= INPUT_ZOOM_FROM_S] * 1e3 for r in rs]
                + [np.array(sorted(holds)) * 1e3])
    if lim is not None:
        b.set_ylim(*lim)
    b.set_xlabel("rig time t [s]")
    return _finish(plt, fig, path)


def _in_window(r: Run) -> np.ndarray:
    assert r.window is not None
    return (r.t >= r.window[0]) & (r.t <= r.window[1])


def _in(r: Run) -> str:
    return "" if r.window is None else f"{r.window[0]:.3g}–{r.window[1]:.3g} s"


def _residual(plt: Any, rs: list[Run], path: Path) -> Path:
    """(a) the measured x1 over each run's residual window: mean, ±σ, the sensor's noise;
    (b) the residual's PSD (Welch's, matplotlib's: scipy.signal costs 1.7 s to import)
    against the white noise floor of that σ."""
    from matplotlib import mlab

    fig, (a, b) = plt.subplots(2, 1, figsize=(8.4, 6.4))
    shown = [r for r in rs if r.window is not None and not r.flagged]
    spread = [0.0]
    for r in shown:
        m = _in_window(r)
        y = r.y[m] * 1e6
        y = y[np.isfinite(y)]
        if y.size < 2:
            continue
        mu, sd = float(np.mean(y)), float(np.std(y))
        spread.append(abs(mu) + 4.0 * sd)
        a.plot(r.t[m], r.y[m] * 1e6, lw=0.5, alpha=0.55, color=r.colour,
               label=f"{r.label}: measured, {_in(r)}")
        a.axhline(mu, color=r.colour, lw=1.2, label=f"{r.label}: mean {mu:+.3g} µm")
        a.axhspan(mu - sd, mu + sd, color=r.colour, alpha=0.15, lw=0,
                  label=f"{r.label}: ±σ = {sd:.3g} µm")
        seg = min(256, y.size)
        pxx, f = (np.asarray(v) for v in mlab.psd(y - mu, NFFT=seg, Fs=1.0 / r.period_s,
                                                   noverlap=seg // 2))
        b.loglog(f[1:], pxx[1:], lw=1.0, color=r.colour, label=r.label)
    noises = sorted({r.noise_m for r in shown if r.noise_m})
    for n in noises:
        a.axhline(n * 1e6, color="0.3", ls=":", lw=1.0, label=f"sensor noise ±{n * 1e6:.3g} µm")
        a.axhline(-n * 1e6, color="0.3", ls=":", lw=1.0)
        floor = 2.0 * (n * 1e6) ** 2 * min(r.period_s for r in shown)  # one-sided, white
        b.axhline(floor, color="0.3", ls=":", lw=1.0,
                  label=f"white sensor noise, σ {n * 1e6:.3g} µm")
    if not shown:
        for ax in (a, b):
            ax.text(0.5, 0.5, "no completed run has a residual window (it never settled, "
                    "or faulted)", ha="center", va="center", transform=ax.transAxes,
                    fontsize=8, color="0.4")
    else:
        lim = max(max(spread), *(n * 1e6 * 1.3 for n in noises), 1.0)
        a.set_ylim(-lim, lim)
    a.axhline(0.0, color="0.3", ls="--", lw=0.8)
    a.set_xlabel("rig time t [s]")
    a.set_ylabel("x1 measured [µm]")
    left_out = [r.label for r in rs if r.flagged]
    a.set_title("(a) the converged window (the metrics' residual window)"
                + (f"; not shown: {', '.join(left_out)}" if left_out else ""),
                fontsize=9, loc="left")
    b.set_xlabel("frequency [Hz]")
    b.set_ylabel("PSD [µm²/Hz]")
    b.set_title("(b) the residual's power spectral density (Welch, mean removed)", fontsize=9,
                loc="left")
    for ax in (a, b):
        ax.grid(True, alpha=0.3, which="both" if ax is b else "major")
        _legend_beside(ax)
    return _finish(plt, fig, path)


def _xy(plt: Any, rs: list[Run], path: Path) -> Path:
    """x1 against u: (a) the step's path, (b) the converged window's cloud around the hold
    input."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.4))
    holds = sorted({round(r.hold_v, 9) for r in rs if r.hold_v is not None})
    for r in rs:
        m = r.t <= r.t[0] + 0.2 if r.t.size else r.t > 0
        a.plot(r.u[m] * 1e3, r.x1[m] * 1e3, lw=0.9, alpha=0.85, color=r.colour,
               label=f"{r.label} ({'true' if r.truth else 'measured'} x1)")
        if m.any():
            a.plot(r.u[0] * 1e3, r.x1[0] * 1e3, "o", color=r.colour, ms=5)
        if r.window is not None and not r.flagged:
            w = _in_window(r)
            b.plot(r.u[w] * 1e3, r.y[w] * 1e6, ".", ms=1.5, alpha=0.5, color=r.colour,
                   label=f"{r.label}, {_in(r)}")
    for ax in (a, b):
        for h in holds:
            ax.axvline(h * 1e3, color="0.2", ls="--", lw=0.9, label=f"hold input {h * 1e3:.4g} mV")
        ax.axhline(0.0, color="0.3", ls=":", lw=0.9, label="set point")
        ax.set_xlabel("u [mV]")
        ax.grid(True, alpha=0.3)
    a.set_ylabel("x1 [mm]")
    b.set_ylabel("x1 measured [µm]")
    a.set_title("(a) the step: its first 0.2 s (o: start)", fontsize=9, loc="left")
    b.set_title("(b) the converged window (completed runs)", fontsize=9, loc="left")
    a.legend(fontsize=7, loc="best")
    b.legend(fontsize=7, loc="best", markerscale=6)
    return _finish(plt, fig, path)


def _timing(plt: Any, scores: list[dict[str, Any]], rs: list[Run], path: Path) -> Path:
    from matplotlib.ticker import LogLocator, NullFormatter

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    panels = (("compute_ns", "compute [µs]"), ("wake_latency_ns", "wake-up latency [µs]"),
              ("period_error", "|period error| [µs]"))
    for ax, (key, title) in zip(axes, panels, strict=True):
        for s, r in zip(scores, rs, strict=True):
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
                ax.hist(v, bins=bins, histtype="step", color=r.colour, label=r.label)
        if ax.patches:
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_major_locator(LogLocator(base=10, numticks=5))
            ax.xaxis.set_minor_formatter(NullFormatter())  # no crowded minor labels
            ax.yaxis.set_minor_formatter(NullFormatter())
            ax.axvline(DEADLINE_US, color=FAULT_COLOUR, ls="--", lw=0.9, label="1 ms (T)")
        else:
            ax.text(0.5, 0.5, "n/a (free run: no wall-clock period)", ha="center",
                    va="center", transform=ax.transAxes, fontsize=8, color="0.4")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("µs")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("cycles")
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    if handles:
        fig.legend(list(handles.values()), list(handles), fontsize=7, loc="lower center",
                   ncol=min(6, len(handles)), frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
