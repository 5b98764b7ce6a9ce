"""`maglev-hil reproduce --out DIR`: the paper's figures and our metrics beside its tables."""

from __future__ import annotations

import argparse
from pathlib import Path

from maglev_hil import exitcodes
from maglev_hil.commands._common import bounded_int

DESCRIPTION = ("Regenerate the paper's figures and our metrics beside its tables. Writes "
               "Figs. 3-8, 12 and 13 as PNG files and a Markdown table of our metrics beside "
               "Tables II and III.")
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--runs", type=bounded_int(1), default=10, metavar="N",
                   help="seeded sampled-data runs per controller for the Table III "
                        "comparison (default: 10)")


def main(args: argparse.Namespace) -> int:
    from maglev_hil import repro

    return repro.reproduce(args.out, runs=args.runs)
