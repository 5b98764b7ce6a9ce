"""Link faults the rig process injects into what it sends: drills for the host's receive path.

Each unit the rig sends (a serial frame's 12 bytes, or one CAN frame) passes `LinkFaults.apply`,
which decides, from one seeded random stream, whether it is dropped, its bytes corrupted,
delayed, held back behind the next unit (reordered) or sent twice (duplicated), and whether
the link is in a silent window. Delayed units wait in a heap until `due`; the rig process
sends them when their time comes (`pop_due`).

  drop P        each unit is lost with probability P
  corrupt P     each byte (serial: of the stream, delimiters included; CAN: of the payload)
                is replaced by another value with probability P
  duplicate P   each unit is sent twice with probability P
  reorder P     each unit is held back and sent after the next one with probability P
  delay P, MS   each unit is sent MS later with probability P
  silent MS@N   from frame N after the Arm on, nothing is sent for MS milliseconds
  kill N        the rig process kills itself (SIGKILL) at frame N after the Arm: see
                `maglev-hil rig`

Frames are counted from the rig's first accepted Arm (`RigEndpoint.arm_frame`), not from
the process's start, so a drill happens at the same point of the armed run however long
the host took to connect. For the same reason every fault starts there: until the first
armed frame (`frame(0, ...)`) units pass untouched, so the handshake and the Arm exchange
always get through and the drill's outcome does not hang on which reply the random stream
happened to hit (with 5 % drop and 1 % byte corruption, one reply in six is lost: three
tries of an Arm fail about once in 200 connects).
"""

from __future__ import annotations

import heapq
import random
import re
from dataclasses import dataclass, field
from typing import Any

NEVER = 1 << 62


@dataclass(frozen=True)
class FaultSpec:
    """What to inject; all off by default."""

    drop: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay: float = 0.0
    delay_ms: float = 0.0
    silent_ms: float = 0.0
    silent_at: int = -1
    kill_at: int = -1
    seed: int = 0

    @property
    def any(self) -> bool:
        return bool(self.drop or self.corrupt or self.duplicate or self.reorder
                    or (self.delay and self.delay_ms) or self.silent_at >= 0)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


_SILENT = re.compile(r"([0-9]+(?:\.[0-9]+)?)@([0-9]{1,12})")


def parse_silent(text: str) -> tuple[float, int]:
    """(ms, frame) of a ``MS@N`` spec; ValueError otherwise."""
    m = _SILENT.fullmatch(text)
    if m is None:
        raise ValueError(f"expected MS@FRAME (e.g. 20@500), got {text[:40]!r}")
    return float(m[1]), int(m[2])


@dataclass
class FaultCounts:
    units: int = 0
    dropped: int = 0
    corrupted_units: int = 0
    corrupted_bytes: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0
    silenced: int = 0


@dataclass
class LinkFaults:
    """The faults of `spec` over a stream of units (bytes, or a CAN frame's (id, payload))."""

    spec: FaultSpec = field(default_factory=FaultSpec)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.spec.seed)
        self.counts = FaultCounts()
        self._held: Any = None  # a unit held back for reordering
        self._delayed: list[tuple[int, int, Any]] = []
        self._n = 0
        self._silent_until = -1
        self._silent_from = NEVER
        self._armed = False  # faults start at the first armed frame

    def frame(self, k: int, now_ns: int) -> None:
        """Frame k after the Arm starts now (the faults start at frame 0, the silent window
        opens at its frame)."""
        self._armed = True
        if k == self.spec.silent_at:
            self._silent_from = now_ns
            self._silent_until = now_ns + int(self.spec.silent_ms * 1e6)

    def silent(self, now_ns: int) -> bool:
        return self._silent_from <= now_ns < self._silent_until

    def apply(self, unit: Any, now_ns: int) -> list[Any]:
        """The units to send now for `unit` (delayed ones are kept for `pop_due`)."""
        s, rng, c = self.spec, self._rng, self.counts
        if not self._armed:
            return [unit]
        c.units += 1
        if self.silent(now_ns):
            c.silenced += 1
            return []
        if s.drop and rng.random() < s.drop:
            c.dropped += 1
            return []
        if s.corrupt:
            unit = self._corrupt(unit)
        if s.delay and s.delay_ms and rng.random() < s.delay:
            c.delayed += 1
            self._n += 1
            heapq.heappush(self._delayed, (now_ns + int(s.delay_ms * 1e6), self._n, unit))
            return []
        out = [unit]
        if s.duplicate and rng.random() < s.duplicate:
            c.duplicated += 1
            out.append(unit)
        if self._held is not None:
            out.append(self._held)
            self._held = None
        elif s.reorder and rng.random() < s.reorder:
            c.reordered += 1
            self._held = out.pop(0)
        return out

    def _corrupt(self, unit: Any) -> Any:
        rng, p = self._rng, self.spec.corrupt
        if isinstance(unit, tuple):  # a CAN frame: corrupt the payload
            arb, data = unit
            new = self._corrupt_bytes(data, rng, p)
            return unit if new is data else (arb, new)
        return self._corrupt_bytes(unit, rng, p)

    def _corrupt_bytes(self, data: bytes, rng: random.Random, p: float) -> bytes:
        hits = [i for i in range(len(data)) if rng.random() < p]
        if not hits:
            return data
        b = bytearray(data)
        for i in hits:
            b[i] ^= rng.randrange(1, 256)  # a different value, never the same
        self.counts.corrupted_units += 1
        self.counts.corrupted_bytes += len(hits)
        return bytes(b)

    def next_due(self) -> int:
        """When the earliest delayed unit is due (monotonic ns), or NEVER."""
        return self._delayed[0][0] if self._delayed else NEVER

    def pop_due(self, now_ns: int) -> list[Any]:
        """The delayed units due by now_ns (silent windows still apply)."""
        out = []
        d = self._delayed
        while d and d[0][0] <= now_ns:
            unit = heapq.heappop(d)[2]
            if self.silent(now_ns):
                self.counts.silenced += 1
            else:
                out.append(unit)
        return out
