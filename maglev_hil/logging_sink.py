"""Non-blocking hand-off of cycle records to a background writer.

The loop `push`es one row per cycle into a preallocated ring (a list of row-tuple references
written by index: no allocation beyond the tuple the loop built, no lock, no I/O). A daemon
thread drains the rows written since its last pass every `drain_interval_s`, turns them into
a float64 block and hands it to the sinks. If the writer ever fell a whole ring behind, rows
are dropped and counted rather than the loop ever waiting.

Sinks implement `Sink` (`write(block)`, `close(extra)`): `MemorySink` keeps the run for the
end-of-run metrics, `NpzSink` and `CsvSink` write a file. A Rerun telemetry sink plugs in the
same way (``write`` -> ``rr.send_columns`` on an injected recording stream), so the viewer's
cost lands on the writer thread, never on the loop.

Thread safety: only the loop writes `head` and the rows at head; only the writer writes
`tail`; the writer copies rows [tail, head) before it advances tail, so the loop never
overwrites a row that has not been copied. Under the GIL each of those stores is atomic.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

#: The columns of one cycle's record, in order.
COLUMNS: tuple[str, ...] = (
    "cycle",  # the executed cycle's index
    "slot",  # the scheduler slot it ran in (slot - cycle = cycles skipped so far)
    "t_s",  # the rig's timestamp of the sensor frame [s]
    "y_m",  # the measured position (NaN: no frame)
    "x1_hat_m",
    "x2_hat_mps",
    "u_ctrl_v",  # the controller's output (NaN where it did not run)
    "u_cmd_v",  # the voltage commanded (after the supervisor)
    "enable",  # the command's enable bit
    "x1_true_m",  # the true state where the transport knows it (virtual), else NaN
    "x2_true_mps",
    "fault",  # safety.FaultKind value, 0 = none
    "flags",  # FLAG_* bits
)
FLAG_FRAME = 1  # a new sensor frame was used this cycle
FLAG_FINAL = 2  # the safe command written when the run ended


class Sink(Protocol):
    def write(self, block: np.ndarray) -> None:
        """Take a (rows, len(COLUMNS)) block; called on the writer thread only."""

    def close(self, extra: dict[str, np.ndarray]) -> None:
        """Flush and close; `extra` holds whole-run arrays (the loop's timing record)."""


class MemorySink:
    """Keeps every block; `array()` is the whole run (for metrics after the run)."""

    def __init__(self, columns: Sequence[str] = COLUMNS) -> None:
        self.columns = tuple(columns)
        self._blocks: list[np.ndarray] = []
        self.extra: dict[str, np.ndarray] = {}

    def write(self, block: np.ndarray) -> None:
        self._blocks.append(block)

    def close(self, extra: dict[str, np.ndarray]) -> None:
        self.extra = dict(extra)

    def array(self) -> np.ndarray:
        if not self._blocks:
            return np.empty((0, len(self.columns)))
        return np.concatenate(self._blocks)

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self.columns.index(name)]


class NpzSink(MemorySink):
    """Writes one .npz on close: one array per column plus the extra (timing) arrays."""

    def __init__(self, path: str | Path, columns: Sequence[str] = COLUMNS) -> None:
        super().__init__(columns)
        self.path = Path(path)
        with open(self.path, "wb"):  # fail at start-up, not after a 10 s run
            pass

    def close(self, extra: dict[str, np.ndarray]) -> None:
        super().close(extra)
        data = self.array()
        arrays = {c: data[:, i] for i, c in enumerate(self.columns)}
        arrays.update(extra)
        tmp = self.path.with_name(self.path.name + ".part")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        tmp.replace(self.path)


class CsvSink:
    """Writes rows as they are drained (header first); extra arrays are not written."""

    def __init__(self, path: str | Path, columns: Sequence[str] = COLUMNS) -> None:
        self.path = Path(path)
        self._f = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._f.write(",".join(columns) + "\n")

    def write(self, block: np.ndarray) -> None:
        np.savetxt(self._f, block, delimiter=",", fmt="%.17g")

    def close(self, extra: dict[str, np.ndarray]) -> None:
        self._f.close()


def sink_for_path(path: str | Path) -> Sink:
    """A file sink chosen by suffix: .npz or .csv (ValueError otherwise)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        return NpzSink(path)
    if suffix == ".csv":
        return CsvSink(path)
    raise ValueError(f"{path}: log file must end in .npz or .csv")


class Recorder:
    """The ring buffer and its writer thread."""

    def __init__(self, sinks: Sequence[Sink], columns: Sequence[str] = COLUMNS,
                 ring_rows: int = 1 << 14, drain_interval_s: float = 0.05) -> None:
        if ring_rows & (ring_rows - 1):
            raise ValueError("ring_rows must be a power of two")
        self.columns = tuple(columns)
        self.sinks = list(sinks)
        # A ring of references to the loop's row tuples: storing one is a pointer write
        # (~0.1 us), where converting it into a numpy row costs ~1.5 us warm and ~6 us in a
        # real-time cycle (measured); the writer thread does the conversion instead.
        self.ring: list[tuple[float, ...] | None] = [None] * ring_rows
        self._mask = ring_rows - 1
        self.head = 0  # rows pushed (loop thread only)
        self.tail = 0  # rows drained (writer thread only)
        self.dropped = 0
        self.error: BaseException | None = None
        self._interval = drain_interval_s
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="maglev-recorder", daemon=True)
        self._thread.start()

    @property
    def thread_ids(self) -> tuple[int, ...]:
        """The writer thread's kernel id (for moving it off the loop's CPU)."""
        tid = self._thread.native_id
        return () if tid is None else (tid,)

    def push(self, row: tuple[float, ...]) -> bool:
        """Hand over one row without blocking; False (counted) if the ring is full."""
        head = self.head
        if head - self.tail > self._mask:
            self.dropped += 1
            return False
        self.ring[head & self._mask] = row
        self.head = head + 1
        return True

    def _drain(self) -> None:
        head, tail = self.head, self.tail
        if head == tail:
            return
        i, j = tail & self._mask, head & self._mask
        # i == j here means a full ring: the block wraps all the way round
        rows = self.ring[i:j] if i < j else self.ring[i:] + self.ring[:j]
        block = np.array(rows, dtype=float).reshape(len(rows), len(self.columns))
        # let go of the row tuples now, so their floats go back to the interpreter's free
        # lists for the loop to reuse: a ring that kept 16k rows alive would make the loop
        # grow the heap (new arenas: page faults under mlockall) for its first 16k cycles
        if i < j:
            self.ring[i:j] = [None] * (j - i)
        else:
            self.ring[i:] = [None] * (len(self.ring) - i)
            self.ring[:j] = [None] * j
        self.tail = head
        for sink in self.sinks:
            sink.write(block)

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                self._drain()
            except BaseException as exc:  # keep the loop alive; report at close
                self.error = exc
                return

    def close(self, extra: dict[str, np.ndarray] | None = None) -> None:
        """Stop the writer, drain the rest and close every sink (idempotent).

        Raises the first writer error (an OSError from a full disk, say) after all sinks
        have been given the chance to close.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join()
        if self.error is None:
            try:
                self._drain()
            except BaseException as exc:
                self.error = exc
        first: BaseException | None = self.error
        for sink in self.sinks:
            try:
                sink.close(extra or {})
            except BaseException as exc:
                first = first or exc
        if first is not None:
            raise first
