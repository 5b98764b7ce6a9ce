"""What every wire transport shares: the handshake, arming and the session, sequence and
timestamp unwrapping, the position zero and volts to wire units (both through
`link.codec`), and the link statistics. A backend (serial, CAN) only moves messages: it
overrides `_link_open`, `_link_close`, `_link_send` and `_link_poll` (python-can's `BusABC`
is the model: a few underscored hooks under a public interface that owns the state).

No threads: every wait is a bounded poll inside `open`, `arm`, `read` or `write`, so the
control process keeps its one Python thread (the loop's).

Connect (`open`): GetVersion (SPEC §5, host: 20 ms per try, 3 tries); a major mismatch
either way is a `TransportOpenError` naming both versions, and so is a rig that answers in
protocol 1.x framing. The rig's state and faults come with the reply. Arm: SetWatchdog while
the rig is IDLE (the host's `traits.watchdog_s` is then what the rig enforces), Arm with this
host's tag, and the session of the reply for every command after it; a rig armed by another host
refuses (REFUSED, state ARMED: one line). Then the phase: the loop starts its absolute
deadlines one period after `arm` returns, so `arm` returns when those deadlines fall just
before the rig's frames arrive (16 armed frames answered with disabled commands, their
arrival phase measured): each read is waiting when its frame lands, and the round trip holds
no wait for the host's wake-up. Rig and host both run on absolute deadlines of one period, so
the phase holds (on one machine exactly; a rig's crystal drifts it by its ppm). Close:
Disarm, only if this host holds a session (a host that did not arm never disarms another's
run).

Read: the newest SensorFrame received by the deadline; what is already queued is taken at
once (unless it arrived more than half a period before the wake-up: then the next frame is
due before the deadline and is waited for), otherwise the wait is bounded by the deadline.
A frame's arrival is the earlier of when it was read and when the rig's timestamp and the
link's best latency say it landed. Rig time 0 is the first sample read (as the virtual
transport's). Seq and timestamp are unwrapped against
the host's receive times and the rig's timestamps (`FrameClock`: any gap, and a burst after a
host stall, resolves to the right frame count); a frame
not newer than the newest one is stale (dropped, counted), the older of two frames queued
for one read is superseded (counted), a frame that came more than half a period later than
the rig's timestamp and the link's best latency predict is late (counted, still used).
Refusals by the codec are counted by reason (repeats also as duplicated). The rig's latest
fault bits (Status page 0, every ControlReply) go with each sample; a new boot epoch (Status
page 4: the rig restarted) ends the run as a lost link (`ImplausibleLinkError`, exit 4), and
so does a frame that breaks a plausibility rule (`transport.plausibility`: the rig's clock
against the host's, a position step beyond the envelope's speed).

What the host checks at arm (docs/rig.md): SetWatchdog answered OK with the value asked for;
the Status round sent after its reply and the one sent after the Arm reply (the protocol
has no Status request; a round comes every 100 ms): page 3's watchdog in force is the one
asked for, page 5's overvoltage limit admits `arm`'s max_command_v (none configured: a warning
`arm` returns), and the rig's frame period (its timestamps) is the host's. Any failure after
the Arm was sent (no reply, a garbled one, a check after it) is followed by Disarm at once,
unless the rig was armed by another host before the Arm went out (`_disarm_failed_arm`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import time
from abc import abstractmethod
from collections import Counter
from dataclasses import dataclass
from typing import Any

from firmware_protocol import OVERVOLTAGE_NONE, STATUS_PERIOD_MS
from maglev_hil import rig_faults
from maglev_hil.argtypes import bounded_int
from maglev_hil.link.codec import (
    BEYOND_M,
    VOLTAGE_STEP_V,
    WATCHDOG_MAX_MS,
    WATCHDOG_MIN_MS,
    ArmRefusedError,
    ControlReply,
    HostCodec,
    Message,
    MsgType,
    Opcode,
    ProtocolError,
    ProtocolVersionError,
    Reason,
    Result,
    SensorFrame,
    StatusSession,
    StatusSummary,
    version_line,
    volts_on_wire,
)
from maglev_hil.link.status import STATE_ARMED as _ARMED
from maglev_hil.link.status import STATE_FAULTED as _FAULTED
from maglev_hil.link.status import STATE_IDLE as _IDLE
from maglev_hil.link.status import bits_of_state
from maglev_hil.link.watchdog import watchdog_ms_for
from maglev_hil.transport.base import (
    DriveCommand,
    LinkTraits,
    RigInfo,
    SensorSample,
    Transport,
    TransportError,
    TransportOpenError,
    rig_summary,
)
from maglev_hil.transport.factory import LinkContext, option
from maglev_hil.transport.plausibility import Bounds, FrameChecks, period_error
from maglev_hil.transport.receiver import ImplausibleLinkError, Receiver

__all__ = ["ImplausibleLinkError", "WireTransport", "driver_bounds"]

#: SPEC §5, host: a Control request is retried after 20 ms without a reply, 3 tries in all.
CONTROL_TIMEOUT_S = 0.020
CONTROL_TRIES = 3
#: How long arm waits for the first SensorFrame that reports ARMED after the Arm reply, and
#: (at least; the watchdog asked for if longer) between the frames after it.
ARMED_FRAME_WAIT_S = 0.050
#: Frames whose arrival times place the loop's deadlines, and the margin after them.
PHASE_FRAMES = 16
PHASE_MARGIN_NS = 20_000
#: How long arm waits for a Status round received after SetWatchdog's or Arm's reply (a rig
#: sends one every STATUS_PERIOD_MS; ten periods leave room for a stalled emulated rig).
PAGES_WAIT_S = 10 * STATUS_PERIOD_MS * 1e-3
#: The Status pages arm reads: 3 (the watchdog in force), 5 (limits).
_WATCHDOG_PAGE, _LIMITS_PAGE = 3, 5
_SENSOR, _REPLY, _STATUS = (int(MsgType.SENSOR_FRAME), int(MsgType.CONTROL_REPLY),
                            int(MsgType.STATUS))


@dataclass(frozen=True)
class WireOptions:
    """The options every wire backend shares (the rest of `WireTransport`'s arguments)."""

    watchdog_ms: int | None = option("--watchdog-ms")
    reply_timeout_ms: int | None = option("--reply-timeout-ms")


def add_wire_args(parser: argparse.ArgumentParser) -> None:
    """Declare `WireOptions` once, in their own group: the second wire backend to ask finds
    them declared (moteus's tolerance of a shared option) and its empty group is not shown."""
    group = parser.add_argument_group("--transport can, serial")
    try:
        group.add_argument("--watchdog-ms", metavar="MS", default=argparse.SUPPRESS,
                           type=bounded_int(WATCHDOG_MIN_MS, WATCHDOG_MAX_MS),
                           help="the watchdog the host asks the rig for before arming "
                                "(SetWatchdog; default: 5 ms, or two periods if longer); the "
                                "safety config's sensor timeout must fit inside it. The host "
                                "arms only if the rig answers OK and its Status pages (after "
                                "SetWatchdog and after Arm) show this watchdog in force and an "
                                "overvoltage limit at or above the safety limits (docs/rig.md)")
    except argparse.ArgumentError:
        return
    group.add_argument("--reply-timeout-ms", metavar="MS", default=argparse.SUPPRESS,
                       type=bounded_int(1, 1000),
                       help="how long the host waits for each reply to a control request "
                            "(GetVersion, SetWatchdog, Arm: 3 tries each; default: "
                            f"{CONTROL_TIMEOUT_S * 1e3:g} ms, SPEC §5). Longer for a rig "
                            "that answers late: an emulated one on a loaded machine "
                            "(QEMU, docs/firmware.md)")


def real_time_only(name: str, context: LinkContext) -> None:
    """A real rig's faults are injected at the rig, not by the host: ValueError (exit 2)."""
    if context.inject:
        raise ValueError(f"--inject {context.inject[0]}: a {name} rig's faults are injected "
                         "at the rig (maglev-hil rig --inject ...), not by the host")


def driver_bounds(plant: Any) -> tuple[float, float] | None:
    """The rig driver's voltage bounds as the host knows them: the plant config's input
    bounds (`input.u_min`, `u_max`; the rig clamps an enabled command to its own), or None
    without a plant config."""
    if plant is None:
        return None
    return plant.params.u_min, plant.params.u_max


class _ArmedByAnother(TransportError):
    """Arm refused because another host's session runs (no Disarm follows: it is theirs)."""


class WireTransport(Transport):
    """A rig behind a byte stream or a CAN bus (the backend moves the messages).

    period_s: the rig's frame period (the loop's); codec: the host's protocol side (a test
    may pass one that announces another version)."""

    name = "wire"
    #: Where the link goes, for messages ("serial /dev/pts/3", "can slcan:/dev/pts/4 node 1")
    where = "wire"

    def __init__(self, period_s: float = 1e-3, codec: HostCodec | None = None,
                 watchdog_ms: int | None = None,
                 command_limits_v: tuple[float, float] | None = None,
                 plant: Any = None, reply_timeout_ms: int | None = None) -> None:
        super().__init__()
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.period_s = period_s
        self.period_ns = round(period_s * 1e9)
        self.codec = codec if codec is not None else HostCodec()
        self.watchdog_ms = watchdog_ms_for(period_s) if watchdog_ms is None else watchdog_ms
        #: each control request's wait for its reply (SPEC §5: 20 ms), per try
        self.reply_timeout_s = (CONTROL_TIMEOUT_S if reply_timeout_ms is None
                                else reply_timeout_ms * 1e-3)
        #: the rig driver's bounds, as the host knows them
        self.command_limits_v = command_limits_v
        self.rig_version: tuple[int, int] | None = None
        self.rig_state = _IDLE
        self.rig_faults = 0
        self.rig_status: dict[str, Any] = {}  # the latest Status pages' fields
        self.run_watchdog_ms: int | None = None  # what SetWatchdog's reply put in force
        self.status_pages = 0
        #: the link's one receiver: unwrapping, latency, checks, counts, the reused sample
        self.rx = Receiver(period_s, FrameChecks(period_s, Bounds.of_plant(plant), BEYOND_M),
                           self.stats)
        self._decoder: Any = None
        self._reset_link()

    def _reset_link(self) -> None:
        self.rx.reset()
        self._replies: list[ControlReply] = []
        self._awaiting = False  # a Control request waits for its reply
        self._seen_errors: Counter[Reason] = Counter()
        self._seen_last: Any = None  # the decoder's last refusal counted
        self._boot_epoch: int | None = None
        self._page_n = [0] * 16  # Status pages received, by page (freshness marks)

    # -- backend hooks ---------------------------------------------------------------------
    @abstractmethod
    def _link_open(self) -> None:
        """Open the port or bus; TransportOpenError (one line) on failure."""

    @abstractmethod
    def _link_close(self) -> None:
        """Release it (idempotent, never raises)."""

    @abstractmethod
    def _link_send(self, msg: Message) -> None:
        """Encode `msg` (with `self.codec.session`) and send it; LinkLostError if the link
        is gone."""

    @abstractmethod
    def _link_poll(self, timeout_s: float) -> int:
        """Decode what arrives within timeout_s (0: what is there now; returns as soon as
        something came), each message handed to `_dispatch` (or a SensorFrame's fields
        straight to `_on_sensor`); the number of messages. Refusals counted in
        `self._decoder.errors` (and `last_error`); LinkLostError if the link is gone."""

    def _link_command(self, answers_seq: int, upper_v: float, lower_v: float,
                      enable: bool) -> None:
        """Send the next CoilCommand (a backend may encode it in place)."""
        self._link_send(self.codec.coil_command(answers_seq, upper_v, lower_v, enable))

    @abstractmethod
    def _new_decoder(self) -> Any:
        """A fresh decoder of this mapping (codec.SerialFraming / CanFraming)."""

    def _no_reply_hint(self) -> str | None:
        """Why a rig may not have answered, where the backend can tell (a 1.x rig)."""
        return None

    # -- Transport hooks -------------------------------------------------------------------
    def _open(self) -> RigInfo:
        self._reset_link()
        self._decoder = self._new_decoder()
        self._link_open()
        try:
            return self._handshake()
        except BaseException:
            self._link_close()
            raise

    def _handshake(self) -> RigInfo:
        codec = self.codec
        reply = self._request(codec.version_request())
        if reply is None:
            hint = self._no_reply_hint()
            raise TransportOpenError(f"{self.where}: " + (hint or (
                f"no reply to GetVersion in {CONTROL_TRIES} tries of "
                f"{self.reply_timeout_s * 1e3:g} ms (is the rig running, on this port or "
                "channel, at this baud rate or bitrate?)")))
        try:
            self.rig_version = codec.check_version(reply)
        except ProtocolVersionError as exc:
            raise TransportOpenError(f"{self.where}: {exc}") from None
        except ProtocolError as exc:
            raise TransportOpenError(f"{self.where}: handshake failed: {exc}") from None
        state_bits = bits_of_state(reply.state)
        return RigInfo(self.rig_version[0],
                       f"{self.where}, protocol {version_line(*self.rig_version)}",
                       state_bits, reply.faults)

    def _arm(self, timeout_s: float) -> None:
        codec = self.codec
        self._drain()  # what queued since open (the pre-flight check): not a reply's delay
        if self.rig_state == _IDLE:
            self._set_watchdog()
        # armed before this host's Arm went out (it has no session: another host's): a rig
        # refuses Arm while armed by another, so a failed Arm then is no session of ours
        theirs = self.rig_state == _ARMED and not codec.session
        reply = self._request(codec.arm_request())
        mark = list(self._page_n)  # pages received from here on were sent after the Arm
        try:
            if reply is None:
                raise TransportError(f"{self.where}: no reply to Arm")
            try:
                codec.accept_arm(reply)
            except ArmRefusedError:
                if reply.state == _ARMED:  # another host's session: not ours to end
                    raise _ArmedByAnother(f"{self.where}: the rig refuses Arm: "
                                          f"{self._refusal(reply)}") from None
                raise TransportError(f"{self.where}: the rig refuses Arm: "
                                     f"{self._refusal(reply)}") from None
            except ProtocolError as exc:
                raise TransportError(f"{self.where}: bad Arm reply: {exc}") from None
            self._await_armed(timeout_s, mark)
        except _ArmedByAnother:
            raise
        except TransportError:
            self._disarm_failed_arm(theirs)
            raise

    def _set_watchdog(self) -> None:
        """SetWatchdog, then a Status round sent after its reply: the watchdog in force must
        be the one asked for (page 3), the rig's overvoltage limit at least the safety
        limits (page 5), the rig's frame period the host's; TransportError (one line) if
        not. Nothing is armed yet."""
        asked = self.watchdog_ms
        wd = self._request(self.codec.control(Opcode.SET_WATCHDOG, asked))
        if wd is None:
            raise TransportError(f"{self.where}: no reply to SetWatchdog({asked} ms) in "
                                 f"{CONTROL_TRIES} tries of {self.reply_timeout_s * 1e3:g} ms: the "
                                 "watchdog in force is unknown; not arming")
        if wd.result != Result.OK:
            name = Result(wd.result).name if wd.result in set(Result) else str(wd.result)
            raise TransportError(f"{self.where}: the rig answers SetWatchdog({asked} ms) with "
                                 f"{name} (its watchdog in force: {wd.value} ms); not arming")
        if wd.value != asked:
            raise TransportError(f"{self.where}: the rig keeps a {wd.value} ms watchdog, "
                                 f"not the {asked} ms asked for; not arming")
        self.run_watchdog_ms = wd.value  # the session's (the rig's default after)
        mark = list(self._page_n)
        receiver = self.rx
        collected: list[tuple[int, int]] = []
        receiver.collected = collected
        try:
            end = time.monotonic_ns() + int(PAGES_WAIT_S * 1e9)
            while not (self._fresh_pages(mark, (_WATCHDOG_PAGE, _LIMITS_PAGE))
                       and len(collected) >= PHASE_FRAMES):
                self._next_frame(end, self._no_pages(mark, "SetWatchdog"))
            frames = collected
        finally:
            receiver.collected = None
        self._check_promises("after SetWatchdog")
        if (why := period_error(frames, self.period_s)) is not None:
            raise TransportError(f"{self.where}: {why}; not arming")

    def _fresh_pages(self, mark: list[int], pages: tuple[int, ...]) -> bool:
        """Whether each of `pages` came again since `mark` (a copy of `_page_n`)."""
        n = self._page_n
        return all(n[p] > mark[p] for p in pages)

    def _no_pages(self, mark: list[int], after: str) -> str:
        missing = [str(p) for p in (_WATCHDOG_PAGE, _LIMITS_PAGE) if self._page_n[p] <= mark[p]]
        if not missing:
            return f"fewer than {PHASE_FRAMES} frames within {PAGES_WAIT_S:g} s of {after}"
        return (f"no Status page {' or '.join(missing)} within {PAGES_WAIT_S:g} s of {after}'s "
                f"reply (a rig sends them every {STATUS_PERIOD_MS} ms): the watchdog and "
                "limits in force are unknown; not arming")

    def _check_promises(self, when: str) -> None:
        """The watchdog in force (Status page 3) is the one asked for, and the rig's
        overvoltage limit (page 5) admits the safety limits (`max_command_v`): a host allowed
        to send what the rig refuses would fault it mid-run. No limit: a warning."""
        st = self.rig_status
        asked, wd = self.watchdog_ms, st.get("watchdog_ms")
        if wd != asked:
            raise TransportError(f"{self.where}: the rig's watchdog in force is {wd} ms "
                                 f"(Status page 3, {when}), not the {asked} ms asked for "
                                 "(another host's SetWatchdog?); not arming")
        ov = st.get("overvoltage_mv")
        need = self._max_command_v
        if ov == OVERVOLTAGE_NONE:
            line = (f"{self.where}: the rig reports no overvoltage limit (Status page 5): "
                    "nothing on the rig stops a command beyond the host's safety limits")
            if line not in self._warnings:
                self._warnings.append(line)
        elif ov is not None and need is not None and round(need * 1000) > ov:
            raise TransportError(f"{self.where}: the rig's overvoltage limit is {ov / 1000:g} V "
                                 f"(Status page 5, {when}), below the safety limit "
                                 f"{need:g} V the host may command; not arming (narrow "
                                 "voltage.min_v / max_v in the safety config)")

    def _disarm_failed_arm(self, theirs: bool) -> None:
        """After an Arm that failed once sent: Disarm at once (docs/rig.md, "A failed Arm"),
        unless the rig was armed by another host before this host's Arm went out (`theirs`):
        then the Arm cannot have opened a session of this host's, and a Disarm would end
        the other host's run. Otherwise the host cannot tell whether the rig armed for it
        (no reply, a garbled one) and the coils come first: a Disarm is always allowed
        (SPEC §5) and leaves an IDLE or FAULTED rig as it is. No waiting for a Status page
        to name the owner: the rig's watchdog runs from the Arm, and under load the wait
        outlasted it."""
        codec = self.codec
        try:
            if codec.session or not theirs:
                self._request(codec.control(Opcode.DISARM))
        except TransportError:
            pass  # best effort: the rig's watchdog acts
        finally:
            codec.end_session()

    def _await_armed(self, timeout_s: float, mark: list[int]) -> None:
        """After the Arm reply: the first armed frame, then the phase (`_lock_phase`) and
        the checks of a Status round sent after the Arm."""
        wait_s = max(timeout_s, ARMED_FRAME_WAIT_S)
        end = time.monotonic_ns() + int(wait_s * 1e9)
        self.rx.pending = False
        while True:  # the first armed frame
            f = self._next_frame(end, f"the rig answered Arm but sent no armed frame within "
                                      f"{wait_s:g} s")
            if f.armed:
                break
            if f.faulted:
                raise TransportError(f"{self.where}: the rig faulted right after Arm: "
                                     f"{rig_faults.describe(self.rig_faults)}")
        self._lock_phase(f, mark)
        self._start_counting()

    def _next_frame(self, end_ns: int, why: str) -> SensorSample:
        """The next frame received by end_ns (consumed: the receiver's sample, valid until
        the next pump); TransportError(why) if none."""
        while True:
            now = time.monotonic_ns()
            if now >= end_ns:
                raise TransportError(f"{self.where}: {why}")
            self._pump((end_ns - now) * 1e-9)
            f = self.rx.take()
            if f is not None:
                return f

    def _lock_phase(self, first: SensorSample, mark: list[int]) -> None:
        """Return when the loop, starting its deadlines one period from now, wakes just before
        the rig's frames arrive: frames are answered at once with disabled commands (0 V;
        they feed the watchdog) while their arrival times are taken, for PHASE_FRAMES frames
        and until the Status pages 3 and 5 sent after the Arm came (`_check_promises`: a
        third host's SetWatchdog between this host's and its Arm shows here); the rig's
        frame period is checked on them. The deadline goes PHASE_MARGIN_NS before the 10th
        percentile of the arrival phase of the last PHASE_FRAMES. The read then waits (in
        `select`, bounded by half a period) for the frame and answers it the moment it
        lands; a rig that is late by up to half a period still makes its cycle."""
        period = self.period_ns
        command, receiver = self._link_command, self.rx
        command(first.seq, 0.0, 0.0, False)
        rx = [first.rx_ns]
        receiver.collected = []
        pages = (_WATCHDOG_PAGE, _LIMITS_PAGE)
        end = time.monotonic_ns() + int(PAGES_WAIT_S * 1e9)
        # a gap between frames is a silent rig once it is longer than the watchdog asked
        # for (the rig itself tolerates that much: a shared machine's 250 ms), and never
        # before ARMED_FRAME_WAIT_S or three periods
        silence_ns = int(max(3 * self.period_s, ARMED_FRAME_WAIT_S,
                             self.watchdog_ms * 1e-3) * 1e9)
        try:
            while len(rx) < PHASE_FRAMES or not self._fresh_pages(mark, pages):
                if time.monotonic_ns() >= end:
                    raise TransportError(f"{self.where}: {self._no_pages(mark, 'Arm')}")
                f = self._next_frame(time.monotonic_ns() + silence_ns,
                                     "the rig went silent right after Arm")
                command(f.seq, 0.0, 0.0, False)
                if f.faulted:
                    raise TransportError(f"{self.where}: the rig faulted right after Arm: "
                                         f"{rig_faults.describe(self.rig_faults)}")
                if not f.armed:
                    raise TransportError(f"{self.where}: the rig dropped ARMED right after "
                                         f"Arm (status 0x{f.status:x})")
                rx.append(f.rx_ns)
            frames = receiver.collected
        finally:
            receiver.collected = None
        self._check_promises("after Arm")
        if (why := period_error(frames, self.period_s)) is not None:
            raise TransportError(f"{self.where}: {why}; not arming")
        rx = rx[-PHASE_FRAMES:]
        r0 = rx[0]
        phases = sorted((a - r0) - round((a - r0) / period) * period for a in rx)
        target = r0 + phases[(len(phases) - 1) // 10] - PHASE_MARGIN_NS
        now = time.monotonic_ns()
        first_deadline = target + -(-(now + period - target) // period) * period
        while time.monotonic_ns() < first_deadline - period:
            pass  # under a period: the last disabled command keeps the watchdog fed

    @staticmethod
    def _refusal(reply: ControlReply) -> str:
        result = Result(reply.result).name if reply.result in set(Result) else str(reply.result)
        if reply.state == _FAULTED:
            return (f"{result}, the rig is faulted: {rig_faults.describe(reply.faults)}; "
                    f"clear the fault (--clear-fault)")
        if reply.state == _ARMED:
            return f"{result}, the rig is armed by another host"
        if reply.result == Result.NOT_CONNECTED:
            return f"{result} (no successful GetVersion)"
        if reply.result == Result.REFUSED:
            return f"{result} (the rig reports its sensor invalid?)"
        return result

    def _clear_fault(self) -> None:
        reply = self._request(self.codec.control(Opcode.CLEAR_FAULT))
        if reply is None:
            raise TransportError(f"{self.where}: no reply to ClearFault")
        if reply.state != _IDLE:
            raise TransportError(f"{self.where}: the rig is still "
                                 f"{'faulted' if reply.state == _FAULTED else 'armed'} after "
                                 f"ClearFault: {rig_faults.describe(reply.faults)}")

    def _disarm(self) -> None:
        codec = self.codec
        if not codec.session:
            return  # never armed: another host's run is none of this host's business
        with contextlib.suppress(TransportError):  # best effort: the rig's watchdog acts
            self._request(codec.control(Opcode.DISARM), tries=1)
        codec.end_session()

    def _close(self) -> None:
        self._link_close()

    def _start_counting(self) -> None:
        """From here on the run's link counts apply (what queued before it is not late)."""
        self.rx.start_counting()

    def _read_internal(self, deadline_ns: int, now_ns: int) -> SensorSample | None:
        rx = self.rx
        if not rx.running:  # a dry run: no arm; what queued before the first read is
            self._drain()  # drained, not counted, and the counts start here
            rx.pending = False
            rx.start_counting()
        self._pump(0.0)
        clock, pump = time.monotonic_ns, self._pump
        now = now_ns or clock()
        if rx.pending and now - rx.arrival_ns > self.period_ns // 2:
            # received more than half a period before this cycle's wake-up: the rig's next
            # frame is due before the deadline, so this cycle waits for it (and takes the
            # old one only if it does not come). The loop wakes just before the frames
            # arrive; without this it would answer each frame one period late.
            old = rx.frames
            while rx.frames == old:
                rem = deadline_ns - clock()
                if rem <= 0:
                    break
                pump(rem * 1e-9)
        while not rx.pending:
            rem = deadline_ns - clock()
            if rem <= 0:
                break
            pump(rem * 1e-9)
        return rx.deliver()  # rig time 0: the first sample the loop reads

    def _write(self, cmd: DriveCommand) -> None:
        self._link_command(cmd.seq, cmd.upper_v, cmd.lower_v, cmd.enable)

    def _traits(self) -> LinkTraits:
        # a CoilCommand carries the voltage in 1 mV counts (SPEC §1): the codec's own
        # encoding, read back, is what the rig gets
        limits = self.command_limits_v
        return LinkTraits(watchdog_s=self.watchdog_ms * 1e-3,
                          command_resolution_v=VOLTAGE_STEP_V, carried=volts_on_wire,
                          command_limits_v=(-math.inf, math.inf) if limits is None else limits)

    # -- the machinery -----------------------------------------------------------------------
    def _request(self, req: Any, timeout_s: float | None = None,
                 tries: int = CONTROL_TRIES) -> ControlReply | None:
        """Send a Control request and wait for its reply (retried, SPEC §5); None if none."""
        is_reply = self.codec.is_reply_to
        wait_s = self.reply_timeout_s if timeout_s is None else timeout_s
        self._awaiting = True
        try:
            for _ in range(tries):
                self._replies.clear()
                self._link_send(req)
                end = time.monotonic_ns() + int(wait_s * 1e9)
                while True:
                    for r in self._replies:
                        if is_reply(r, req):
                            return r
                    rem = end - time.monotonic_ns()
                    if rem <= 0:
                        break
                    self._pump(rem * 1e-9)
            return None
        finally:
            self._awaiting = False
            self._replies.clear()

    def _drain(self, max_s: float = 0.5) -> None:
        """Dispatch everything queued now (at most max_s of it)."""
        end = time.monotonic_ns() + int(max_s * 1e9)
        while self._pump(0.0) and time.monotonic_ns() < end:
            pass

    def _pump(self, timeout_s: float) -> int:
        """Take what arrives within timeout_s (returns once something came) and dispatch it;
        the number of messages."""
        n = self._link_poll(timeout_s)
        dec = self._decoder
        if dec.last_error is not self._seen_last:  # a refusal since the last pump
            self._seen_last = dec.last_error
            self._count_errors(dec.errors)
        return n

    def _dispatch(self, m: Message, now: int) -> None:
        """One decoded message, received at now."""
        t = m.MSG_TYPE
        if t == _SENSOR:
            self._on_frame(m, now)  # type: ignore[arg-type]
        elif t == _REPLY:
            if self._awaiting:
                self._replies.append(m)  # type: ignore[arg-type]
            self.rig_state, self.rig_faults = m.state, m.faults  # type: ignore[union-attr]
        elif t == _STATUS:
            self._on_status(m)

    def _on_sensor(self, seq8: int, ts: int, upper_pos: int, lower_pos: int, status: int,
                   rx_ns: int) -> None:
        """A SensorFrame's fields (the serial path decodes them without a message)."""
        try:
            self.rx.frame(seq8, ts, upper_pos, lower_pos, status, rx_ns, self.rig_faults)
        except ImplausibleLinkError as exc:
            raise ImplausibleLinkError(f"{self.where}: {exc}") from None

    def _count_errors(self, errors: Counter[Reason]) -> None:
        st, seen = self.stats, self._seen_errors
        for reason, n in errors.items():
            d = n - seen[reason]
            if d > 0:
                key = reason.name.lower()
                st.bad_frames[key] = st.bad_frames.get(key, 0) + d
                if reason is Reason.COUNTER_REPEAT:
                    st.duplicated_frames += d
                seen[reason] = n

    def _on_status(self, page: Message) -> None:
        self.status_pages += 1
        if isinstance(page, StatusSummary):
            self.rig_state, self.rig_faults = page.state, page.faults
        elif isinstance(page, StatusSession):
            if self._boot_epoch is not None and page.boot_epoch != self._boot_epoch:
                # SPEC §5: the rig restarted; its session is gone and the link is lost (no
                # Disarm follows: a session the rig opens now is not this host's)
                self.codec.end_session()
                raise ImplausibleLinkError(
                    f"{self.where}: the rig restarted (boot epoch {self._boot_epoch} -> "
                    f"{page.boot_epoch} in Status page 4): its session is gone, link lost")
            self._boot_epoch = page.boot_epoch
        for name in getattr(page, "__slots__", ()):
            if name != "counter":
                self.rig_status[name] = getattr(page, name)
        self._page_n[getattr(page, "PAGE", 15) & 15] += 1

    def _on_frame(self, frame: SensorFrame, rx_ns: int) -> None:
        self._on_sensor(frame.seq, frame.timestamp_us, frame.upper_pos, frame.lower_pos,
                        frame.status, rx_ns)

    def _rig_report(self) -> dict[str, Any]:
        """The rig as the link reported it: version, state, faults, its Status pages (the
        summary's `rig`, the same keys as the virtual rig's; what the pages did not say is
        None). A real rig's watchdog always acts."""
        st = self.rig_status
        return rig_summary(
            protocol=None if self.rig_version is None else version_line(*self.rig_version),
            state=self.rig_state, faults=self.rig_faults,
            watchdog_ms=(self.run_watchdog_ms if self.run_watchdog_ms is not None
                         else st.get("watchdog_ms")),
            watchdog="enforce", watchdog_trips=st.get("watchdog_trips"),
            missed_commands=st.get("missed_commands"), status=dict(st))
