"""The rig process's `--log` writer: every row of an open-ended run, in bounded memory.

The rig's records are fixed-size rings (`rowring.RowRing`) so that the rig's 1 ms loop
never grows or copies a buffer. To keep every row of a run that lasts as long as a user
leaves it, a thread takes the new rows out of each ring every `interval_s` and appends them
to a spill file, long before the ring comes round to them (a ring of 16 s at 1 kHz against
a 0.1 s drain). The spill files are unlinked temporary files next to the log (a killed rig
leaves nothing behind, and they are page cache, not the process's memory). `finish` writes
the `.npz` from them, mapped rather than read in, so the end of a long run costs no memory
either. Rows a ring overwrote before the writer took them (only if the writer was held up
for the ring's whole length) are counted in `lost`, never silently missing.

Scheduling: start the writer *after* the loop's real-time set-up, so that it inherits the
loop's policy, priority and CPU. The GIL couples the two threads: a writer at a lower
priority (or on a CPU the host's loop owns) preempted while it holds the GIL would hold up
the loop for as long as it waits for its CPU back. At the loop's priority on the loop's CPU
it holds the GIL only while it runs: to copy 0.1 s of rows (13 kB at 1 kHz) out of the
rig's three rings takes 16 us (p50, measured), every `interval_s`; its file writes block, if
at all, with the GIL released. Its stack is
small: under the set-up's mlockall a whole default stack (8 MB) would be made resident.
"""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path
from typing import IO, Any

import numpy as np

from maglev_hil.files import Staged
from maglev_hil.rig.rowring import RowRing

#: How often the writer takes the rings' new rows.
INTERVAL_S = 0.1
#: The writer thread's stack.
STACK_BYTES = 256 * 1024


class _Spill:
    """One ring's rows taken so far, in an unlinked temporary file."""

    def __init__(self, ring: RowRing, directory: Path) -> None:
        self.ring = ring
        self.file: IO[bytes] = tempfile.TemporaryFile(  # noqa: SIM115 - closed by LogWriter
            dir=directory, prefix=".rig-log-")
        self.taken = 0  # the ring's index of the next row to take
        self.rows = 0  # rows in the file
        self.lost = 0  # rows the ring overwrote before they were taken

    def drain(self) -> None:
        first, data = self.ring.since(self.taken)
        self.lost += first - self.taken
        n = len(data) // self.ring.row_size
        self.taken = first + n
        if n:
            self.file.write(data)
            self.rows += n

    def mapped(self) -> np.ndarray:
        """The file's rows, mapped (not read into memory)."""
        self.file.flush()
        if not self.rows:
            return np.zeros(0, self.ring.dtype)
        return np.memmap(self.file, self.ring.dtype, mode="r", shape=(self.rows,))


class LogWriter:
    """Takes every row of `rings` ({column prefix: ring}) out to spill files next to
    `path`; `finish(extra)` writes `path` (.npz: PREFIX_COLUMN arrays plus `extra`)."""

    def __init__(self, path: Path, rings: dict[str, RowRing],
                 interval_s: float = INTERVAL_S) -> None:
        """OSError if `path` (np.savez's name for it: .npz appended unless it ends so)
        cannot be staged (`files.Staged`): before the run, not after it."""
        path = Path(path)
        self.path = path if path.name.endswith(".npz") else path.with_name(path.name + ".npz")
        self._out = Staged(self.path)  # renamed onto path when whole; an old file kept
        directory = self.path.parent
        self._spills = {prefix: _Spill(ring, directory) for prefix, ring in rings.items()}
        self._interval_s = interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="rig-log", daemon=True)
        self.error: str | None = None  # a spill write that failed (the run goes on)

    def start(self) -> LogWriter:
        """Start the thread: after the loop's real-time set-up (see the module docstring)."""
        old = threading.stack_size(STACK_BYTES)
        try:
            self._thread.start()
        finally:
            threading.stack_size(old)
        return self

    def _main(self) -> None:
        while True:
            stop = self._stop.is_set()  # read before the drain: the last one takes all
            self._drain()
            if stop or self.error is not None:
                return
            self._stop.wait(self._interval_s)

    def _drain(self) -> None:
        try:
            for spill in self._spills.values():
                spill.drain()
        except OSError as exc:
            self.error = f"{self.path}: {exc.strerror or exc}"

    def stop(self) -> None:
        """Take the last rows and end the thread (idempotent): call when the loop is over."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        elif self._thread.ident is None:  # never started: take the rows here
            self._drain()

    def report(self) -> dict[str, Any]:
        """Rows written and lost, per ring (for the rig's summary)."""
        return {"path": str(self.path),
                "rows": {p: s.rows for p, s in self._spills.items()},
                "lost": {p: s.lost for p, s in self._spills.items()},
                "error": self.error}

    def finish(self, extra: dict[str, Any] | None = None) -> None:
        """Stop, then write the .npz: every row taken plus `extra`; OSError if it cannot
        be written (or a spill write failed). The spill files are closed either way."""
        self.stop()
        try:
            if self.error is not None:
                raise OSError(self.error)
            arrays: dict[str, Any] = {}
            for prefix, spill in self._spills.items():
                rows = spill.mapped()
                arrays.update({f"{prefix}_{name}": rows[name] for name in rows.dtype.names or ()})
            arrays.update(extra or {})
            with self._out.open("wb") as fh:
                np.savez(fh, **arrays)
            self._out.commit()
        finally:
            self._out.discard()  # nothing if committed
            self.close()

    def close(self) -> None:
        """Close (and so delete) the spill files."""
        for spill in self._spills.values():
            spill.file.close()
