"""Helpers for the loop/safety/run tests: run the real main job in-process and read its log."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil import cli, records
from maglev_hil.commands import run
from maglev_hil.commands._common import Parser


def build_parser() -> argparse.ArgumentParser:
    """The main job's parser, as the CLI builds it."""
    p = Parser(prog="maglev-hil", description=run.DESCRIPTION)
    run.add_arguments(p)
    return p


def run_job(argv: list[str]) -> tuple[int, str, str]:
    """The main job in this process through the CLI's own parser; returns (exit status,
    stdout, stderr). A usage error's SystemExit becomes its status."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:
            rc = int(exc.code or 0)
    return rc, out.getvalue(), err.getvalue()


def run_json(argv: list[str]) -> tuple[int, dict[str, Any], str]:
    rc, out, err = run_job([*argv, "--json"])
    return rc, json.loads(out), err


def load_log(path: Path) -> dict[str, np.ndarray]:
    """Every array of a .npz log (record fields and timing arrays) by name."""
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


def load_rows(path: Path) -> np.ndarray:
    """A log's record rows (.npz or .csv)."""
    return records.load(path)


def run_realtime(argv: list[str],
                 timeout: float = 120) -> tuple[subprocess.CompletedProcess, dict[str, Any]]:
    """The main job in real time, in a subprocess with --json; the run and its JSON."""
    proc = subprocess.run([sys.executable, "-m", "maglev_hil", *argv, "--json"],
                          capture_output=True, text=True, timeout=timeout)
    out = json.loads(proc.stdout) if proc.stdout.strip() else {}
    return proc, out


def rig_replay_error(log: dict[str, np.ndarray]) -> float:
    """The largest difference [m] between the virtual rig's recorded positions and the plant
    (10) integrated from each recorded row to the next under the voltage recorded for that
    interval (a command acts from the sample it answers, so the voltage over [t_i, t_i+1] is
    row i+1's), with the rig's own sub-steps and support: the physics held through whatever
    the host's timing did. Rows after the rig left ARMED are not replayed."""
    from firmware_protocol import RigState
    from maglev_hil.config import DEFAULT_PLANT, load_plant
    from maglev_hil.plant import advance
    from maglev_hil.rig.model import SUBSTEP_S

    pc = load_plant(DEFAULT_PLANT)
    floor = min(pc.x0[0], 0.0)
    t, u, x1, x2 = log["rig_t_ns"], log["rig_upper_v"], log["rig_x1_m"], log["rig_x2_m"]
    armed = log["rig_state"] == int(RigState.ARMED)
    worst = 0.0
    for i in range(len(t) - 1):
        dt_s = (int(t[i + 1]) - int(t[i])) / 1e9
        if dt_s <= 0.0 or not (armed[i] and armed[i + 1]):
            continue
        n = max(1, int(np.ceil(dt_s / SUBSTEP_S - 1e-9)))
        a1, a2 = advance(float(x1[i]), float(x2[i]), float(u[i + 1]), dt_s, pc.params, n)
        if a1 < floor:
            a1 = floor
        worst = max(worst, abs(a1 - float(x1[i + 1])))
    return worst
