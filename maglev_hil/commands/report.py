"""`maglev-hil report FILE.rrd [FILE.rrd ...] --out DIR`: figures and a Markdown summary of
recordings."""

from __future__ import annotations

import argparse
from pathlib import Path

from maglev_hil import exitcodes
from maglev_hil.commands._common import fail
from maglev_hil.commands.metrics import load_scores
from maglev_hil.deps import pyplot

DESCRIPTION = ("Write figures and a Markdown report of recordings. PNG figures in the "
               "style of the paper's (position, input with a zoom "
               "past the initial spike, the converged part, the loop's timing histogram) and "
               "report.md (metrics per recording, their mean and spread, timing, how each "
               "recording was made) for one or more recordings.")
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.rrd", help="recordings")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output directory (created if missing)")


def main(args: argparse.Namespace) -> int:
    plt = pyplot()  # DependencyError: one line, before any work
    scores = load_scores(args.files)
    if isinstance(scores, str):
        return fail(scores)
    from maglev_hil.metrics import aggregate
    from maglev_hil.telemetry.report import figures, markdown

    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
        pngs = figures(plt, scores, out)
        agg = aggregate([s["metrics"] for s in scores if s["metrics"] is not None])
        (out / "report.md").write_text(markdown(scores, agg, pngs), encoding="utf-8")
    except OSError as exc:
        return fail(f"--out {out}: {exc.strerror or exc}")
    for p in [*pngs, out / "report.md"]:
        print(p)
    return exitcodes.OK
