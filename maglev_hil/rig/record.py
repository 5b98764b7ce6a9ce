"""The rig's own per-cycle record: what the rig did, as the rig saw it.

One row per rig cycle: every frame the rig sampled (sent, or silenced by an injection), and
every cycle the rig ran on its own between two frames (while the host stalled). The rows
live in a fixed-size ring (`rowring.RowRing`), written a row at a time by one packed store
and never grown or copied inside the rig's loop: it holds the newest `capacity` rows and
counts the ones it no longer holds (`dropped`). A run of known length preallocates the whole
run (the virtual transport); a rig process that runs open-ended keeps every row by taking
them out to its `--log` file as they come (`rig.logwriter`).
"""

from __future__ import annotations

import struct

import numpy as np

from maglev_hil.rig.rowring import RowRing

#: The row layout. t_ns: rig time [ns]; frame: the frame's seq, -1 for a cycle without a
#: frame; x1_m, x2_m: the true state; upper_v: the voltage on the upper coil at that instant
#: (a command answering the frame comes after its row); state: RigState value; faults:
#: latched Fault bits. State, faults and voltage are those after the cycle's injections.
DTYPE = np.dtype([("t_ns", "<i8"), ("frame", "<i8"), ("x1_m", "<f8"), ("x2_m", "<f8"),
                  ("upper_v", "<f8"), ("state", "u1"), ("faults", "u1")])
COLUMNS: tuple[str, ...] = DTYPE.names or ()
_ROW = struct.Struct("<qqdddBB")
#: Rows held by default: 16 s at 1 kHz (688 kB).
DEFAULT_CAPACITY = 1 << 14


ROW_SIZE = _ROW.size
#: pack_row(buffer, offset, t_ns, frame, x1_m, x2_m, upper_v, state, faults): one row.
pack_row = _ROW.pack_into


class RigRecord(RowRing):
    """Rows appended by `append` (or, on a hot path, `pack_row` into `buf` at offset
    `(n % capacity) * ROW_SIZE`, then `n += 1`); `arrays()` and `[column]` copy the rows
    held."""

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        super().__init__(_ROW, DTYPE, capacity)

    @property
    def rows(self) -> np.ndarray:
        """The rows held, oldest first (`window`: a view until the ring comes round)."""
        return self.window()

    def arrays(self) -> dict[str, np.ndarray]:
        """A copy of the rows held, by column."""
        rows = self.window()
        return {name: rows[name].copy() for name in COLUMNS}

    def __getitem__(self, name: str) -> np.ndarray:
        """One column of the rows held (a copy)."""
        return self.window()[name].copy()


assert DTYPE.itemsize == ROW_SIZE
