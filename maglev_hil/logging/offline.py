"""Sinks fed a whole record at once (`simulate --record/--rerun`): in a forked child process,
as the logging process feeds them, so the caller never imports Rerun and a viewer that is
missing cannot hold up its exit (the child ends with os._exit; its waits are bounded)."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from maglev_hil.logging.process import abandon_sinks, close_sinks, sink_reports, start_sinks
from maglev_hil.logging.sinks import Sink

#: Rows per block handed to the sinks (what the drain loop hands over in 0.5 s at 1 kHz).
BLOCK_ROWS = 500
WAIT_S = 60.0


@dataclass
class OfflineResult:
    error: str | None  # one line: a sink that failed, or the child's death
    reports: list[dict] = field(default_factory=list)
    process: mp.process.BaseProcess | None = None  # still serving (linger=True)


def write_offline(sinks: Sequence[Sink], rows: np.ndarray, extra: dict | None = None,
                  block_rows: int = BLOCK_ROWS, linger: bool = False) -> OfflineResult:
    """Feed `rows` in blocks to `sinks` and close them with `extra`, in a child process.
    With `linger` the child stays alive after closing (a served recording stays up) until
    the caller ends it with `stop(result)`."""
    if not sinks:
        return OfflineResult(None)
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_child, name="maglev-log", daemon=True,
                       args=(list(sinks), rows, dict(extra or {}), block_rows, child, linger,
                             os.getpid()))
    proc.start()
    child.close()
    try:
        reply = parent.recv() if parent.poll(WAIT_S) else None
    except (EOFError, OSError):
        reply = None
    parent.close()
    if reply is None:
        _end(proc)
        return OfflineResult(f"the logging process did not finish (exit status {proc.exitcode})",
                             abandon_sinks(sinks))
    if not linger:
        proc.join(5.0)
        _end(proc)
    return OfflineResult(reply["error"], reply["reports"], proc if linger else None)


def stop(result: OfflineResult) -> None:
    """End a lingering child (idempotent)."""
    if result.process is not None:
        _end(result.process)
        result.process = None


def _end(proc: mp.process.BaseProcess) -> None:
    if proc.is_alive():
        proc.kill()
    proc.join()


def _child(sinks: list[Sink], rows: np.ndarray, extra: dict, block_rows: int,  # noqa: PLR0913
           conn, linger: bool, parent: int) -> None:  # noqa: ANN001 - a Connection
    """Feed, close, reply; with `linger`, serve until ended or until `parent` (the pid
    that started it, passed in: a parent that died while the sinks were fed must not make
    init the parent waited for) is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    start_sinks(sinks)
    error: str | None = None
    for i in range(0, rows.size, block_rows):
        block = rows[i:i + block_rows].copy()
        for sink in sinks:
            try:
                sink.write(block)
            except Exception as exc:  # noqa: BLE001
                error = error or f"{type(sink).__name__}: {exc}"
    error = close_sinks(sinks, extra, error)
    with contextlib.suppress(OSError):
        conn.send({"error": error, "reports": sink_reports(sinks)})
    while linger and os.getppid() == parent:  # serve until ended, or until the parent is gone
        time.sleep(0.5)
