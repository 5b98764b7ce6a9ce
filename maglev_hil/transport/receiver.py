"""One receiver per link: every SensorFrame a wire transport gets goes through `Receiver`,
which unwraps seq and rig time, keeps the link's best-latency estimate, runs the
plausibility checks, counts (stale, superseded, late, lost: in the transport's one
`LinkStats`), and fills the one `SensorSample` it reuses.

The sample is the receiver's: `read` hands it out and the next frame overwrites it, so a
caller copies what it keeps (the loop copies the scalars; `copy.copy` for a whole sample).
Frames arrive as plain fields (the serial path decodes them straight from its buffer,
`link.serial_rx`), so steady state makes no object per frame.
"""

from __future__ import annotations

from firmware_protocol import FrameClock
from maglev_hil.link.codec import HostCodec
from maglev_hil.link.stats import LinkStats
from maglev_hil.link.status import STATUS_FAULTED, STATUS_UPPER_VALID
from maglev_hil.transport.base import LinkLostError, SensorSample
from maglev_hil.transport.plausibility import FrameChecks

_LATE_WINDOW = 200  # frames per window of the best-latency estimate (two windows kept)
_REBASE_FRAMES = 3  # frames in a row this late: the latency itself changed
_FAR = 1 << 62


class ImplausibleLinkError(LinkLostError):
    """The rig's frames break a plausibility rule (`transport.plausibility`), or it
    restarted (a new boot epoch): the run ends as a lost link, exit status 4."""


class Receiver:
    """The frames of one link (`frame`), for a transport of period_s whose counts go to
    `stats`."""

    def __init__(self, period_s: float, checks: FrameChecks, stats: LinkStats) -> None:
        self.period_ns = round(period_s * 1e9)
        self._half = self.period_ns // 2
        self.period_s = period_s
        self.checks = checks
        self.stats = stats
        self.sample = SensorSample(0, 0, 0.0, 0.0, 0)
        self.reset()

    def reset(self) -> None:
        """Forget the link (a new connection): unwrapping and latency start afresh."""
        self.clock: FrameClock = HostCodec.clock(self.period_s)
        self.pending = False  # the sample holds a frame not yet delivered
        self.frames = 0  # frames put into the sample so far (a newer one: this changed)
        self.arrival_ns = 0  # when the sample's frame landed (estimate)
        self.running = False  # armed (or, in a dry run, reading): the run's counts apply
        self.t_origin_us: int | None = None  # rig time 0: the first sample delivered
        self.collected: list[tuple[int, int]] | None = None  # (seq, rig us) while arming
        self._lost0 = 0
        self._best_offset = _FAR  # min(rx - rig time) over this window and the last
        self._window_best = _FAR
        self._window_n = 0
        self._behind = 0  # frames in a row that landed later than the best latency predicts
        self._behind_rx = 0  # (each received on its own, not in one burst after a host stall)

    def start_counting(self) -> None:
        """From here on the run's counts and checks apply (what queued before is not late)."""
        if not self.running:
            self.running = True
            self._lost0 = self.clock.lost
            self.checks.reset()

    def take(self) -> SensorSample | None:
        """The newest frame not yet delivered (consumed), or None."""
        if not self.pending:
            return None
        self.pending = False
        return self.sample

    def deliver(self) -> SensorSample | None:
        """`take` for the loop: rig time counted from the first sample it reads."""
        if not self.pending:
            return None
        self.pending = False
        s = self.sample
        if self.t_origin_us is None:
            self.t_origin_us = s.rig_time_us
        s.rig_time_us -= self.t_origin_us
        return s

    def frame(self, seq8: int, ts: int, upper_pos: int, lower_pos: int, status: int,
              rx_ns: int, rig_faults: int) -> None:
        """One SensorFrame's fields, received at rx_ns; ImplausibleLinkError (the rule it
        breaks, for the transport to name its link) while running."""
        r = self.clock.feed(seq8, ts, rx_ns)
        st = self.stats
        if r is None:  # not newer than the newest frame: reordered or delayed
            st.stale_frames += 1
            return
        seq, t_us = r
        x1, x1b, status = HostCodec.readings(upper_pos, lower_pos, status)
        # the link's best latency (rx - rig time) over this window of frames and the last
        offset = rx_ns - t_us * 1000
        if offset < self._window_best:
            self._window_best = offset
        self._window_n += 1
        if self._window_n >= _LATE_WINDOW:
            self._best_offset, self._window_best, self._window_n = self._window_best, _FAR, 0
        best = self._best_offset if self._best_offset < self._window_best else self._window_best
        late = offset - best > self._half
        if late:
            if rx_ns - self._behind_rx > self._half:  # not one burst of queued frames
                self._behind += 1
            self._behind_rx = rx_ns
            if self._behind >= _REBASE_FRAMES:
                # the rig's clock moved against the host's (an emulated rig pauses while its
                # process stalls; a link got slower): frames land this late from now on, and
                # an old best would date each one half a period or more before it came
                self._best_offset = self._window_best = best = offset
                self._window_n = 0
        else:
            self._behind = 0
        self.arrival_ns = min(rx_ns, t_us * 1000 + best)  # when it landed
        if self.collected is not None:
            self.collected.append((seq, t_us))
        if self.running:
            why = self.checks.feed(seq, t_us, x1, bool(status & STATUS_UPPER_VALID), rx_ns)
            if why is not None:
                raise ImplausibleLinkError(why)
            st.link_lost_frames = self.clock.lost - self._lost0
            if offset - best > self._half:  # late: behind what the best latency predicts
                st.late_frames += 1
            if self.pending:
                st.superseded_frames += 1
        s = self.sample
        s.seq = seq & 0xFFFF
        s.rig_time_us = t_us
        s.x1_m = x1
        s.x1b_m = x1b
        s.status = status
        s.fault_code = rig_faults if status & STATUS_FAULTED else 0
        s.rx_ns = rx_ns
        self.pending = True
        self.frames += 1
