"""Regenerate docs/paper/: the paper's figures and our metrics beside its tables.

    python tools/reproduce_paper.py [DIR] [--runs N]     (same as: maglev-hil reproduce --out DIR)
"""

from __future__ import annotations

import sys

from maglev_hil.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    out = args.pop(0) if args and not args[0].startswith("-") else "docs/paper"
    raise SystemExit(main(["reproduce", "--out", out, *args]))
