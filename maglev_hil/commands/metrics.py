"""`maglev-hil metrics FILE.rrd [FILE.rrd ...] [--json] [--csv OUT]`: score recordings with the
code that scored them live; several files give Table III's mean and spread."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

from maglev_hil import exitcodes, records
from maglev_hil.commands._common import fail, warn
from maglev_hil.files import staged
from maglev_hil.metrics import aggregate

DESCRIPTION = ("Score recordings: the paper's metrics and the loop's timing. Reads "
               "recordings (--record FILE.rrd of the main job or simulate) and prints the "
               "paper's metrics and the loop's timing statistics, computed by the same code "
               "as the run's own summary. Several files: each, then the mean and spread over "
               "them (Table III). --csv exports every file's record rows.")
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT)

#: (metric, label, unit) in the order the run's summary prints them.
LINES = (("settling_time_s", "settling time", "s"), ("overshoot_m", "overshoot", "m"),
         ("mean_residual_m", "mean residual", "m"), ("std_residual_m", "std residual", "m"),
         ("energy_j", "energy (16)", "J"), ("iae_m_s", "IAE", "m s"),
         ("final_abs_x1_m", "final |x1|", "m"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.rrd", help="recordings")
    p.add_argument("--json", action="store_true", help="print one JSON object: {\"runs\": "
                   "[{file, kind, cycles, metrics, timing, run}], \"aggregate\": {metric: "
                   "{mean, std, min, max, n}}} (metrics and timing as in the run's --json)")
    p.add_argument("--csv", type=Path, metavar="OUT", default=None,
                   help="write the record rows of every file to OUT (.csv): a 'file' column, "
                        "then the record's fields (docs/telemetry.md)")


def load_scores(files: list[Path]) -> list[dict[str, Any]] | str:
    """Each file read and scored (with its rows, timing record and configuration under
    "_rows", "_timing", "_meta"), or the one-line error of the first that cannot be."""
    from maglev_hil.telemetry.reader import RecordingError, read
    from maglev_hil.telemetry.scores import score

    out = []
    for f in files:
        try:
            rec = read(f)
            if rec.note:
                warn(rec.note)
            out.append({**score(rec), "_rows": rec.rows, "_timing": rec.timing,
                        "_meta": rec.meta})
        except RecordingError as exc:
            return str(exc)
        except (ValueError, TypeError, KeyError, OverflowError) as exc:
            # a stored setting of the wrong shape (period_s "abc", a count given as a list):
            # the file is bad input, said in one line
            return (f"{f}: a stored setting the scores need is malformed "
                    f"({type(exc).__name__}: {' '.join(str(exc).split())[:80]})")
    return out


def main(args: argparse.Namespace) -> int:
    if args.csv is not None and args.csv.suffix.lower() != ".csv":
        return fail(f"--csv {args.csv}: must end in .csv")
    scores = load_scores(args.files)
    if isinstance(scores, str):
        return fail(scores)
    if args.csv is not None:
        try:
            write_csv(args.csv, scores)
        except OSError as exc:
            return fail(f"--csv {args.csv}: {exc.strerror or exc}")
    runs = [{k: v for k, v in s.items() if not k.startswith("_")} for s in scores]
    agg = aggregate(complete_metrics(runs))
    if args.json:
        print(json.dumps({"runs": runs, "aggregate": agg}, allow_nan=False))
    else:
        print(human(runs, agg))
        if args.csv is not None:
            print(f"record rows written to {args.csv}")
    return exitcodes.OK


def complete_metrics(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The metrics that go into a mean: of runs that completed (a faulted or diverged run
    is flagged, not averaged with the others)."""
    return [r["metrics"] for r in runs if r["metrics"] is not None and not r.get("fault")]


def write_csv(path: Path, scores: list[dict[str, Any]]) -> None:
    """One CSV: a 'file' column, then the record fields (integers as integers, floats with
    17 significant digits, NaN as 'nan')."""
    with staged(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(("file", *records.NAMES))
        for s in scores:
            name = s["file"]
            for r in s["_rows"].tolist():
                w.writerow((name, *(repr(v) if isinstance(v, float) else int(v) for v in r)))


def _fmt(v: Any, unit: str) -> str:
    return "n/a" if v is None else f"{v:.4g} {unit}"


def human(runs: list[dict[str, Any]], agg: dict[str, Any]) -> str:
    """Each run's metrics and timing as the run's summary prints them, then (several files)
    mean +- std over the runs."""
    lines: list[str] = []
    for r in runs:
        run, m, t = r["run"], r["metrics"] or {}, r["timing"]
        where = run.get("transport") or run.get("mode") or ""
        lines.append(f"{r['file']}: {r['kind']}, {run.get('controller', '?')}"
                     f"{' on ' + where if where else ''}, {r['cycles']} cycles")
        if r.get("fault"):
            lines.append(f"  FAULTED (not in the mean): {r['fault']}")
        for key, label, unit in LINES:
            lines.append(f"  {label:<18}{_fmt(m.get(key), unit)}")
        if t is not None:
            pe, cu = t["period_error_us"], t["compute_us"]
            lines.append(f"  period error [us] p50 {_g(pe['p50'])}  p99 {_g(pe['p99'])}  "
                         f"p99.9 {_g(pe['p999'])}  max {_g(pe['max'])}")
            lines.append(f"  compute [us]      p50 {_g(cu['p50'])}  p99 {_g(cu['p99'])}  "
                         f"max {_g(cu['max'])}")
            lines.append(f"  deadline misses   {t['deadline_misses']} (skipped cycles "
                         f"{t['skipped_cycles']})")
    if len(runs) > 1:
        kept = sum(1 for r in runs if not r.get("fault"))
        lines.append(f"over {kept} of {len(runs)} recordings (the faulted left out): "
                     "mean +- std (n)" if kept < len(runs)
                     else f"over {len(runs)} recordings: mean +- std (n)")
        for key, label, unit in LINES:
            a = agg.get(key) or {}
            sd = a.get("std")
            lines.append(f"  {label:<18}{_fmt(a.get('mean'), unit)} +- "
                         f"{'n/a' if sd is None else f'{sd:.2g}'} ({a.get('n', 0)})")
    return "\n".join(lines)


def _g(v: Any) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.4g}"
