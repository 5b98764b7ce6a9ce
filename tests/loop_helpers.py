"""Helpers for the loop/safety/run tests: run the real main job in-process and read its log."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.run import build_parser, run_main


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
