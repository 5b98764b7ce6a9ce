"""Regenerate docs/paper/: the paper's figures and our metrics beside its tables.

    python tools/reproduce_paper.py [DIR] [RUNS]     (the same as: maglev-hil reproduce --out DIR)
"""

from __future__ import annotations

import sys

from maglev_hil.repro import reproduce

if __name__ == "__main__":
    args = sys.argv[1:]
    raise SystemExit(reproduce(args[0] if args else "docs/paper",
                               runs=int(args[1]) if len(args) > 1 else 10))
