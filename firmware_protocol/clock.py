"""The host's unwrapping of a rig's SensorFrame seq (mod 256) and timestamp (mod 2**14 us),
after any gap (SPEC §5, "Host").

The rig sends one frame per period on its own clock, so between two frames the seq
advances by the number of periods d and the timestamp by about d periods' time. The host
first takes d nearest its own receive clock (the rule that holds while its receive-time
error stays below 128 periods). A host stall makes that estimate too large, never too small
(frames queue and arrive late, not early), so when the timestamp disagrees with it the host
takes the largest smaller d' = d - 256 j >= 1 whose timestamp advance d' * period matches
the observed one, if one does. Candidates 256 j apart differ in timestamp by a multiple of
s = ``gcd(256 * period_us, 2**14)`` us, so within s/2 at most one matches, and they repeat
after ``2**14 / s`` of them (8 at 1 kHz: a stall up to 2048 - 128 periods is resolved); a
period whose 256 multiples are 0 mod 2**14 (a multiple of 64 us) leaves the host clock
alone. The timestamp never makes a frame stale: a rig clock that runs wrong matches no
candidate, the host clock's d stands, and the plausibility check sees the clock. The
timestamp's wrap is then resolved with the seq (unambiguous while the rig's sampling
jitter stays below half the 16.384 ms wrap).
"""

from __future__ import annotations

from math import gcd

from .messages import TIMESTAMP_WRAP_US


class FrameClock:
    """``feed(seq, timestamp_us, rx_ns)`` -> ``(seq, t_us)`` unwrapped (int, from the first
    frame's values), or None for a frame not newer than the newest one (stale or duplicate:
    drop it). ``lost`` counts frames skipped by the seq, ``stale`` the frames dropped.
    Call :meth:`reset` when the rig's boot epoch changes (a rig restart)."""

    __slots__ = ("period_ns", "period_us", "lost", "stale", "_seq", "_t", "_raw_seq",
                 "_raw_t", "_rx", "_step_us", "_tol_us", "_checks")

    def __init__(self, period_us: int = 1000) -> None:
        if period_us < 1:
            raise ValueError(f"period_us must be >= 1, got {period_us}")
        self.period_us = period_us
        self.period_ns = period_us * 1000
        self.lost = 0
        self.stale = 0
        self._seq: int | None = None
        self._t = self._raw_seq = self._raw_t = self._rx = 0
        w = TIMESTAMP_WRAP_US
        spacing = gcd(256 * period_us, w)  # distinct candidates' timestamps differ by k * this
        self._step_us = 256 * period_us % w  # timestamp advance of 256 periods, mod the wrap
        self._tol_us = spacing // 2  # a residual up to this agrees with the host clock
        self._checks = w // spacing - 1  # smaller candidates with a timestamp of their own

    def reset(self) -> None:
        """Start afresh with the next frame (its values become the new origin)."""
        self._seq = None

    def feed(self, seq: int, timestamp_us: int, rx_ns: int) -> tuple[int, int] | None:
        if self._seq is None:
            self._seq, self._t = seq, timestamp_us
        else:
            w = TIMESTAMP_WRAP_US
            d = (seq - self._raw_seq) & 0xFF
            elapsed = (rx_ns - self._rx) / self.period_ns  # periods, by the host's clock
            d += 256 * round((elapsed - d) / 256)
            dt = (timestamp_us - self._raw_t) % w
            if d > 0 and self._checks:
                r = (dt - d * self.period_us) % w  # observed minus predicted advance
                if self._tol_us < r < w - self._tol_us:  # disagrees: a burst after a stall?
                    d = self._lower(d, r)
            if d <= 0:
                self.stale += 1
                return None
            self.lost += d - 1
            dt += w * round((d * self.period_us - dt) / w)
            self._seq += d
            self._t += dt
        self._raw_seq, self._raw_t, self._rx = seq, timestamp_us, rx_ns
        return self._seq, self._t

    def _lower(self, d: int, r: int) -> int:
        """The largest ``d - 256 j >= 1`` (one of the next ``_checks``) whose predicted
        timestamp advance is within ``_tol_us`` of the observed one, else ``d``: the
        timestamp overrides the host clock only when it names a candidate, and never makes a
        frame stale (a rig clock that runs wrong stays the plausibility check's to see).
        ``r`` is ``d``'s residual (observed minus predicted, mod the wrap). Ints only, no
        allocation: it runs in the cycle, if only after a stall."""
        w = TIMESTAMP_WRAP_US
        n = (d - 1) // 256
        if n > self._checks:
            n = self._checks  # beyond these the candidates' timestamps repeat
        cand = d
        while n:
            n -= 1
            cand -= 256
            r = (r + self._step_us) % w
            if r <= self._tol_us or r >= w - self._tol_us:
                return cand
        return d
