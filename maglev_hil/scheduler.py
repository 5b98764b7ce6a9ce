"""The loop's clock: absolute-deadline periodic wake-ups, sleeping until `spin_ns` before each
deadline and spinning the rest (a sleep alone wakes too late on an ordinary kernel). Its own
module, below the loop, so that `realtime.worst_wake_latency` measures the loop's very wait
without importing the loop and its transports.
"""

from __future__ import annotations

import time
from collections.abc import Callable

DEFAULT_SPIN_NS = 200_000


class Scheduler:
    """Absolute-deadline periodic wake-ups with skip-on-overrun.

    `clock` (int ns) and `sleep` (seconds) are injectable so the deadline arithmetic can be
    tested on a fake clock.
    """

    def __init__(self, period_ns: int, spin_ns: int = DEFAULT_SPIN_NS,
                 clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if period_ns <= 0:
            raise ValueError("period_ns must be positive")
        self.period_ns = int(period_ns)
        self.spin_ns = max(0, min(int(spin_ns), self.period_ns))
        self.clock = clock
        self.sleep = sleep
        self.t0 = 0
        self.deadline = 0  # the deadline of the next cycle
        self.deadline_misses = 0
        self.skipped_cycles = 0
        self._late = False  # the last wake-up was a miss already (its overrun is the same)

    def start(self, t0_ns: int | None = None) -> None:
        """The first deadline: one period from now (or t0_ns)."""
        self.t0 = (self.clock() + self.period_ns) if t0_ns is None else t0_ns
        self.deadline = self.t0

    @property
    def slot(self) -> int:
        """The slot index of the next deadline (cycles run plus cycles skipped)."""
        return (self.deadline - self.t0) // self.period_ns

    def wait(self, end_slot: int | None = None) -> tuple[int, int, int]:
        """Wait for the next deadline; returns (wake_ns, deadline_ns, skipped).

        If the next deadline has already passed (the last cycle overran), the passed slots
        are skipped: the wait is for the first deadline still in the future. With
        `end_slot` (the run's slot count), skips stop at the end: when the first future
        deadline is at or past end_slot, the skip count is capped there, nothing is slept,
        and the deadline returned (and `slot` afterwards) is end_slot's: the run is over, and
        cycles run + cycles skipped == end_slot.
        """
        t, clock = self.period_ns, self.clock
        d = self.deadline
        now = clock()
        skipped = 0
        if now > d:
            skipped = -(-(now - d) // t)  # ceil
            if not self._late:
                self.deadline_misses += 1
            if end_slot is not None:
                end = self.t0 + end_slot * t
                if d + skipped * t >= end:  # the overrun ran into the end of the run
                    skipped = max(0, (end - d) // t)
                    self.skipped_cycles += skipped
                    self.deadline = end
                    self._late = False
                    return now, end, skipped
            d += skipped * t
            self.skipped_cycles += skipped
        remaining = d - now
        if remaining > self.spin_ns:
            self.sleep((remaining - self.spin_ns) * 1e-9)
        now = clock()
        while now < d:
            now = clock()
        self._late = now - d > t
        if self._late:  # woke more than a period late: a miss, whatever follows
            self.deadline_misses += 1
        self.deadline = d + t
        return now, d, skipped
