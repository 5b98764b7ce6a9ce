"""A single-producer, single-consumer ring of records in shared memory.

Layout: a 64-byte header of int64 words, then `capacity` packed rows (`records.ROW`). The
producer (the control loop) writes a row, then advances HEAD; the consumer (the logging
process) copies rows [TAIL, HEAD), then advances TAIL. Each counter has one writer, and a row
is written before the HEAD that publishes it (x86 and ARM64 keep an aligned 8-byte store
whole; the consumer reads HEAD before the rows), so no lock is needed. When the ring is full
the producer drops the row and counts it: the loop never waits for the consumer.

The memory is an anonymous shared mapping, inherited by the logging process it is forked
into: no name in /dev/shm to leave behind or to unlink, and no resource tracker process.
"""

from __future__ import annotations

import contextlib
import mmap

import numpy as np

from maglev_hil.records import DTYPE, ROW

HEADER_BYTES = 64
HEAD, TAIL, DROPPED, STOP = 0, 1, 2, 3  # header words


class SharedRing:
    """The ring; `push` is the producer's side, `take` the consumer's."""

    def __init__(self, capacity: int = 1 << 14) -> None:
        if capacity < 1 or capacity & (capacity - 1):
            raise ValueError(f"capacity must be a power of two, got {capacity}")
        self.capacity = capacity
        # anonymous memory is zeroed: the header starts at 0. OSError when it cannot be mapped
        self._map = mmap.mmap(-1, HEADER_BYTES + capacity * ROW.size,
                              flags=mmap.MAP_SHARED | mmap.MAP_ANONYMOUS)
        self._buf: memoryview = memoryview(self._map)
        self.header = self._buf[:HEADER_BYTES].cast("q")
        self.rows = np.ndarray((capacity,), DTYPE, buffer=self._buf, offset=HEADER_BYTES)
        self._mask = capacity - 1
        self._pack = ROW.pack_into
        self.head = 0  # the producer's copy of HEAD
        self.dropped = 0

    def push(self, *row: object) -> bool:
        """Write one row without blocking; False (counted in DROPPED) if the ring is full."""
        head = self.head
        hdr = self.header
        if head - hdr[TAIL] > self._mask:
            self.dropped += 1
            hdr[DROPPED] = self.dropped
            return False
        self._pack(self._buf, HEADER_BYTES + (head & self._mask) * ROW.size, *row)
        self.head = head = head + 1
        hdr[HEAD] = head
        return True

    def take(self) -> np.ndarray:
        """The rows published since the last take, copied out (consumer side)."""
        hdr = self.header
        head, tail = hdr[HEAD], hdr[TAIL]
        if head == tail:
            return self.rows[:0].copy()
        i, j = tail & self._mask, head & self._mask
        # i == j here is a full ring: the block wraps all the way round
        block = (self.rows[i:j].copy() if i < j
                 else np.concatenate((self.rows[i:], self.rows[:j])))
        hdr[TAIL] = head
        return block

    def latest(self) -> np.ndarray | None:
        """A copy of the newest published row, or None (for a progress display)."""
        head = self.header[HEAD]
        return None if head == 0 else self.rows[(head - 1) & self._mask].copy()

    def close(self) -> None:
        """Release this process's mapping (idempotent)."""
        if self._buf is None:
            return
        self.rows = None  # type: ignore[assignment]
        self.header.release()
        self._buf.release()
        self._buf = None  # type: ignore[assignment]
        with contextlib.suppress(BufferError):  # a view still exported: unmapped at exit
            self._map.close()
