"""Where the logging process puts the rows: memory (for the end-of-run summary) and files.

A sink implements `write(block)` (a structured array of `records.DTYPE` rows, called in the
logging process only) and `close(extra)` (flush and close; `extra` holds whole-run arrays such
as the loop's timing record). Optional: `start()` (called in the logging process when it
starts, before any block: a sink's threads start there), `begin_close(extra)` (start
finishing: every sink is
told before any is waited for), `report() -> dict` (the sink's figures, handed back to
the control process in `LogResult.reports`) and `abandoned() -> dict` (called in the control
process when the logging process died: clean up what it left, report what is in place).
Telemetry sinks (`telemetry.RerunSink`) plug in the same way.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from maglev_hil import records
from maglev_hil.files import Staged


class Sink(Protocol):
    def write(self, block: np.ndarray) -> None: ...

    def close(self, extra: dict[str, np.ndarray]) -> None: ...


class MemorySink:
    """Keeps every block; `array()` is the whole run."""

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []

    def write(self, block: np.ndarray) -> None:
        self._blocks.append(block)

    def close(self, extra: dict[str, np.ndarray]) -> None:
        pass

    def array(self) -> np.ndarray:
        return np.concatenate(self._blocks) if self._blocks else records.empty(0)


class _FileSink:
    """What the file sinks share: the file is staged (`files.Staged`) when the sink is made,
    in the control process (a directory that cannot take it fails before the run), and put
    in place only whole, at close, by the logging process. A run that recorded no row
    writes nothing: an existing file is left as it was. `rows_written` is what the file in
    place holds; if the logging process dies, the control process calls `abandoned()`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.out = Staged(self.path)
        self.rows_written = 0

    def _commit(self, rows: int) -> None:
        if not rows:
            self.out.discard()
            return
        self.out.commit()
        self.rows_written = rows

    def report(self) -> dict:
        return {"kind": "file", "path": str(self.path), "rows_written": self.rows_written}

    def abandoned(self) -> dict:
        """In the control process, after the logging process died: its temporary removed
        (an existing file kept), unless it had been put in place already (then counted)."""
        if self.out.committed():
            with contextlib.suppress(Exception):
                self.rows_written = int(records.load(self.path).size)
        else:
            self.out.discard()
        return self.report()


class NpzSink(MemorySink, _FileSink):
    """One .npz on close: a column per field plus the extra (timing) arrays."""

    def __init__(self, path: str | Path) -> None:
        MemorySink.__init__(self)
        _FileSink.__init__(self, path)

    def close(self, extra: dict[str, np.ndarray]) -> None:
        rows = self.array()
        try:
            if rows.size:
                with self.out.open("wb") as fh:
                    records.write_npz(fh, rows, extra)
            self._commit(rows.size)
        except BaseException:
            self.out.discard()
            raise


class CsvSink(_FileSink):
    """Rows appended as they arrive (the header first); extra arrays are not written.

    The header goes into the staged file when the sink is made, but the file is only opened
    for appending in the logging process: no buffered text is ever copied by the fork.
    """

    def __init__(self, path: str | Path) -> None:
        super().__init__(path)
        with self.out.open("w", encoding="utf-8", newline="") as f:
            records.write_csv_header(f)
        self._f: IO[Any] | None = None
        self._rows = 0

    def write(self, block: np.ndarray) -> None:
        if self._f is None:
            self._f = self.out.open("a", encoding="utf-8", newline="")
        records.write_csv_rows(self._f, block)
        self._rows += block.size

    def close(self, extra: dict[str, np.ndarray]) -> None:
        try:
            if self._f is not None:
                self._f.close()
            self._commit(self._rows)
        except BaseException:
            self.out.discard()
            raise


def sink_for_path(path: str | Path) -> Sink:
    """A file sink chosen by suffix (.npz or .csv); ValueError otherwise, OSError if its
    directory cannot take the staged file."""
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        return NpzSink(path)
    if suffix == ".csv":
        return CsvSink(path)
    raise ValueError(f"{path}: log file must end in .npz or .csv")
