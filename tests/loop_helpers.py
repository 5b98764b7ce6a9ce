"""Helpers for the loop/safety/run tests: run the real main job in-process and read its log."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.config import DEFAULT_CONTROLLER, DEFAULT_PLANT
from maglev_hil.run import add_run_arguments, run_main


def build_parser() -> argparse.ArgumentParser:
    """The main job's options as the CLI wires them: --plant and --controller (which
    `maglev_hil.cli` adds; nothing but `maglev_hil.__main__` imports cli) plus run's own."""
    p = argparse.ArgumentParser(prog="maglev-hil")
    p.add_argument("--plant", type=Path, default=DEFAULT_PLANT)
    p.add_argument("--controller", type=Path, default=DEFAULT_CONTROLLER)
    return add_run_arguments(p)


def run_job(argv: list[str]) -> tuple[int, str, str]:
    """run_main on parsed argv; returns (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = run_main(build_parser().parse_args(argv))
    return rc, out.getvalue(), err.getvalue()


def run_json(argv: list[str]) -> tuple[int, dict[str, Any], str]:
    rc, out, err = run_job([*argv, "--json"])
    return rc, json.loads(out), err


def load_log(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as d:
        return {k: d[k] for k in d.files}
