"""`maglev-hil report FILE.rrd [FILE.rrd ...] --out DIR`: figures and a Markdown summary of
recordings."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from maglev_hil import exitcodes
from maglev_hil.commands._common import fail
from maglev_hil.commands.metrics import complete_metrics, load_scores
from maglev_hil.deps import pyplot
from maglev_hil.files import remove_owned, write_text

DESCRIPTION = ("Write figures and a Markdown report of recordings. Several are overlaid "
               "in distinct colours: position and input (fault and deadline-miss markers, the "
               "hold input), the converged window with its mean, ±σ and the sensor noise and "
               "the residual's PSD, x1 against u, the loop's timing against 1 ms; report.md "
               "with the metrics per recording, their mean and spread over the completed "
               "runs (a faulted run is flagged and left out), each recording's differences "
               "against the first, the timing and how each recording was made. "
               "docs/telemetry.md describes each figure.")
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.rrd", help="recordings")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output directory: new (created), empty, or an earlier report's, "
                        "whose files (listed in its report.md) are replaced or removed; "
                        "nothing else there is touched")


def owned(out: Path) -> set[str] | None:
    """The files of `out` a new report may replace: none for a new or empty directory,
    those an earlier report.md lists; None if `out` holds other things and no report.md
    of ours (a report.md that is a link is not read: refused)."""
    from maglev_hil.telemetry.report import manifest

    if not out.exists() or not any(out.iterdir()):
        return set()
    md = out / "report.md"
    if md.is_symlink() or not md.is_file():
        return None
    fd = os.open(md, os.O_RDONLY | os.O_NOFOLLOW)
    with os.fdopen(fd, encoding="utf-8", errors="replace") as fh:
        return manifest(fh.read(1 << 20))


def main(args: argparse.Namespace) -> int:
    plt = pyplot()  # DependencyError: one line, before any work
    out: Path = args.out
    try:
        before = owned(out)
    except OSError as exc:
        return fail(f"--out {out}: {exc.strerror or exc}")
    if before is None:
        return fail(f"--out {out}: not empty and not a maglev-hil report directory (no "
                    "report.md of ours); give a new or empty directory")
    scores = load_scores(args.files)
    if isinstance(scores, str):
        return fail(scores)
    from maglev_hil.metrics import aggregate
    from maglev_hil.telemetry.report import figures, markdown

    try:
        out.mkdir(parents=True, exist_ok=True)
        pngs = figures(plt, scores, out)  # each staged: a link in their place is replaced
        agg = aggregate(complete_metrics(scores))  # a faulted run: flagged, not averaged
        md = write_text(out / "report.md", markdown(scores, agg, pngs))  # last: the manifest
        remove_owned(out, before - {p.name for p in [*pngs, md]})  # an earlier report's
    except OSError as exc:
        return fail(f"--out {out}: {exc.strerror or exc}")
    for p in [*pngs, md]:
        print(p)
    return exitcodes.OK
