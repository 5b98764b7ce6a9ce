"""A single-producer, single-consumer ring of records in shared memory.

Layout: a 64-byte header of int64 words, then `capacity` packed rows (`records.ROW`). The
producer (the control loop) writes a row, then advances HEAD; the consumer (the logging
process) copies rows [TAIL, HEAD), then advances TAIL. Each counter has one writer, and a row
is written before the HEAD that publishes it (x86 and ARM64 keep an aligned 8-byte store
whole; the consumer reads HEAD before the rows), so no lock is needed. When the ring is full
the producer drops the row and counts it: the loop never waits for the consumer.
"""

from __future__ import annotations

import contextlib
from multiprocessing import shared_memory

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
        self._shm = shared_memory.SharedMemory(create=True,
                                               size=HEADER_BYTES + capacity * ROW.size)
        self.name = self._shm.name
        buf = self._shm.buf
        assert buf is not None, "a new segment is mapped"  # None only once it is closed
        self._buf: memoryview = buf
        self.header = self._buf[:HEADER_BYTES].cast("q")
        for i in range(len(self.header)):
            self.header[i] = 0
        self.rows = np.ndarray((capacity,), DTYPE, buffer=self._buf, offset=HEADER_BYTES)
        self._mask = capacity - 1
        self._pack = ROW.pack_into
        self.head = 0  # the producer's copy of HEAD
        self.dropped = 0

    def unlink(self) -> None:
        """Remove the segment's name (mappings stay valid): call once the consumer has it."""
        self._shm.unlink()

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
        self._buf = None  # type: ignore[assignment]
        with contextlib.suppress(BufferError):  # a view still exported: unmapped at exit
            self._shm.close()
