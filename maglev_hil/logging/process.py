"""The logging process: the control process's only helper while the loop runs.

`Recorder` creates the shared-memory ring and forks a child process that drains it every
`drain_interval_s` into the sinks and, optionally, shows the progress line. The control
process keeps one Python thread: its side of the hand-off is `Recorder.push`, a
`struct.pack_into` into shared memory and two counter stores, never a lock, a system call or
a wait. `close()` ends the run's logging: the child drains everything that was pushed, closes
its sinks with the whole-run extras and sends the whole record back for the summary.

If the child dies, the loop goes on: rows that found the ring full are counted (`dropped`),
and `close()` reports the rows the child never took and why (`LogResult`).

If the control process dies (SIGKILL included), the child must not outlive it: a process
holding the whole record (hundreds of MB on a long run) that waits forever for a reader is
an orphan nobody ends. It notices at its next drain (the pipe's end-of-file, or its parent
pid changing: the drain interval at most), drains what is in the ring, closes its sinks (the
`--log` file and any recording written, holding every row it took) and exits without a
reply. For the end-of-file to come, the child closes its copy of the parent's end of the
pipe (the fork duplicated it); and no send of the child waits past its parent's death.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.util
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from maglev_hil.logging.progress import ProgressLine
from maglev_hil.logging.ring import STOP, TAIL, SharedRing
from maglev_hil.logging.sinks import MemorySink, Sink

#: How long close() waits for the child to hand the record back before giving up on it.
CLOSE_TIMEOUT_S = 30.0
#: How long the child waits for close()'s message once told to stop.
EXTRA_TIMEOUT_S = 5.0
#: How often the child, blocked in its reply, checks that its parent is still there.
PARENT_POLL_S = 0.05


@dataclass(frozen=True)
class ProgressSpec:
    """What the progress line needs: the run's length and whether stderr is a terminal."""

    duration_s: float
    tty: bool


@dataclass
class LogResult:
    """How the run's logging ended."""

    rows: np.ndarray | None  # the whole record (None: the logging process did not return it)
    pushed: int  # rows the loop handed over
    taken: int  # rows the logging process took from the ring
    dropped: int  # rows refused because the ring was full
    error: str | None  # one line: a sink that failed, or the logging process's death
    progress_shown: bool = False
    reports: list[dict] = field(default_factory=list)  # the sinks' `report()`s (telemetry)
    close_s: float = 0.0  # how long close() took: draining, closing the sinks, the reply

    @property
    def file_rows(self) -> int | None:
        """Rows the --log file in place holds (None: no --log file)."""
        files = [r["rows_written"] for r in self.reports if r.get("kind") == "file"]
        return min(files) if files else None

    @property
    def lost(self) -> int:
        """Rows of the run missing from the record: from the --log file if there is one (a
        file not written holds none), else from the record the summary is made of."""
        kept = self.taken if self.file_rows is None else min(self.taken, self.file_rows)
        return self.pushed + self.dropped - kept


class Recorder:
    """The ring, its logging process and the loop's `push`."""

    def __init__(self, sinks: Sequence[Sink] = (), ring_rows: int = 1 << 14,
                 drain_interval_s: float = 0.02, progress: ProgressSpec | None = None,
                 cpus: set[int] | None = None) -> None:
        """`cpus`: where the logging process (and every thread it starts) may run; give the
        CPUs other than the loop's, so its work never lands there."""
        self.ring = SharedRing(ring_rows)
        self.push = self.ring.push  # the loop's side: push(*row) -> bool
        ctx = mp.get_context("fork")  # no import, no pickling: the child starts in ~ms
        self._conn, child_conn = ctx.Pipe()
        self._sinks = list(sinks)  # this process's copies: `abandoned()` if the child dies
        self._proc = ctx.Process(target=_child_main, name="maglev-log", daemon=True,
                                 args=(self.ring, self._sinks, child_conn, drain_interval_s,
                                       progress, os.getpid(), cpus, self._conn))
        self._proc.start()
        # a Recorder never closed (a crash in the caller) must not keep the interpreter
        # waiting at exit for a child that ignores SIGTERM: kill it first
        mp.util.Finalize(self, _kill, args=(self._proc,), exitpriority=10)
        child_conn.close()
        self._result: LogResult | None = None

    @property
    def pid(self) -> int:
        """The logging process (to move it off the loop's CPU)."""
        assert self._proc.pid is not None
        return self._proc.pid

    @property
    def dropped(self) -> int:
        return self.ring.dropped

    def close(self, extra: dict[str, np.ndarray] | None = None) -> LogResult:
        """Drain, close the sinks with `extra`, collect the record (idempotent)."""
        if self._result is not None:
            return self._result
        t0 = time.monotonic()
        ring = self.ring
        ring.header[STOP] = 1
        reply: dict | None = None
        why = None
        try:
            self._conn.send(dict(extra or {}))
            if self._conn.poll(CLOSE_TIMEOUT_S):
                reply = self._conn.recv()
            else:
                why = f"the logging process did not answer in {CLOSE_TIMEOUT_S:g} s"
        except (EOFError, OSError):
            pass
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        taken = int(ring.header[TAIL])
        if reply is None:
            code = self._proc.exitcode
            why = why or ("the logging process died"
                          + (f" (signal {-code})" if code is not None and code < 0
                             else f" (exit status {code})"))
            result = LogResult(None, ring.head, taken, ring.dropped, why,
                               reports=abandon_sinks(self._sinks))
        else:
            result = LogResult(reply["rows"], ring.head, reply["taken"], ring.dropped,
                               reply["error"], reply["progress_shown"], reply["reports"])
        self._conn.close()
        ring.close()
        result.close_s = time.monotonic() - t0
        self._result = result
        return result


def _kill(proc: mp.process.BaseProcess) -> None:
    if proc.is_alive():
        proc.kill()
        proc.join()


def _child_main(ring: SharedRing, sinks: list[Sink], conn, interval_s: float,  # noqa: ANN001
                progress: ProgressSpec | None, parent_pid: int,
                cpus: set[int] | None = None, parent_end=None) -> None:  # noqa: ANN001
    """Pin to `cpus`, start the sinks that start (`start()`: telemetry threads, which inherit
    the pinning), drain the ring until the parent says stop (or is gone), close and reply
    (only to a parent that is still there)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if parent_end is not None:  # the fork's copy: with it open, the parent's death is no EOF
        parent_end.close()
    if cpus:
        with contextlib.suppress(AttributeError, OSError, ValueError):
            os.sched_setaffinity(0, cpus)
    start_sinks(sinks)
    memory = MemorySink()
    error: str | None = None
    live: list[Sink] = [memory, *sinks]
    line = ProgressLine(progress.duration_s, progress.tty) if progress is not None else None
    taken = 0

    def orphaned() -> bool:
        return os.getppid() != parent_pid

    def feed(block: np.ndarray) -> None:
        nonlocal error
        for sink in list(live):
            try:
                sink.write(block)
            except Exception as exc:  # noqa: BLE001 - reported once, the other sinks go on
                error = error or _describe(sink, exc)
                live.remove(sink)

    while True:
        stop = ring.header[STOP]  # read before the take: the last take gets everything
        block = ring.take()
        if block.size:
            taken += block.size
            feed(block)
        if line is not None:
            line.update(ring.latest())
        if stop or orphaned():
            break
        # a sleep that close()'s message cuts short, or the parent's death (EOF): in that
        # case the parent pid changes right after, and the next pass sees it
        conn.poll(interval_s)
    extra = {} if orphaned() else _receive(conn, EXTRA_TIMEOUT_S)
    if line is not None:
        line.end()
    error = close_sinks(live, extra, error)
    abandon_sinks([s for s in sinks if s not in live])  # a failed file: its temporary goes
    if not orphaned():
        _reply(conn, {"rows": memory.array(), "taken": taken, "error": error,
                      "progress_shown": bool(line is not None and line.shown),
                      "reports": sink_reports(sinks)}, orphaned)
    sys.stderr.flush()


def _receive(conn, timeout_s: float) -> dict:  # noqa: ANN001 - a multiprocessing Connection
    """close()'s message (the whole-run extras), or {} if none comes in time or the parent
    is gone (the pipe's EOF)."""
    try:
        return conn.recv() if conn.poll(timeout_s) else {}
    except (EOFError, OSError):
        return {}


def _reply(conn, message: dict, orphaned: Callable[[], bool]) -> None:  # noqa: ANN001
    """Send `message`, waiting for its reader only while the parent lives. A pipe blocks a
    writer whose message is larger than its buffer until the reader reads, so the send runs
    in a daemon thread; if the parent dies first, the child stops waiting (and exits, the
    thread with it)."""

    def send() -> None:
        with contextlib.suppress(OSError):  # EPIPE: the parent went while reading
            conn.send(message)

    sender = threading.Thread(target=send, name="maglev-log-reply", daemon=True)
    sender.start()
    while sender.is_alive() and not orphaned():
        sender.join(PARENT_POLL_S)


def start_sinks(sinks: Sequence[Sink]) -> None:
    """Call `start()` on the sinks that have one (never raises: a sink reports its own)."""
    for sink in sinks:
        start = getattr(sink, "start", None)
        if start is not None:
            with contextlib.suppress(Exception):
                start()


def close_sinks(sinks: list[Sink], extra: dict, error: str | None = None) -> str | None:
    """Close every sink with `extra` (those with a `begin_close` are all told first, so
    their bounded waits overlap); the first error line, or `error`."""
    for sink in sinks:
        begin = getattr(sink, "begin_close", None)
        if begin is not None:
            try:
                begin(extra)
            except Exception as exc:  # noqa: BLE001
                error = error or _describe(sink, exc)
    for sink in sinks:
        try:
            sink.close(extra)
        except Exception as exc:  # noqa: BLE001
            error = error or _describe(sink, exc)
    return error


def sink_reports(sinks: Sequence[Sink]) -> list[dict]:
    """The `report()` of every sink that has one (telemetry outputs)."""
    out = []
    for sink in sinks:
        report = getattr(sink, "report", None)
        if report is not None:
            with contextlib.suppress(Exception):
                out.append(report())
    return out


def abandon_sinks(sinks: Sequence[Sink]) -> list[dict]:
    """In the parent of a logging process that died: each sink's `abandoned()` report
    (files: the temporary removed, or what is in place counted)."""
    out = []
    for sink in sinks:
        abandoned = getattr(sink, "abandoned", None)
        if abandoned is not None:
            with contextlib.suppress(Exception):
                out.append(abandoned())
    return out


def _describe(sink: Sink, exc: BaseException) -> str:
    path = getattr(sink, "path", None)
    reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return f"{path}: {reason}" if path is not None else f"{type(sink).__name__}: {reason}"
