"""`RerunSink`: one telemetry output as a logging sink (`logging.sinks.Sink`).

Made in the control process before the fork as a light spec (the output, the configuration
document, the recording id); nothing of Rerun exists until the logging process starts it
(`start()`, or the first block). Then a telemetry thread of the logging process imports
Rerun, opens the stream (connecting, spawning the viewer: seconds, if it must) and sends
what the drain loop queued, every `SEND_INTERVAL_S`. `write` only queues: a full queue
drops the block and counts it, so the drain loop (and the loop behind it) never waits for a
viewer.

Live outputs (spawn, connect, serve) are probed after each send (and every
`PROBE_INTERVAL_S`) with a bounded flush: blocks are counted delivered when a flush
succeeds. One whose flush fails is behind
and throttled: nothing more is sent until a flush confirms, and then what waited goes at
once (`LIVE_BACKLOG_ROWS` at most, the oldest dropped and counted). Only an output that has
never taken a block for `GIVE_UP_S` (nothing listens) is given up: one warning line, its
blocks dropped and counted. At close everything is sent and a live output gets
`LIVE_CLOSE_S` for the final flush (`CLOSE_BUDGET_S`: 0.5 s if it is still connecting),
its wait reported (`close_wait_s`); whatever is not delivered by then is dropped and
counted, and an output still stuck in the SDK is abandoned (the logging process exits with
`os._exit`: no Rust shutdown waits). A `--record` file must be complete: it is written to
a private temporary (`files.Staged`, made before the run) and renamed onto FILE.rrd only
with every block in it; anything short of that is a sink error (the run's record is
incomplete, exit 5), the temporary removed and every block counted dropped (an earlier
FILE.rrd is left as it was).
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.telemetry.options import Output

#: A live output sends every 0.5 s: with one chunk per plot (`telemetry.plots`), the record
#: and the odd event, some 16-20 chunks a second at any rate, which a viewer keeps up with.
SEND_INTERVAL_S = 0.5
RECORD_SEND_INTERVAL_S = 1.0  # a file: fewer, larger chunks (a smaller file, read faster)
PROBE_INTERVAL_S = 1.0
PROBE_TIMEOUT_S = 0.25
#: A live output that is behind waits longer for its flush (a busy machine, a slow viewer):
#: the telemetry thread may wait, the queue behind it holds 60 s.
BEHIND_PROBE_TIMEOUT_S = 1.0
#: An output that has never taken a block (nothing listens) is given up after this long;
#: one that has is throttled instead, never given up (see `RerunSink._pump`).
GIVE_UP_S = 5.0
#: A live output that falls behind holds at most this many rows (60 s at 1 kHz, ~7 MB),
#: dropping its oldest (counted): the end of the run, the rows that matter most, is kept.
LIVE_BACKLOG_ROWS = 60_000
LIVE_CLOSE_S = 3.0
#: A served recording lives in this process: after the final flush its relay is kept up
#: this long so that connected viewers take the run's last chunks (the relay gives no
#: receipt of what a viewer has taken).
SERVE_TAIL_S = 1.0
#: At close, by what the telemetry thread is doing (counted from the close, or from when it
#: began that, whichever is later): an output still connecting has delivered nothing and
#: will not now; a viewer that cannot start says so within a second; one still importing
#: Rerun or starting its server only needs CPU (a short run on a busy machine); one sending
#: gets LIVE_CLOSE_S.
CLOSE_BUDGET_S = {"connecting": 0.5, "starting the viewer": 1.0, "starting": 10.0,
                  "starting the server": 10.0, "starting the web viewer": 10.0}
RECORD_CLOSE_S = 20.0
LIVE_QUEUE_BLOCKS = 3000  # 60 s of 20 ms drains
RECORD_QUEUE_BLOCKS = 1 << 15

#: Every stream (and every sink given up on) stays referenced, so no Rust destructor runs
#: (and waits) in this process: it ends with os._exit.
_KEPT: list[Any] = []


def warn(message: str) -> None:
    with contextlib.suppress(OSError, ValueError):
        print(f"maglev-hil: warning: telemetry: {message}", file=sys.stderr, flush=True)


class RerunSink:
    """One Rerun output (see the module docstring for the contract)."""

    def __init__(self, output: Output, meta: dict[str, Any],
                 recording_id: str | None = None, linger: bool = False,
                 staged: Any = None) -> None:
        """`staged`: a `files.Staged` for a --record output (made by `telemetry_sinks`)."""
        self.output = output
        self.staged = staged
        self.linger = linger  # serve: keep the server up after close (offline writes)
        self.meta = meta
        self.recording_id = recording_id or str(uuid.uuid4())
        self.path = Path(output.target) if output.kind == "record" else None
        self.blocks = self.rows = 0
        self.dropped_blocks = self.dropped_rows = 0
        self.status = "ok"
        self.reason: str | None = None
        self._pending = [0, 0]  # sent, not yet confirmed delivered: blocks, rows
        self._backlog: list[np.ndarray] = []  # taken from the queue, not yet sent
        self.chunks = 0  # chunks sent (send_columns calls)
        self.close_wait_s: float | None = None  # the final flush's wait
        self._lock = threading.Lock()
        self._queue: queue.Queue[np.ndarray] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._extra: dict[str, Any] = {}
        self._dead = False
        self._phase_name = "starting"  # what the telemetry thread is doing, and since when
        self._phase_t = time.monotonic()
        self._warned = False
        self._closed = False
        self._marks: list[Any] = []  # events for the log (a trigger's), sent with the blocks

    @property
    def _phase(self) -> str:
        return self._phase_name

    @_phase.setter
    def _phase(self, name: str) -> None:
        self._phase_t = time.monotonic()
        self._phase_name = name

    # -- the drain loop's side -----------------------------------------------------------------
    def start(self) -> None:
        """Start the telemetry thread (import Rerun, connect) before the first block: the
        logging process calls this when it starts, after pinning itself off the loop's CPU
        (the thread and the SDK's threads inherit that)."""
        if self._thread is None:
            self._start()

    def write(self, block: np.ndarray) -> None:
        """Queue a block for the telemetry thread; never blocks."""
        if self._thread is None:
            self._start()
        with self._lock:
            self.blocks += 1
            self.rows += block.size
            if self._dead:
                self._drop(1, block.size)
                return
        assert self._queue is not None
        try:
            self._queue.put_nowait(block)
        except queue.Full:  # the oldest goes: the newest rows, the run's end, are kept
            with contextlib.suppress(queue.Empty):
                old = self._queue.get_nowait()
                with self._lock:
                    self._drop(1, old.size)
            try:
                self._queue.put_nowait(block)
            except queue.Full:
                with self._lock:
                    self._drop(1, block.size)

    def mark(self, cycle: int, t_s: float, level: str, text: str) -> None:
        """An event for this output's log (a --trigger that fired), sent with the next
        blocks; never blocks."""
        from maglev_hil.telemetry.layout import Event

        with self._lock:
            self._marks.append(Event(cycle, t_s, level, text))

    def begin_close(self, extra: dict[str, Any]) -> None:
        """Tell the telemetry thread to finish (so several outputs finish at once)."""
        if self._thread is None:
            self._start()
        self._extra = dict(extra)
        self._stop.set()

    def close(self, extra: dict[str, Any]) -> None:
        """Finish within the budget; a --record output that is not complete raises."""
        if self._closed:
            return
        self._closed = True
        if not self._stop.is_set():
            self.begin_close(extra)
        assert self._thread is not None
        t0 = time.monotonic()
        while self._thread.is_alive():
            phase, since = self._phase, self._phase_t
            budget = (RECORD_CLOSE_S if self.path is not None
                      else CLOSE_BUDGET_S.get(phase, LIVE_CLOSE_S))
            left = max(t0, since) + budget - time.monotonic()
            if left <= 0:
                break
            self._thread.join(min(left, 0.05))
        if self._thread.is_alive():
            _KEPT.append(self)
            self._give_up("unreachable" if self.output.live else "incomplete",
                          f"still {self._phase} when the run ended", warn_now=False)
        if self.path is not None and not (self.dropped_blocks or self.status != "ok"):
            try:
                self._commit()  # a run with no row (it failed at connect): none made
            except OSError as exc:
                self._give_up("incomplete", exc.strerror or str(exc), warn_now=False)
        if self.path is not None and (self.dropped_blocks or self.status != "ok"):
            self._discard()
            self._final_warning()
            raise RuntimeError(f"{self.dropped_blocks} of {self.blocks} blocks not written "
                               f"({self.reason or self.status}); the file was not written")
        self._final_warning()

    def _commit(self) -> None:
        if self.staged is not None:
            if self.rows:
                self.staged.commit()
            else:  # no recording of a run that recorded nothing: an earlier file kept
                self.staged.discard()

    def _discard(self) -> None:
        """An incomplete recording is not put in place: every block counted dropped."""
        if self.staged is not None:
            self.staged.discard()
        with self._lock:
            self.dropped_blocks, self.dropped_rows = self.blocks, self.rows

    def abandoned(self) -> dict[str, Any]:
        """In the control process after the logging process died: the temporary of a
        recording removed (unless it was put in place already); this output's report."""
        if self.staged is not None and not self.staged.committed():
            self.staged.discard()
            self.status, self.reason = "incomplete", "the logging process died"
        return self.report()

    def report(self) -> dict[str, Any]:
        """This output's line of the summary's "telemetry" object."""
        with self._lock:
            return {"kind": "telemetry", "output": self.output.kind,
                    "target": self.output.target,
                    "url": self.output.url if self.output.live else None,
                    "status": self.status, "rows": self.rows, "blocks": self.blocks,
                    "dropped_blocks": self.dropped_blocks, "dropped_rows": self.dropped_rows,
                    "chunks": self.chunks,
                    "close_wait_s": (None if self.close_wait_s is None
                                     else round(self.close_wait_s, 3)),
                    "error": self.reason}

    # -- the telemetry thread ------------------------------------------------------------------
    def _start(self) -> None:
        size = RECORD_QUEUE_BLOCKS if self.path is not None else LIVE_QUEUE_BLOCKS
        self._queue = queue.Queue(size)
        self._thread = threading.Thread(target=self._main, name=f"rerun-{self.output.kind}",
                                        daemon=True)
        self._thread.start()

    def _drop(self, blocks: int, rows: int) -> None:  # with the lock held
        self.dropped_blocks += blocks
        self.dropped_rows += rows

    def _give_up(self, status: str, reason: str, warn_now: bool = True) -> None:
        """Drop what was not delivered and everything after; one warning line."""
        with self._lock:
            if self._dead:
                return
            self._dead = True
            self.status, self.reason = status, reason
            self._drop(*self._pending)
            self._pending = [0, 0]
            for b in self._backlog:
                self._drop(1, b.size)
            self._backlog = []
            q = self._queue
            while q is not None:
                try:
                    b = q.get_nowait()
                except queue.Empty:
                    break
                self._drop(1, b.size)
        if warn_now:
            self._warned = True
            warn(f"{self.output.label}: {reason}; its telemetry is dropped from here on "
                 "(counted in the summary), the run goes on")

    def _final_warning(self) -> None:
        if self._warned or (self.status == "ok" and not self.dropped_blocks):
            return
        self._warned = True
        warn(f"{self.output.label}: {self.reason or self.status}; {self.dropped_blocks} of "
             f"{self.blocks} blocks dropped")

    def _main(self) -> None:
        try:
            stream = self._open()
        except Exception as exc:  # noqa: BLE001 - any failure is this output's, not the run's
            from maglev_hil.telemetry.viewer import ViewerUnavailable

            status = "unavailable" if isinstance(exc, ViewerUnavailable) else "failed"
            self._give_up(status, str(exc) or type(exc).__name__)
            return
        try:
            self._pump(stream)
        except Exception as exc:  # noqa: BLE001
            _KEPT.append(stream)
            self._give_up("failed", f"{type(exc).__name__}: {exc}")

    def _open(self) -> Any:
        from maglev_hil.telemetry.blueprint import default_blueprint
        from maglev_hil.telemetry.stream import Stream, import_rerun

        import_rerun()  # "starting": CPU only (the phases set below may wait on the network)
        default_blueprint(self.output.live)
        o = self.output
        if o.kind == "spawn":
            from maglev_hil.telemetry.viewer import spawn_viewer

            self._phase = "starting the viewer"
            spawn_viewer(o.port)
        kind_phase = {"record": "opening the file", "serve": "starting the server",
                      "web": "starting the server"}

        def phase(name: str) -> None:  # connecting means waiting on the network: spawn, connect
            self._phase = kind_phase.get(o.kind, name) if name == "connecting" else name

        stream = Stream(o, self.meta, self.recording_id, phase,
                        None if self.staged is None else self.staged.temp)
        _KEPT.append(stream)  # dropped only by os._exit (a Rust drop may wait)
        if o.kind == "serve":  # its address was tried before the run (options._try_bind)
            print(f"maglev-hil: telemetry: serving on {o.target}: rerun --connect {o.url}",
                  file=sys.stderr, flush=True)
        elif o.kind == "web":  # its relay listens now: the page finds its data when opened
            from maglev_hil.telemetry.web import serve_page

            self._phase = "starting the web viewer"
            serve_page(o)
        return stream

    def _pump(self, stream: Any) -> None:
        """Send what is queued every interval. A live output whose flush does not confirm
        is behind: it sends nothing more until one does (throttled: the viewer sets the
        pace, and what waits goes as one larger send, fewer chunks), holding at most
        `LIVE_BACKLOG_ROWS` rows. At the end everything goes, and the final flush waits
        at most the close budget (`close_wait_s` in the report)."""
        self._phase = "sending"
        live = self.output.live
        q = self._queue
        assert q is not None
        next_probe = time.monotonic() + PROBE_INTERVAL_S
        failing_since: float | None = None
        behind = delivered = False
        while True:
            stop = self._stop.is_set()  # read before draining: the last pass gets everything
            with self._lock:
                while True:
                    try:
                        self._backlog.append(q.get_nowait())
                    except queue.Empty:
                        break
                self._trim_backlog()
            if self._dead:
                return
            sent_now = bool(self._backlog) and (stop or not behind)
            if sent_now:
                self._send(stream)
            with self._lock:
                marks, self._marks = self._marks, []
            if marks:
                stream.send_events(marks)
            now = time.monotonic()
            if live and not stop and (behind or sent_now or now >= next_probe):
                sent = self._pending[0] > 0
                if self._confirm(stream, BEHIND_PROBE_TIMEOUT_S if behind else PROBE_TIMEOUT_S):
                    failing_since, behind, delivered = None, False, delivered or sent
                else:
                    behind = True
                    failing_since = failing_since or now - PROBE_TIMEOUT_S
                    if not delivered and now - failing_since >= GIVE_UP_S:
                        self._give_up("unreachable", f"nothing took the data for "
                                      f"{GIVE_UP_S:g} s (no viewer at {self.output.url}?)")
                        return
                next_probe = time.monotonic() + PROBE_INTERVAL_S
            if stop:
                break
            self._stop.wait(SEND_INTERVAL_S if live else RECORD_SEND_INTERVAL_S)
        # the summary counts the rows the run gave this output: a reader of a saved stream
        # tells a whole one from one that lost blocks (reader._incomplete)
        stream.end({**self._extra, "record_rows": self.rows})
        self.chunks = stream.chunks
        self._phase = "delivering the last blocks"
        budget = RECORD_CLOSE_S - 1.0 if not live else LIVE_CLOSE_S - 0.25
        t0 = time.monotonic()
        ok = self._confirm(stream, budget)
        if ok and self.output.kind in ("serve", "web") and not self.linger:
            time.sleep(min(SERVE_TAIL_S, max(0.0, t0 + budget - time.monotonic())))
        self.close_wait_s = time.monotonic() - t0
        if not ok:
            self._give_up("unreachable" if live else "incomplete",
                          f"the final flush failed after {self.close_wait_s:.2f} s (of "
                          f"{budget:g} s)" if live else "the file could not be flushed",
                          warn_now=False)
            return
        if not self.linger:
            stream.disconnect()

    def _trim_backlog(self) -> None:  # with the lock held
        rows = sum(b.size for b in self._backlog)
        while len(self._backlog) > 1 and rows > LIVE_BACKLOG_ROWS and self.output.live:
            old = self._backlog.pop(0)
            rows -= old.size
            self._drop(1, old.size)

    def _send(self, stream: Any) -> None:
        with self._lock:
            blocks, self._backlog = self._backlog, []
        stream.send(np.concatenate(blocks) if len(blocks) > 1 else blocks[0])
        self.chunks = stream.chunks
        with self._lock:
            self._pending[0] += len(blocks)
            self._pending[1] += sum(b.size for b in blocks)

    def _confirm(self, stream: Any, timeout_s: float) -> bool:
        """A bounded flush: True (and the pending blocks counted delivered) if it made it."""
        try:
            stream.flush(timeout_s)
        except Exception:  # noqa: BLE001 - the SDK raises RuntimeError on a timeout
            return False
        with self._lock:
            self._pending = [0, 0]
        return True
