"""Alive-counter check, E2E profile 1 style, shared by the CAN and the serial decoders."""

from __future__ import annotations

from .errors import Reason

MAX_DELTA_COUNTER = 3
"""Largest counter step still accepted: up to two lost frames in a row are tolerated (and
counted as lost); a bigger step cannot be told apart from 16 + n lost frames, so it is
refused as COUNTER_JUMP and the check resynchronises on that frame."""


class CounterCheck:
    """Checks the 4-bit alive counter of each stream (one per CAN id or serial type).

    delta = (counter - last) mod 16: 0 -> COUNTER_REPEAT (refused, reference kept);
    1..MAX_DELTA_COUNTER -> accepted, delta - 1 frames counted in ``lost``;
    larger -> COUNTER_JUMP (refused, reference moves to this counter so the next frame
    passes). The first frame of a stream after construction or :meth:`reset` is accepted.
    """

    __slots__ = ("_last", "lost")

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self.lost = 0

    def reset(self, stream: int | None = None) -> None:
        """Forget the reference (after a reconnect or a silence longer than 8 cycles)."""
        if stream is None:
            self._last.clear()
        else:
            self._last.pop(stream, None)

    def check(self, stream: int, counter: int) -> Reason | None:
        last = self._last.get(stream)
        if last is None:
            self._last[stream] = counter
            return None
        delta = (counter - last) & 0xF
        if delta == 0:
            return Reason.COUNTER_REPEAT
        self._last[stream] = counter
        if delta > MAX_DELTA_COUNTER:
            return Reason.COUNTER_JUMP
        self.lost += delta - 1
        return None
