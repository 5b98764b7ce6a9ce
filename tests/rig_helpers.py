"""Helpers for the rig-link tests: a rig in a thread of the test process (unit tests of the
transports), and the rig process (`maglev-hil rig`) beside the main job (end-to-end tests)."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.config import DEFAULT_PLANT, load_plant
from maglev_hil.link.codec import RigCodec
from maglev_hil.rig import Rig
from maglev_hil.rig.endpoint import RigEndpoint
from maglev_hil.rig.ports import RigPort
from maglev_hil.rig.process import RigLoop

PY = sys.executable


class RigThread:
    """The rig process's loop on `port`, in a thread of this process (tests only: the main
    job's control process never has a second thread)."""

    def __init__(self, port: RigPort, codec: RigCodec | None = None, plant: Any = None,
                 **rig: Any) -> None:
        rig.setdefault("period_s", 1e-3)
        self.port = port
        self.rig = Rig(load_plant(DEFAULT_PLANT) if plant is None else plant, **rig)
        self.lines: list[str] = []
        self.endpoint = RigEndpoint(self.rig, codec or RigCodec(), log=self.lines.append,
                                    errors=port.errors, set_session=port.set_session)
        self.loop = RigLoop(self.endpoint, port, rig["period_s"], spin_ns=0)
        self._thread = threading.Thread(target=self.loop.run, daemon=True)

    def __enter__(self) -> RigThread:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.loop.stop()
        self._thread.join(5)
        self.port.close()


@dataclass
class RigProcess:
    """A running `maglev-hil rig`; `paths`: what it printed (its ptys)."""

    proc: subprocess.Popen
    paths: list[str]
    log: Path | None
    out: dict[str, Any] = field(default_factory=dict)
    stderr: str = ""

    def stop(self, timeout: float = 30) -> dict[str, Any]:
        """SIGTERM, then its JSON summary (empty if it died without one)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, err = self.proc.communicate(timeout=timeout)
        self.stderr = err
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        self.out = json.loads(lines[-1]) if lines else {}
        return self.out

    def record(self) -> dict[str, np.ndarray]:
        assert self.log is not None
        with np.load(self.log) as d:
            return {k: d[k] for k in d.files}


def start_rig(args: list[str], log: Path | None = None, n_paths: int = 1) -> RigProcess:
    """`maglev-hil rig ARGS --json [--log LOG]`, once it has printed its pty paths."""
    argv = [PY, "-m", "maglev_hil", "rig", *args, "--json"]
    if log is not None:
        argv += ["--log", str(log)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    paths = [proc.stdout.readline().strip() for _ in range(n_paths)]
    if not all(p.startswith("/dev/") for p in paths):
        proc.kill()
        raise AssertionError(f"the rig printed {paths!r}: {proc.stderr.read()}")  # type: ignore[union-attr]
    return RigProcess(proc, paths, log)


@contextlib.contextmanager
def rig_process(args: list[str], log: Path | None = None,
                n_paths: int = 1) -> Iterator[RigProcess]:
    rp = start_rig(args, log, n_paths)
    try:
        yield rp
    finally:
        if rp.proc.poll() is None:
            rp.stop()


def host_argv(kind: str, path: str) -> list[str]:
    """The main job's link options for a rig pty: serial, or python-can's slcan."""
    if kind == "serial":
        return ["--transport", "serial", "--port", path]
    return ["--transport", "can", "--interface", "slcan", "--channel", path,
            "--bus-kwargs", "sleep_after_open=0"]


def run_host(argv: list[str], timeout: float = 120) -> tuple[subprocess.CompletedProcess,
                                                               dict[str, Any]]:
    proc = subprocess.run([PY, "-m", "maglev_hil", *argv, "--json"], capture_output=True,
                          text=True, timeout=timeout)
    out = json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}
    return proc, out


def error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "error:" in ln]
