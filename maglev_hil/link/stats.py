"""Counters of one link and its round-trip histogram: the host's transports keep them, and the
rig process uses the histogram for its own round trips."""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import Any

#: Round-trip histogram range: 1 us bins up to this many microseconds.
RTT_BINS_US = 20_000


@dataclass
class LinkStats:
    """Counters of one link; plain ints updated in place (no allocation per frame)."""

    frames_in: int = 0
    frames_out: int = 0
    bad_frames: dict[str, int] = field(default_factory=dict)
    late_frames: int = 0  # frames that arrived after the read deadline they were meant for
    missing_frames: int = 0  # reads that returned no new frame by their deadline
    lost_frames: int = 0  # gaps in the rig's sequence counter
    superseded_frames: int = 0  # older frames dropped because a newer one was queued
    rtt_count: int = 0
    rtt_sum_ns: int = 0
    rtt_max_ns: int = 0
    duplicated_frames: int = 0  # frames received again (same seq, or refused as a repeat)
    stale_frames: int = 0  # frames older than one already received (reordered, delayed)
    link_lost_frames: int = 0  # frames the rig sent that never arrived intact (seq gaps)
    #: round trips by whole microseconds (the last bin: RTT_BINS_US and beyond), preallocated
    rtt_hist: array = field(default_factory=lambda: array("q", bytes(8 * (RTT_BINS_US + 1))),
                            repr=False)

    def bad(self, reason: str) -> None:
        """Count a frame rejected by the codec (CRC, length, unknown id, ...)."""
        self.bad_frames[reason] = self.bad_frames.get(reason, 0) + 1

    def add_rtt(self, rtt_ns: int) -> None:
        """One round trip (no allocation)."""
        self.rtt_count += 1
        self.rtt_sum_ns += rtt_ns
        if rtt_ns > self.rtt_max_ns:
            self.rtt_max_ns = rtt_ns
        us = rtt_ns // 1000
        self.rtt_hist[us if 0 <= us < RTT_BINS_US else RTT_BINS_US] += 1

    def rtt_percentile_us(self, q: float) -> float | None:
        """The q-quantile (0..1) of the round trips, to the microsecond (upper bin edge);
        None without round trips."""
        n = self.rtt_count
        if not n:
            return None
        rank = max(1, math.ceil(q * n))
        seen = 0
        for us, c in enumerate(self.rtt_hist):
            seen += c
            if seen >= rank:
                return float(us + 1) if us < RTT_BINS_US else self.rtt_max_ns / 1e3
        return self.rtt_max_ns / 1e3  # pragma: no cover - the bins hold every round trip

    def to_dict(self) -> dict[str, Any]:
        mean = self.rtt_sum_ns / self.rtt_count / 1e3 if self.rtt_count else None
        return {
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "bad_frames": dict(self.bad_frames),
            "late_frames": self.late_frames,
            "missing_frames": self.missing_frames,
            "lost_frames": self.lost_frames,
            "superseded_frames": self.superseded_frames,
            "duplicated_frames": self.duplicated_frames,
            "stale_frames": self.stale_frames,
            "link_lost_frames": self.link_lost_frames,
            "rtt_us": {"mean": mean,
                       "p50": self.rtt_percentile_us(0.5),
                       "p99": self.rtt_percentile_us(0.99),
                       "max": self.rtt_max_ns / 1e3 if self.rtt_count else None,
                       "n": self.rtt_count},
        }
