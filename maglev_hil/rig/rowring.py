"""A fixed-size ring of packed rows: the rig's records, bounded however long the rig runs.

A rig process runs for as long as a user leaves it; a record that grows with the run costs
memory without bound and, when it grows by copying, a stall of the loop that appends to it.
A ring never grows: its buffer is allocated (and touched) once, `append` packs a row over
the oldest one, and the ring keeps the newest `capacity` rows (`window`). Rows that must all
be kept (the rig's `--log`) are taken out as they come by a writer (`since`, from another
thread: `rig.logwriter`) before the ring comes round to them.

Thread safety: one appending thread, one taking thread, both Python code under the GIL. A
row is packed by one C call before the count that publishes it is stored, and a copy out is
one C call per slice, so a taker sees whole rows; rows the appender overwrote while a copy
was made are found by the count read after it and left out (`since`).
"""

from __future__ import annotations

import struct

import numpy as np


class RowRing:
    """The newest `capacity` rows of `row` (a `struct.Struct`), viewed as `dtype`.

    `n`: rows appended so far (never wraps); `window()`: the rows held, oldest first;
    `dropped`: rows appended that the ring no longer holds.
    """

    def __init__(self, row: struct.Struct, dtype: np.dtype, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if dtype.itemsize != row.size:
            raise ValueError(f"dtype of {dtype.itemsize} bytes for rows of {row.size}")
        self.row_size = row.size
        self.dtype = dtype
        self.capacity = capacity
        self.n = 0
        self.buf = bytearray(row.size * capacity)  # zero-filled: resident from the start
        self._pack = row.pack_into

    def append(self, *row: object) -> None:
        """One row, over the oldest when the ring is full (no allocation, no copy)."""
        n = self.n
        self._pack(self.buf, (n % self.capacity) * self.row_size, *row)
        self.n = n + 1

    def __len__(self) -> int:
        """The rows held."""
        return min(self.n, self.capacity)

    @property
    def dropped(self) -> int:
        """Rows appended that the ring no longer holds (overwritten by newer ones)."""
        return self.n - len(self)

    def _copy(self, first: int, end: int) -> bytes:
        """Rows [first, end) in order (all held), as bytes: one slice, or two across the
        ring's end."""
        size, cap = self.row_size, self.capacity
        if first >= end:
            return b""
        i, j = first % cap, end % cap
        if i < j:
            return bytes(self.buf[i * size:j * size])
        return bytes(self.buf[i * size:]) + bytes(self.buf[:j * size])

    def since(self, start: int) -> tuple[int, bytes]:
        """(first, data): the rows from index `start` on that the ring still holds, packed,
        oldest first, row `first` leading (first > start: rows start..first-1 were
        overwritten before they were taken). For a writer in another thread."""
        cap = self.capacity
        end = self.n
        first = max(start, end - cap)
        data = self._copy(first, end)
        safe = self.n - cap  # rows appended during the copy overwrote the rows before this
        if safe > first:
            data = data[(min(safe, end) - first) * self.row_size:]
            first = safe
        return first, data

    def window(self) -> np.ndarray:
        """The rows held, oldest first, as a structured array: a view of the
        buffer while the ring has not come round (valid until the next append; a run of
        known length, preallocated, is read without a copy), else a copy."""
        if self.n <= self.capacity:
            return np.frombuffer(self.buf, self.dtype, self.n)
        return np.frombuffer(self._copy(self.n - self.capacity, self.n), self.dtype)
