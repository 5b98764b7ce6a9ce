"""The rig firmware's state machine (firmware_protocol/SPEC.md §5, "Rig"), protocol 2.0.

The Python twin of ``firmware_protocol/c/mp_rig.c``: both pass the scenario files in
``firmware_protocol/scenarios/`` step for step. States IDLE / ARMED / FAULTED; sessions
(Arm opens one with the rig's next session value and remembers the host's tag: the same
tag re-arming gets the same session, another tag is REFUSED while it runs; Disarm, Estop,
a fault and the watchdog end it); the watchdog, fed only by fresh commands; the
missed-command, stale-command and unsupported-request counts; overvoltage and BAD_STREAM;
latched fault bits.

Pure and deterministic: no clock, no I/O, no volts (the rig model maps the output to the
coils). Time is an explicit input to every event: `t_ns`, the rig's clock in integer
nanoseconds. Time never runs backwards: an event earlier than the latest one seen is taken as
happening at the latest time. The watchdog trips at its exact instant, last feed + timeout,
as soon as any event (or `poll`) brings the machine to or past it, so the outcome of a
sequence of events does not depend on how often the machine is polled.

Watchdog: armed by a successful Arm (which counts as the first feed), fed by every fresh
command while ARMED; when `t >= deadline_ns` the machine enters FAULTED with WATCHDOG latched
at `trip_ns = deadline_ns` and counts a trip. A command arriving exactly at the deadline is
too late. A command is fresh when its answers_seq is at most MAX_COMMAND_AGE frames behind
the newest frame sent (`frame`); a stale one is counted, not obeyed, and feeds nothing. The
timeout (2..250 ms) is set by SetWatchdog only in IDLE, holds for the next session, and
returns to the rig's default (`watchdog_ms` at construction) when that session ends.

Observing instead of acting (`watchdog_acts=False`, the in-process virtual rig's default on a
host that cannot promise the firmware's timing): the deadline is kept as above, but when it
passes the machine stays ARMED with the output held; the silence is measured when it ends (the
next fresh command, or the session's end) and counted as a host stall: `stalls`, the longest
one, and the first STALL_LOG_MAX of them as (last feed, silence) pairs. `watchdog_trips` stays 0.

Missed commands: `tick(t)` ends one rig cycle (the firmware's 1 ms timer); a tick that finds
the machine ARMED (after the watchdog is brought up to t) with no fresh command since the
previous tick counts one. Counters are unbounded ints (the Status pages send them mod 2**16).
"""

from __future__ import annotations

from firmware_protocol import (
    BAD_STREAM_FRAMES,
    FAULT_MASK,
    MAX_COMMAND_AGE,
    PROTOCOL_VERSION_MAJOR,
    PROTOCOL_VERSION_MINOR,
    WATCHDOG_DEFAULT_MS,
    WATCHDOG_MAX_MS,
    WATCHDOG_MIN_MS,
    Fault,
    Opcode,
    Result,
    RigState,
    first_session,
    next_session,
)

#: A deadline that never comes (int64-safe).
NEVER = 1 << 62
#: GetVersion's reply value: this rig's protocol version, major << 8 | minor.
RIG_VERSION = PROTOCOL_VERSION_MAJOR << 8 | PROTOCOL_VERSION_MINOR
#: The Arm tag the in-process rig model uses for its one local host.
LOCAL_TAG = 1
#: Observed host stalls kept one by one (the rest are only counted).
STALL_LOG_MAX = 10

_IDLE, _ARMED, _FAULTED = RigState.IDLE, RigState.ARMED, RigState.FAULTED
_OK, _REFUSED = Result.OK, Result.REFUSED
_WATCHDOG = int(Fault.WATCHDOG)
_MS = 1_000_000
_OPS = frozenset(int(o) for o in Opcode)


class RigStateMachine:
    """SPEC §5's rig state machine; every event takes the rig time `t_ns` (int ns).

    node_id: the rig's CAN node (the sessions it may open depend on it); boot_epoch: this
    boot's epoch (Status page 4; sets the first session); overvoltage_mv: the limit beyond
    which an enabled command latches OVERVOLTAGE (None: no check).

    Results (checked in this order):
      arm(tag):    tag outside 1..65535 -> BAD_ARGUMENT; FAULTED -> REFUSED; not connected
                   -> NOT_CONNECTED; ARMED -> OK if tag is the session's owner (same session,
                   the watchdog is not fed), else REFUSED; sensor invalid -> REFUSED;
                   IDLE -> ARMED with a new session.
      disarm:      ARMED -> IDLE; IDLE -> OK; FAULTED -> OK, stays FAULTED.
      estop:       any state -> FAULTED with ESTOP latched, OK.
      clear_fault: FAULTED -> IDLE with the fault bits cleared; elsewhere OK, no change.
      set_watchdog: not IDLE -> REFUSED; outside 2..250 ms -> BAD_ARGUMENT; else OK.
      get_version: host major == ours -> OK and connected; else VERSION_MISMATCH and not
                   connected. Any state; the state does not change.
      other opcodes: UNSUPPORTED (counted), no change.
    """

    __slots__ = ("state", "faults", "connected", "session", "owner_tag", "node_id",
                 "boot_epoch", "overvoltage_mv", "missed_commands", "watchdog_trips",
                 "stale_commands", "unsupported", "bad_run", "trip_ns", "deadline_ns", "t_ns",
                 "newest_seq", "upper_mv", "lower_mv", "default_watchdog_ms", "last_command",
                 "watchdog_acts", "stalls", "longest_stall_ns", "stall_log",
                 "_timeout_ns", "_fed", "_fed_ns", "_overrun", "_seq", "_next_session")

    def __init__(self, watchdog_ms: int = WATCHDOG_DEFAULT_MS, connected: bool = False, *,
                 node_id: int = 1, boot_epoch: int = 0,
                 overvoltage_mv: int | None = None, watchdog_acts: bool = True) -> None:
        if not WATCHDOG_MIN_MS <= watchdog_ms <= WATCHDOG_MAX_MS:
            raise ValueError(f"watchdog_ms must be in {WATCHDOG_MIN_MS}..{WATCHDOG_MAX_MS}, "
                             f"got {watchdog_ms}")
        if overvoltage_mv is not None and not 0 <= overvoltage_mv <= 0x7FFF:
            raise ValueError(f"overvoltage_mv must be in 0..32767 or None, got {overvoltage_mv}")
        self.state = _IDLE
        self.faults = 0  # latched Fault bits
        self.connected = connected  # a GetVersion of our major has been answered OK
        self.session = 0  # the open session, 0: none
        self.owner_tag = 0  # the Arm tag of the session's owner, 0: none
        self.node_id = node_id
        self.boot_epoch = boot_epoch
        self.overvoltage_mv = overvoltage_mv
        self.missed_commands = 0
        self.watchdog_trips = 0
        self.stale_commands = 0
        self.unsupported = 0
        self.bad_run = 0  # refused frames since the last accepted one
        self.trip_ns: int | None = None  # the instant of the latest watchdog trip
        self.deadline_ns = NEVER  # when the watchdog trips unless fed first (ARMED only)
        self.t_ns = 0  # the latest time seen
        self.newest_seq: int | None = None  # the seq of the newest frame sent
        self.upper_mv = 0  # the output in force (0 unless ARMED and the command enabled)
        self.lower_mv = 0
        self.default_watchdog_ms = watchdog_ms
        #: what `command` did last: "ignored", "applied", "stale" or "overvoltage"
        self.last_command = "ignored"
        #: False: the watchdog observes (module docstring) instead of cutting the output
        self.watchdog_acts = watchdog_acts
        self.stalls = 0  # observed silences longer than the timeout
        self.longest_stall_ns = 0
        self.stall_log: list[tuple[int, int]] = []  # (last feed, silence) [ns], the first ones
        self._timeout_ns = int(watchdog_ms) * _MS
        self._fed = False  # a fresh command (or the Arm) since the last tick
        self._fed_ns = 0  # when the watchdog was last fed
        self._overrun = False  # observing: the deadline passed, the silence goes on
        self._seq = 0  # the next frame's seq
        self._next_session = first_session(boot_epoch, node_id)

    @property
    def watchdog_ms(self) -> int:
        """The watchdog timeout in force (SetWatchdog's reply value)."""
        return self._timeout_ns // _MS

    @property
    def armed(self) -> bool:
        return self.state is _ARMED

    # -- time --------------------------------------------------------------------------------
    def poll(self, t_ns: int) -> None:
        """Bring the machine up to t_ns: the watchdog trips at its instant if that has come."""
        if t_ns > self.t_ns:
            self.t_ns = t_ns
        if self.t_ns >= self.deadline_ns:
            self._trip_watchdog()

    def _end_session(self) -> None:
        if self._overrun:
            self._stall_ended(self.t_ns)
        if self.session:  # SetWatchdog's value holds for one session
            self._timeout_ns = self.default_watchdog_ms * _MS
        self.session = 0
        self.owner_tag = 0
        self.deadline_ns = NEVER
        self.upper_mv = self.lower_mv = 0

    def _latch(self, bits: int) -> None:
        self.faults |= bits
        self.state = _FAULTED
        self._end_session()

    def _trip_watchdog(self) -> None:
        if not self.watchdog_acts:  # observing: measured when the silence ends
            self._overrun = True
            self.deadline_ns = NEVER
            return
        self.trip_ns = self.deadline_ns
        self.watchdog_trips += 1
        self._latch(_WATCHDOG)

    def _stall_ended(self, t_ns: int) -> None:
        """Observing: a silence past the deadline ended at t_ns; count it."""
        silence = t_ns - self._fed_ns
        self.stalls += 1
        if silence > self.longest_stall_ns:
            self.longest_stall_ns = silence
        if len(self.stall_log) < STALL_LOG_MAX:
            self.stall_log.append((self._fed_ns, silence))
        self._overrun = False

    def start_acting(self, t_ns: int) -> None:
        """From t_ns on the watchdog acts (a drill of it on a rig that observed until now): a
        silence in progress is counted up to t_ns and the timeout runs again from t_ns."""
        self.poll(t_ns)
        if self._overrun:
            self._stall_ended(self.t_ns)
            if self.state is _ARMED:
                self.deadline_ns = self.t_ns + self._timeout_ns
        self.watchdog_acts = True

    def _feed(self) -> None:
        if self._overrun:
            self._stall_ended(self.t_ns)
        self.deadline_ns = self.t_ns + self._timeout_ns
        self._fed_ns = self.t_ns
        self._fed = True

    def tick(self, t_ns: int) -> None:
        """One rig cycle ended at t_ns: ARMED without a fresh command since the last tick
        counts a missed command."""
        if t_ns > self.t_ns:  # poll, inline: this and `command` run every cycle
            self.t_ns = t_ns
        if self.t_ns >= self.deadline_ns:
            self._trip_watchdog()
        if self.state is _ARMED and not self._fed:
            self.missed_commands += 1
        self._fed = False

    def frame(self, t_ns: int) -> int:
        """A SensorFrame is sent at t_ns: its seq (0..255), now the newest for freshness."""
        self.poll(t_ns)
        seq = self._seq
        self.newest_seq = seq
        self._seq = (seq + 1) & 0xFF
        return seq

    def command(self, t_ns: int, answers_seq: int | None = None, upper_mv: int = 0,
                lower_mv: int = 0, enable: bool = True) -> bool:
        """A CoilCommand passed the receiver at t_ns; True if the rig obeys it (ARMED, fresh,
        within the limit: the watchdog is fed and the output set), False otherwise (IDLE or
        FAULTED: ignored; stale: counted; over the limit: OVERVOLTAGE latched).
        answers_seq None: fresh by definition (an in-process host with no wire)."""
        if t_ns > self.t_ns:
            self.t_ns = t_ns
        if self.t_ns >= self.deadline_ns:
            self._trip_watchdog()
        self.bad_run = 0
        if self.state is not _ARMED:
            self.last_command = "ignored"
            return False
        if not self._fresh(answers_seq):
            self.stale_commands += 1
            self.last_command = "stale"
            return False
        if not self._within_limit(upper_mv, lower_mv, enable):
            self._latch(int(Fault.OVERVOLTAGE))
            self.last_command = "overvoltage"
            return False
        self._feed()
        self.last_command = "applied"
        if enable:
            self.upper_mv, self.lower_mv = upper_mv, lower_mv
        else:
            self.upper_mv = self.lower_mv = 0
        return True

    def _fresh(self, answers_seq: int | None) -> bool:
        newest = self.newest_seq
        return answers_seq is None or (
            newest is not None and (newest - answers_seq) & 0xFF <= MAX_COMMAND_AGE)

    def _within_limit(self, upper_mv: int, lower_mv: int, enable: bool) -> bool:
        lim = self.overvoltage_mv
        return not enable or lim is None or (abs(upper_mv) <= lim and abs(lower_mv) <= lim)

    def would_obey(self, answers_seq: int | None = None, upper_mv: int = 0, lower_mv: int = 0,
                   enable: bool = True) -> bool:
        """Whether `command` with these fields would be obeyed now (no side effect, no time
        step: the caller knows the machine is ARMED at the command's instant)."""
        return (self.state is _ARMED and self._fresh(answers_seq)
                and self._within_limit(upper_mv, lower_mv, enable))

    def refused(self, t_ns: int) -> None:
        """The receiver refused a frame at t_ns: BAD_STREAM_FRAMES in a row while ARMED latch
        BAD_STREAM."""
        self.poll(t_ns)
        self.bad_run += 1
        if self.state is _ARMED and self.bad_run >= BAD_STREAM_FRAMES:
            self._latch(int(Fault.BAD_STREAM))

    def fault(self, bits: int, t_ns: int) -> None:
        """Latch fault bits the firmware detected (sensor invalid, overvoltage, internal...):
        FAULTED from any state, the session ended."""
        if not bits or bits & ~FAULT_MASK:
            raise ValueError(f"fault bits must be a non-empty subset of 0x{FAULT_MASK:02x}, "
                             f"got 0x{bits:x}")
        self.poll(t_ns)
        self._latch(bits)

    # -- Control opcodes ---------------------------------------------------------------------
    def arm(self, t_ns: int, tag: int = LOCAL_TAG, sensor_valid: bool = True) -> Result:
        self.poll(t_ns)
        self.bad_run = 0
        if not 1 <= tag <= 0xFFFF:
            return Result.BAD_ARGUMENT
        if self.state is _FAULTED:
            return _REFUSED
        if not self.connected:
            return Result.NOT_CONNECTED
        if self.state is _ARMED:
            return _OK if tag == self.owner_tag else _REFUSED
        if not sensor_valid:
            return _REFUSED
        self.session = s = self._next_session
        self._next_session = next_session(s, self.node_id)
        self.owner_tag = tag
        self.state = _ARMED
        self._feed()
        return _OK

    def disarm(self, t_ns: int) -> Result:
        self.poll(t_ns)
        self.bad_run = 0
        if self.state is _ARMED:
            self.state = _IDLE
            self._end_session()
        return _OK

    def estop(self, t_ns: int) -> Result:
        self.poll(t_ns)
        self.bad_run = 0
        self._latch(int(Fault.ESTOP))
        return _OK

    def clear_fault(self, t_ns: int) -> Result:
        self.poll(t_ns)
        self.bad_run = 0
        if self.state is _FAULTED:
            self.state = _IDLE
            self.faults = 0
        return _OK

    def set_watchdog(self, ms: int, t_ns: int) -> Result:
        self.poll(t_ns)
        self.bad_run = 0
        if self.state is not _IDLE:
            return _REFUSED
        if not WATCHDOG_MIN_MS <= ms <= WATCHDOG_MAX_MS:
            return Result.BAD_ARGUMENT
        self._timeout_ns = int(ms) * _MS
        return _OK

    def get_version(self, host_version: int, t_ns: int) -> Result:
        """GetVersion with the host's `major << 8 | minor`."""
        self.poll(t_ns)
        self.bad_run = 0
        self.connected = (host_version >> 8) == PROTOCOL_VERSION_MAJOR
        return _OK if self.connected else Result.VERSION_MISMATCH

    def control(self, opcode: int, arg: int, t_ns: int, sensor_valid: bool = True
                ) -> tuple[Result, int]:
        """Execute one Control request: (result, reply value) as a ControlReply carries them
        (Arm: the session, 0 if refused; SetWatchdog: the timeout in force; GetVersion: the
        rig's version). An opcode 2.0 does not define: (UNSUPPORTED, 0), counted."""
        if opcode not in _OPS:
            self.poll(t_ns)
            self.bad_run = 0
            self.unsupported += 1
            return Result.UNSUPPORTED, 0
        op = Opcode(opcode)
        if op is Opcode.ARM:
            r = self.arm(t_ns, arg, sensor_valid)
            return r, self.session if r is _OK else 0
        if op is Opcode.DISARM:
            return self.disarm(t_ns), 0
        if op is Opcode.ESTOP:
            return self.estop(t_ns), 0
        if op is Opcode.CLEAR_FAULT:
            return self.clear_fault(t_ns), 0
        if op is Opcode.SET_WATCHDOG:
            return self.set_watchdog(arg, t_ns), self.watchdog_ms
        return self.get_version(arg, t_ns), RIG_VERSION
