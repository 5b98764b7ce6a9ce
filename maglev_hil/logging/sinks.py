"""Where the logging process puts the rows: memory (for the end-of-run summary) and files.

A sink implements `write(block)` (a structured array of `records.DTYPE` rows, called in the
logging process only) and `close(extra)` (flush and close; `extra` holds whole-run arrays such
as the loop's timing record). Optional: `start()` (called in the logging process when it
starts, before any block: a sink's threads start there), `begin_close(extra)` (start
finishing: every sink is
told before any is waited for) and `report() -> dict` (the sink's figures, handed back to
the control process in `LogResult.reports`). Telemetry sinks (`telemetry.RerunSink`) plug
in the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, TextIO

import numpy as np

from maglev_hil import records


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


class NpzSink(MemorySink):
    """One .npz on close: a column per field plus the extra (timing) arrays."""

    def __init__(self, path: str | Path) -> None:
        super().__init__()
        self.path = Path(path)
        with open(self.path, "wb"):  # fail at start-up, not after the run
            pass

    def close(self, extra: dict[str, np.ndarray]) -> None:
        records.save(self.array(), self.path, extra)


class CsvSink:
    """Rows appended as they arrive (the header first); extra arrays are not written.

    The file is created when the sink is made (so a bad path fails before the run) but only
    opened for writing in the logging process: no buffered text is ever copied by the fork.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        with open(self.path, "w", encoding="utf-8", newline="") as f:
            records.write_csv_header(f)
        self._f: TextIO | None = None

    def write(self, block: np.ndarray) -> None:
        if self._f is None:
            self._f = open(self.path, "a", encoding="utf-8", newline="")  # noqa: SIM115
        records.write_csv_rows(self._f, block)

    def close(self, extra: dict[str, np.ndarray]) -> None:
        if self._f is not None:
            self._f.close()


def sink_for_path(path: str | Path) -> Sink:
    """A file sink chosen by suffix (.npz or .csv); ValueError otherwise, OSError if the file
    cannot be created."""
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        return NpzSink(path)
    if suffix == ".csv":
        return CsvSink(path)
    raise ValueError(f"{path}: log file must end in .npz or .csv")
