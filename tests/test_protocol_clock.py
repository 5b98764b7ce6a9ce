"""FrameClock after a host stall: frames queued while the host did not read arrive in a
burst, late by up to the stall, and still unwrap to the rig's seq and time (SPEC §5, "Host").

The rig here is a list of frames, one per period on the rig's clock with a little jitter in
the timestamp; the host receives each at a time of the test's choosing."""

from __future__ import annotations

from math import gcd

import pytest

import firmware_protocol as fp

W = fp.TIMESTAMP_WRAP_US
SEQ0, T0 = 200, 987_654  # the rig's seq and clock (us) at frame 0: both wrap early

#: Periods (us) the host runs: 1 kHz (every packaged controller), 500 Hz, the rig's 10 kHz
#: ceiling (--rate-hz 10000), a config's period_s floor (1e-5 s), and an odd one.
PERIODS = (1000, 2000, 100, 10, 1001)


def stall_bound(period_us: int) -> int:
    """The longest stall (periods) the timestamp resolves: the candidates 256 apart repeat
    after 2**14 / gcd(256 * period, 2**14) of them, less the host clock's half-wrap."""
    return 256 * (W // gcd(256 * period_us, W)) - 128


class Rig:
    """Frame n: seq SEQ0 + n, sampled at T0 + n * period + jitter (us)."""

    def __init__(self, period_us: int, jitter_us: int = 0) -> None:
        self.p, self.j = period_us, jitter_us
        self.jitter: dict[int, int] = {}  # set ones; the others pseudo-random in +-jitter_us
        self.clock = fp.FrameClock(period_us)

    def t(self, n: int) -> int:
        j = self.jitter.get(n, (n * 2_654_435_761 >> 7) % (2 * self.j + 1) - self.j)
        return T0 + n * self.p + j

    def feed(self, n: int, rx_periods: float) -> tuple[int, int] | None:
        """Frame n received at rx_periods (host time, in periods from frame 0's)."""
        return self.clock.feed((SEQ0 + n) & 0xFF, self.t(n) % W, round(rx_periods * self.p * 1000))

    def want(self, n: int) -> tuple[int, int]:
        return SEQ0 + n, self.t(0) % W + self.t(n) - self.t(0)


def run_stall(rig: Rig, stall: int, before: int = 20, after: int = 20) -> list[int]:
    """Frames 0..before on time (0.3 periods late), then none read for `stall` periods:
    the queued frames all at the stall's end, then on time again. Returns the frames whose
    unwrapping was wrong."""
    wrong = []
    for n in range(before + 1):
        if rig.feed(n, n + 0.3) != rig.want(n):
            wrong.append(n)
    end = before + stall
    for n in range(before + 1, end + after):
        if rig.feed(n, max(n, end) + 0.3) != rig.want(n):
            wrong.append(n)
    return wrong


@pytest.mark.parametrize("period_us", PERIODS)
def test_a_burst_after_a_host_stall_unwraps_every_frame_and_loses_none(period_us: int) -> None:
    for stall in (150, 300, 1000, stall_bound(period_us)):
        if stall > stall_bound(period_us):
            continue
        rig = Rig(period_us, jitter_us=min(200, period_us // 4))
        assert run_stall(rig, stall) == [], (period_us, stall)
        assert (rig.clock.lost, rig.clock.stale) == (0, 0), (period_us, stall)


def test_a_stall_of_150_periods_at_1_khz_was_taken_for_256_lost_frames() -> None:
    """The bug: the burst's first frame, seq + 1 but 150 periods late, read as seq + 257."""
    rig = Rig(1000)
    rig.feed(0, 0.0)
    assert rig.feed(1, 150.0) == rig.want(1) and rig.clock.lost == 0
    assert rig.feed(2, 150.0) == rig.want(2) and rig.clock.lost == 0


@pytest.mark.parametrize("period_us", (*PERIODS, 1024))  # 1024: the host clock alone
def test_a_real_gap_of_300_frames_is_counted_lost(period_us: int) -> None:
    rig = Rig(period_us, jitter_us=min(300, period_us // 4))
    assert rig.feed(0, 0.3) == rig.want(0)
    assert rig.feed(301, 301.3) == rig.want(301) and rig.clock.lost == 300
    assert rig.feed(302, 302.3) == rig.want(302) and rig.clock.lost == 300


@pytest.mark.parametrize("period_us", (1000, 2000))
def test_a_real_gap_then_a_stall_counts_the_gap_only(period_us: int) -> None:
    """40 frames lost on the link, then the host stalls 300 periods: the burst's first frame
    is seq + 41 and 341 periods after the last one read."""
    rig = Rig(period_us, jitter_us=300)
    assert rig.feed(0, 0.3) == rig.want(0)
    assert rig.feed(41, 341.0) == rig.want(41) and rig.clock.lost == 40
    for n in range(42, 342):
        assert rig.feed(n, 341.0) == rig.want(n)
    assert (rig.clock.lost, rig.clock.stale) == (40, 0)


def test_a_duplicate_or_reordered_frame_in_a_burst_is_stale() -> None:
    rig = Rig(1000, jitter_us=300)
    assert rig.feed(0, 0.3) == rig.want(0)
    assert rig.feed(1, 200.0) == rig.want(1)
    assert rig.feed(1, 200.0) is None and rig.clock.stale == 1  # a duplicate in the burst
    assert rig.feed(3, 200.0) == rig.want(3) and rig.clock.lost == 1
    assert rig.feed(2, 200.0) is None and rig.clock.stale == 2  # reordered in the burst
    assert (rig.clock.lost, rig.clock.stale) == (1, 2)


@pytest.mark.parametrize("scale", (8, 0))
def test_a_rig_clock_running_wrong_is_never_made_stale(scale: int) -> None:
    """A timestamp 8x fast or frozen matches no candidate, or only the stale one: the host
    clock's d stands, frame by frame, and the plausibility check sees the rig's clock."""
    c = fp.FrameClock(1000)
    for n in range(600):
        got = c.feed(n & 0xFF, n * 1000 * scale % W, n * 1_000_000)
        assert got is not None and got[0] == n, (n, got)
    assert (c.lost, c.stale) == (0, 0)


@pytest.mark.parametrize("jitter_us", (-400, 400))
def test_timestamp_jitter_within_the_bound_keeps_the_stall_resolved(jitter_us: int) -> None:
    """At 1 kHz the candidates' timestamps lie 2,048 us apart: a burst frame sampled 400 us
    early or late (800 us against its predecessor) is still placed right."""
    rig = Rig(1000)
    rig.jitter[0], rig.jitter[1] = -jitter_us, jitter_us
    assert rig.feed(0, 0.3) == rig.want(0)
    assert rig.feed(1, 1000.0) == rig.want(1) and rig.clock.lost == 0


@pytest.mark.parametrize("period_us", (1000, 2000))
def test_the_stall_bound_is_tight(period_us: int) -> None:
    """One period beyond the bound (1,921 at 1 kHz, 897 at 500 Hz) the burst's first frame
    has a twin 256 * 2**14 / gcd(...) periods on with the same seq and timestamp, nearer the
    host clock: it is taken, as the SPEC says."""
    rig = Rig(period_us)
    assert run_stall(rig, stall_bound(period_us) + 1)[:1] == [21]
