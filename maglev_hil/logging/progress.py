"""The live progress line, drawn by the logging process from the newest record in the ring."""

from __future__ import annotations

import sys
import time

import numpy as np

INTERVAL_S = 0.2  # at most 5 lines a second


class ProgressLine:
    """One line on stderr (rewritten in place on a terminal, appended otherwise)."""

    def __init__(self, duration_s: float, tty: bool) -> None:
        self.duration_s = duration_s
        self.tty = tty
        self.shown = False
        self._next = 0.0
        self._last_cycle = -1
        self._dead = False

    def update(self, row: np.ndarray | None) -> None:
        """Show `row` if the interval has passed and it is new."""
        now = time.monotonic()
        if row is None or self._dead or now < self._next or int(row["cycle"]) == self._last_cycle:
            return
        self._next = now + INTERVAL_S
        self._last_cycle = cycle = int(row["cycle"])
        skipped = int(row["slot"]) - cycle
        y = float(row["y_m"])
        # a cycle without a usable sample (a fault, a missing frame) has no reading to show
        x1 = f"{y * 1e3:+8.4f} mm" if y == y else "     n/a   "
        text = (f"t {float(row['t_s']):6.2f}/{self.duration_s:g} s  cycles {cycle + 1:7d}  "
                f"skipped {skipped}  x1 {x1}  u {float(row['u_cmd_v']):+7.4f} V")
        try:
            sys.stderr.write(("\r" + text) if self.tty else (text + "\n"))
            sys.stderr.flush()
        except (OSError, ValueError):  # stderr closed: stop showing progress
            self._dead = True
            return
        self.shown = True

    def end(self) -> None:
        """End the line on a terminal."""
        if self.shown and self.tty and not self._dead:
            try:
                sys.stderr.write("\n")
                sys.stderr.flush()
            except (OSError, ValueError):
                pass
