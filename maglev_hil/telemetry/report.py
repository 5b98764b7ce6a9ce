"""A report of one or more recordings: the figures (`telemetry.figures`) and a Markdown
summary (`report.md`: the metrics per recording, each run that faulted flagged and kept out
of the mean and spread of the others, the differences against the first recording, the
timing, how each recording was made). The output depends only on the recordings: the same
files give the same report."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from maglev_hil.telemetry.figures import figures

__all__ = ["COLUMNS", "FILES", "MANIFEST", "differences", "figures", "manifest", "markdown"]


def _label(s: dict[str, Any]) -> str:
    return Path(s["file"]).stem


def _f(v: Any, spec: str = ".4g") -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


#: The summary table's metric columns.
COLUMNS = (("settling_time_s", "settling [s]"), ("overshoot_m", "overshoot [m]"),
           ("mean_residual_m", "mean residual [m]"), ("std_residual_m", "std residual [m]"),
           ("energy_j", "energy (16) [J]"), ("iae_m_s", "IAE [m s]"))


#: Every file a report may write; report.md's last line lists those it did (`MANIFEST`), so a
#: later report into the same directory replaces or removes only those.
FILES = ("report.md", "position.png", "input.png", "residual.png", "xy.png", "timing.png",
         "position_zoom.png")  # the last: earlier reports' only (removed when listed)
MANIFEST = "<!-- maglev-hil report files: "


def manifest(text: str) -> set[str] | None:
    """The files a report.md says its report wrote (of `FILES` only), or None: not one of
    ours. A report.md of ours from before the manifest: its heading, and every name."""
    lines = text.splitlines()
    for ln in reversed(lines[-3:]):
        if ln.startswith(MANIFEST) and ln.endswith("-->"):
            return set(ln[len(MANIFEST):-3].split()) & set(FILES)
    return set(FILES) if lines[:1] == ["# maglev-hil report"] else None


def differences(scores: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each recording after the first against the first (A): per metric of `COLUMNS`, A's
    value, its own, the difference (it − A) and the relative difference ((it − A) / |A|;
    None where a value is missing or A is 0)."""
    if len(scores) < 2:
        return []
    a = scores[0]["metrics"] or {}
    out = []
    for s in scores[1:]:
        m = s["metrics"] or {}
        per: dict[str, dict[str, float | None]] = {}
        for k, _ in COLUMNS:
            va, vb = a.get(k), m.get(k)
            d = None if va is None or vb is None else float(vb) - float(va)
            per[k] = {"a": va, "b": vb, "diff": d,
                      "rel": None if d is None or not va else d / abs(float(va))}
        out.append({"a": _label(scores[0]), "b": _label(s), "metrics": per})
    return out


def _window(m: dict[str, Any]) -> str:
    w = m.get("residual_window_s")
    return "—" if not w else f"{w[0]:.3g}–{w[1]:.3g} s"


def markdown(scores: list[dict[str, Any]], agg: dict[str, Any], pngs: list[Path]) -> str:
    """report.md: the recordings, their metrics (and the mean ± std of those that completed),
    the faulted ones, the differences against the first, timing, figures, origin; last,
    the manifest of the files written. `agg`: `metrics.aggregate` of the completed runs."""
    kept = [s for s in scores if not s.get("fault")]
    out = ["# maglev-hil report", "",
           f"{len(scores)} recording(s). Metrics as `maglev-hil metrics` computes them (the "
           "run's own summary code); residuals of the measured position over each run's "
           "residual window (the paper's 8–10 s for a 10 s run, else its last 2 s once "
           "settled: docs/paper, `metrics.residual_window`).", "",
           "## Metrics", "",
           "| recording | kind | controller | cycles | status | residual window | "
           + " | ".join(h for _, h in COLUMNS) + " |",
           "|---|---|---|---|---|---|" + "---|" * len(COLUMNS)]
    for s in scores:
        m = s["metrics"] or {}
        status = "**FAULTED** (not in the mean)" if s.get("fault") else "complete"
        out.append(f"| {_label(s)} | {s['kind']} | {s['run'].get('controller', '?')} | "
                   f"{s['cycles']} | {status} | {_window(m)} | "
                   + " | ".join(_f(m.get(k)) for k, _ in COLUMNS) + " |")
    if len(scores) > 1 and kept:
        out.append(f"| **mean ± std** ({len(kept)} complete) | | | | | | " + " | ".join(
            f"{_f((agg.get(k) or {}).get('mean'))} ± {_f((agg.get(k) or {}).get('std'), '.2g')}"
            for k, _ in COLUMNS) + " |")
    faulted = [s for s in scores if s.get("fault")]
    if faulted:
        out += ["", "Faulted, flagged and left out of the mean and the residual figure:", ""]
        out += [f"- **{_label(s)}**: {s['fault']}" for s in faulted]
    for d in differences(scores):
        out += ["", f"## Differences: {d['b']} against {d['a']}", "",
                f"| metric | {d['a']} (A) | {d['b']} (B) | B − A | (B − A) / abs(A) |",
                "|---|---|---|---|---|"]
        for k, h in COLUMNS:
            v = d["metrics"][k]
            rel = v["rel"]
            out.append(f"| {h} | {_f(v['a'])} | {_f(v['b'])} | {_f(v['diff'], '+.4g')} | "
                       f"{'—' if rel is None else f'{rel * 100:+.1f} %'} |")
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
