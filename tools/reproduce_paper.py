"""Regenerate docs/paper/: the paper's figures and our metrics beside its tables.

    python tools/reproduce_paper.py [DIR] [RUNS]     (the same as: maglev-hil reproduce --out DIR)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NoReturn

from maglev_hil.repro import reproduce

ROOT = Path(__file__).resolve().parent.parent


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dir", nargs="?", type=Path, default=ROOT / "docs" / "paper",
                        metavar="DIR", help="output directory (default: the repository's "
                        "docs/paper)")
    parser.add_argument("runs", nargs="?", type=_positive_int, default=10, metavar="RUNS",
                        help="seeded runs per controller for Table III, >= 1 (default: 10)")
    args = parser.parse_args(argv)
    return reproduce(args.dir, runs=args.runs)


if __name__ == "__main__":
    sys.exit(main())
