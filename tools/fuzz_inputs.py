#!/usr/bin/env python3
"""The config and recording-settings fuzz of tests/test_fuzz_inputs.py, run longer: the same
properties with more drawn examples per property, and its figures printed (cases tried, the
slowest load in CPU and wall time, tracebacks). The fixed grid of hostile values per key
does not depend on the number of examples: the suite runs it, this tool does not.

    python tools/fuzz_inputs.py [--examples 2000]
"""

from __future__ import annotations

import os
import subprocess
import sys
from argparse import ArgumentTypeError, RawDescriptionHelpFormatter
from pathlib import Path

from tool_args import OneLineParser

ROOT = Path(__file__).resolve().parent.parent


def _count(text: str) -> int:
    if not text.isdigit() or not 0 < int(text) <= 10**6:
        raise ArgumentTypeError(f"a whole number in 1..1000000, got {text!r}")
    return int(text)


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=RawDescriptionHelpFormatter)
    p.add_argument("--examples", type=_count, default=2000,
                   help="drawn examples per property (CI: 100)")
    args = p.parse_args()
    env = {**os.environ, "MAGLEV_FUZZ_EXAMPLES": str(args.examples)}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider",
                           "-k", "not test_every_numeric_key_against_the_hostile_values",
                           str(ROOT / "tests" / "test_fuzz_inputs.py")], cwd=ROOT,
                          env=env).returncode


if __name__ == "__main__":
    sys.exit(main())
