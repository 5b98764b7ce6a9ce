"""The package ships py.typed, so its annotations are a promise to its users: mypy (configured
in pyproject.toml's [tool.mypy]) must find no error in maglev_hil and firmware_protocol.

mypy runs in a subprocess from the repository root, so it checks this tree's files with this
tree's config whatever is installed. Its cache is the default .mypy_cache there: a clean
clone pays for one full check, later runs only re-check what changed.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("maglev_hil", "firmware_protocol")


def test_mypy_finds_no_error() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
         *PACKAGES],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-8000:] + proc.stderr[-2000:]
    # every module was checked (a path or config slip would check fewer and still pass)
    found = re.search(r"no issues found in (\d+) source files", proc.stdout)
    assert found, proc.stdout + proc.stderr
    expected = sum(1 for pkg in PACKAGES for _ in (ROOT / pkg).rglob("*.py"))
    assert int(found.group(1)) == expected, proc.stdout
