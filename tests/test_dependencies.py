"""`report`, `reproduce`, `study` and `tune` after a plain `pip install .` (issue 14, item 6):
matplotlib, Dask and pycma are dependencies, and one that cannot be imported is one line
naming the package, exit 2, before any work. The CLI really runs, with the module made
unimportable (None in sys.modules, as Python's import system honours it)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from maglev_hil import exitcodes

ROOT = Path(__file__).resolve().parent.parent
SHIM = ("import sys\n"
        "sys.modules[sys.argv[1]] = None  # import of it now raises ImportError\n"
        "from maglev_hil.cli import main\n"
        "raise SystemExit(main(sys.argv[2:]))\n")


def cli_without(module: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", SHIM, module, *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def test_the_plotting_commands_dependencies_are_the_packages():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = {d.split(">")[0].split("[")[0].split("=")[0].strip() for d in
             project["dependencies"]}
    assert {"matplotlib", "dask", "cma"} <= names


@pytest.mark.parametrize("module, package, args", [
    ("matplotlib", "matplotlib", ["report", "x.rrd", "--out", "out"]),
    ("matplotlib", "matplotlib", ["reproduce", "--out", "out", "--runs", "1"]),
    ("matplotlib", "matplotlib", ["study", "must-show", "--out", "out"]),
    ("dask", "dask[distributed]", ["study", "must-show", "--out", "out", "--no-plots"]),
    ("cma", "cma", ["tune", "--controller-type", "ppi", "--out", "out/t.yaml"]),
], ids=["report", "reproduce", "study-plots", "study-dask", "tune"])
def test_a_missing_dependency_is_one_line_naming_the_package(tmp_path, module, package, args):
    r = cli_without(module, *args, cwd=tmp_path)
    assert r.returncode == exitcodes.BAD_INPUT, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"maglev-hil: error: {module}") and "cannot be imported" in lines[0]
    assert f"pip install '{package}" in lines[0]
    assert not any((tmp_path / "out").rglob("*.png")) and not (tmp_path / "out" / "t.yaml").exists()


def test_with_the_dependency_the_same_command_goes_on(tmp_path):
    r = cli_without("nothing_of_ours", "report", "x.rrd", "--out", "out", cwd=tmp_path)
    assert r.returncode == exitcodes.BAD_INPUT
    assert "cannot be imported" not in r.stderr and "x.rrd" in r.stderr  # the file, next
