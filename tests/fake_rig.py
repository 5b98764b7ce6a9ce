"""A rig that lies, for the tests of what the host checks (tests/test_rig_checks.py).

Built on `firmware_protocol` alone (nothing of maglev_hil), so the host's checks are tested
against the protocol, not against the project's own rig model. It speaks over a real pty
pair: the serial mapping, or an slcan adapter (the Lawicel lines python-can's slcan
interface speaks) carrying the CAN mapping of node 1. It runs in a thread of the test
process: frames on absolute 1 ms deadlines (a tick it was too late for is a lost frame:
seq and timestamp follow the time, as on a rig that never stalls), Status pages 0..5 every
100 ms, GetVersion / SetWatchdog / Arm / Disarm / ClearFault, sessions, a watchdog fed by
fresh commands, and the misbehaviours of `Script`. It records every Control it got, the
last CoilCommand it obeyed, and whether a Disarm or its watchdog ended the session (`Seen`)."""

from __future__ import annotations

import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass, field

import firmware_protocol as fp
from firmware_protocol import (
    CanDecoder,
    CoilCommand,
    Control,
    ControlReply,
    Fault,
    Opcode,
    Result,
    RigState,
    SensorFrame,
    SensorStatus,
    StatusFrameErrors,
    StatusLimits,
    StatusSequenceErrors,
    StatusSession,
    StatusSummary,
    StatusVersion,
    StreamDecoder,
)

NODE = 1
#: The Arm tag of the other host whose session `Script.armed_by_another` runs.
OTHER_TAG = 0x5A5A
#: `maglev-hil rig`'s default --rt-priority, the fake rig's (`_keep_time_as_a_rig_does`)
RIG_PRIORITY = 70


@dataclass
class Script:
    """What the rig does wrong. Mid-run misbehaviours start `after_arm_ms` after the Arm."""

    period_us: int = 1000  # the rig's own frame period
    setwatchdog: str = "ok"  # ok | BAD_ARGUMENT | REFUSED | UNSUPPORTED | silent
    third_party_watchdog_ms: int | None = None  # lands right before the host's Arm
    overvoltage_mv: int = 12_000  # OVERVOLTAGE_NONE: none configured
    arm_reply: str = "ok"  # ok | corrupt (CRC broken) | no-session (OK, value 0) | silent
    armed_by_another: bool = False  # from the start: another host's session (tag OTHER_TAG)
    after_arm_ms: int = 300
    ts_scale: float = 1.0  # 8: timestamps 8x fast; 0: frozen (from after_arm_ms)
    alternate_mm: float = 0.0  # readings alternate +-this every frame (from after_arm_ms)
    reboot: bool = False  # a new boot epoch (from after_arm_ms): IDLE, no session
    watchdog: bool = True  # False: the rig's watchdog never trips (a test of the host's
    # own Disarm, which a loaded machine may send later than 250 ms after the Arm)


@dataclass
class Seen:
    controls: list[str] = field(default_factory=list)
    commands: int = 0  # CoilCommands accepted while armed
    enabled_commands: int = 0
    last_enable: bool | None = None
    last_upper_mv: int | None = None
    armed_ever: bool = False
    disarmed_ms: float | None = None  # a Disarm ended an armed session: ms after its Arm
    watchdog_trips: int = 0


class _Slcan:
    """The adapter's lines: commands answered CR, `t` lines are frames for the bus."""

    def __init__(self) -> None:
        self.buf = b""

    def feed(self, data: bytes) -> tuple[bytes, list[tuple[int, bytes]]]:
        *lines, self.buf = (self.buf + data).split(b"\r")
        reply, frames = b"", []
        for line in lines:
            if line[:1] == b"t" and len(line) >= 5:
                n = line[4] - 0x30
                frames.append((int(line[1:4], 16), bytes.fromhex(line[5:5 + 2 * n].decode())))
            elif line[:1] not in (b"T", b"r", b"R"):
                reply += b"\r"
        return reply, frames

    @staticmethod
    def line(arb: int, data: bytes) -> bytes:
        return b"t%03X%d" % (arb, len(data)) + data.hex().upper().encode() + b"\r"


def _keep_time_as_a_rig_does() -> None:
    """The fake rig's thread takes a rig's real-time set-up where it is permitted: SCHED_FIFO
    at the rig's default priority, pinned to the rig's CPU (both per thread on Linux), as
    `maglev-hil rig` and a firmware's clock do. A loaded machine then cannot starve it of
    its frames (it sleeps in select between them), which made the host see a silent rig
    instead of the lie under test. Not permitted, it runs as an ordinary thread."""
    from maglev_hil.realtime import rig_cpu

    cpu = rig_cpu()
    try:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RIG_PRIORITY))
    except (AttributeError, OSError):
        pass


class FakeRig:
    """The rig on a fresh pty; `path` is the host's --port / --channel."""

    def __init__(self, link: str, script: Script, seed: int = 0) -> None:
        self.link, self.script = link, script
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        os.set_blocking(self.master, False)
        self.seen = Seen()
        self.state = RigState.IDLE
        self.faults = 0
        self.connected = False
        self.default_wd = fp.WATCHDOG_DEFAULT_MS
        self.watchdog_ms = self.default_wd
        self.session = 0
        self.owner = 0
        self.boot_epoch = 7
        self.next_session = 1 + (self.boot_epoch * 97) % 255
        self.newest_seq = 0
        self.fed_ns = 0
        self.armed_ns = 0
        self._status_counter = 0
        self._rng = random.Random(seed)
        self._stream = StreamDecoder(session=0)
        self._can = CanDecoder(NODE, session=0)
        self._slcan = _Slcan()
        if script.armed_by_another:
            self.state, self.owner = RigState.ARMED, OTHER_TAG
            self.session = self.next_session
            self.next_session += 1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._out = bytearray()

    # -- life --------------------------------------------------------------------------------
    def __enter__(self) -> FakeRig:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        os.close(self.master)
        os.close(self._slave)

    # -- sending -----------------------------------------------------------------------------
    def _send(self, msg: fp.Message) -> None:
        if self.link == "serial":
            self._out += fp.encode_serial(msg, 0)
        else:
            arb, data = fp.encode_can(msg, NODE, 0)
            self._out += self._slcan.line(arb, data)

    def _send_corrupt(self, msg: fp.Message) -> None:
        if self.link == "serial":
            raw = bytearray(fp.encode_serial(msg, 0))
            raw[3] ^= 0x01 if raw[3] not in (0x00, 0x01) else 0x06  # never a 0x00 made
            self._out += raw
        else:
            arb, data = fp.encode_can(msg, NODE, 0)
            self._out += self._slcan.line(arb, bytes((data[0] ^ 0x5A,)) + data[1:])

    def _flush(self) -> None:
        """Write what is queued; a full pty (a host that has exited reads nothing) waits,
        until the rig is stopped: then what is left is dropped, as a rig's would be."""
        while self._out and not self._stop.is_set():
            try:
                n = os.write(self.master, self._out)
            except BlockingIOError:
                select.select((), (self.master,), (), 0.01)
                continue
            del self._out[:n]

    def _next_counter(self) -> int:
        c = self._status_counter
        self._status_counter = (c + 1) & 0xF
        return c

    def _status_round(self) -> None:
        n = self._next_counter
        self._send(StatusSummary(n(), int(self.state), self.faults, 0, 0))
        self._send(StatusFrameErrors(n(), 0, 0, 0))
        self._send(StatusSequenceErrors(n(), 0, 0, 0))
        self._send(StatusVersion(n(), 0, 1, 0, fp.PROTOCOL_VERSION_MAJOR,
                                 fp.PROTOCOL_VERSION_MINOR, self.watchdog_ms))
        self._send(StatusSession(n(), self.boot_epoch, self.owner, self.session))
        self._send(StatusLimits(n(), self.script.overvoltage_mv, 0, 0))

    # -- the rig -----------------------------------------------------------------------------
    def _end_session(self) -> None:
        self.session = self.owner = 0
        self.watchdog_ms = self.default_wd
        self._stream.session = self._can.session = 0

    def _reply(self, req: Control, result: int, value: int = 0, corrupt: bool = False) -> None:
        r = ControlReply(req.counter, req.opcode, int(result), int(self.state), self.faults,
                         value & 0xFFFF)
        (self._send_corrupt if corrupt else self._send)(r)

    def _control(self, req: Control, now: int) -> None:
        sc = self.script
        op = req.opcode
        self.seen.controls.append(Opcode(op).name if op in set(Opcode) else str(op))
        if op == Opcode.GET_VERSION:
            self.connected = True
            self._reply(req, Result.OK, fp.PROTOCOL_VERSION_MAJOR << 8
                        | fp.PROTOCOL_VERSION_MINOR)
        elif op == Opcode.SET_WATCHDOG:
            if sc.setwatchdog == "silent":
                return
            if sc.setwatchdog != "ok":
                self._reply(req, Result[sc.setwatchdog], self.watchdog_ms)
                return
            if self.state != RigState.IDLE:
                self._reply(req, Result.REFUSED, self.watchdog_ms)
                return
            self.watchdog_ms = req.arg
            self._reply(req, Result.OK, self.watchdog_ms)
        elif op == Opcode.ARM:
            if sc.third_party_watchdog_ms is not None and self.state == RigState.IDLE:
                self.watchdog_ms = sc.third_party_watchdog_ms  # another host's, just before
            if self.state == RigState.ARMED and req.arg == self.owner:
                value = self.session
            elif self.state != RigState.IDLE or not self.connected:
                if sc.arm_reply != "silent":
                    self._reply(req, Result.REFUSED)
                return
            else:
                self.state, self.owner = RigState.ARMED, req.arg
                self.session = value = self.next_session
                self.next_session = self.next_session % 255 + 1
                self._stream.session = self._can.session = value
                self.fed_ns = self.armed_ns = now
                self.seen.armed_ever = True
            if sc.arm_reply == "silent":
                return
            if sc.arm_reply == "no-session":
                value = 0
            self._reply(req, Result.OK, value, corrupt=sc.arm_reply == "corrupt")
        elif op == Opcode.DISARM:
            if self.state == RigState.ARMED:
                self.state = RigState.IDLE
                self.seen.disarmed_ms = (now - self.armed_ns) / 1e6
                self._end_session()
            self._reply(req, Result.OK)
        elif op == Opcode.CLEAR_FAULT:
            if self.state == RigState.FAULTED:
                self.state, self.faults = RigState.IDLE, 0
            self._reply(req, Result.OK)
        else:
            self._reply(req, Result.UNSUPPORTED)

    def _command(self, cmd: CoilCommand, now: int) -> None:
        if self.state != RigState.ARMED:
            return
        if (self.newest_seq - cmd.answers_seq) & 0xFF > fp.MAX_COMMAND_AGE:
            return  # stale: not obeyed, does not feed the watchdog
        s = self.seen
        s.commands += 1
        s.enabled_commands += bool(cmd.enable)
        s.last_enable, s.last_upper_mv = bool(cmd.enable), cmd.upper_mv
        self.fed_ns = now

    def _receive(self, now: int) -> None:
        while True:
            try:
                data = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return
            if not data:
                return
            if self.link == "serial":
                msgs = self._stream.feed(data, now)
            else:
                reply, frames = self._slcan.feed(data)
                self._out += reply
                got = (self._can.feed(arb, d, now) for arb, d in frames)
                msgs = [m for m in got if m is not None]
            for m in msgs:
                if isinstance(m, Control):
                    self._control(m, now)
                elif isinstance(m, CoilCommand):
                    self._command(m, now)

    def _run(self) -> None:
        _keep_time_as_a_rig_does()
        sc = self.script
        period = sc.period_us * 1000
        t0 = time.monotonic_ns()
        k_done = -1
        ts_base: tuple[int, int] | None = None  # (true us, reported us) when ts_scale began
        rebooted = False
        while not self._stop.is_set():
            now = time.monotonic_ns()
            self._receive(now)
            if (sc.watchdog and self.state == RigState.ARMED
                    and now - self.fed_ns > self.watchdog_ms * 1_000_000):
                self.state, self.faults = RigState.FAULTED, int(Fault.WATCHDOG)
                self.seen.watchdog_trips += 1
                self._end_session()
            k = (now - t0) // period
            if k > k_done:
                k_done = k
                true_us = k * sc.period_us
                late = self.seen.armed_ever and now - self.armed_ns >= sc.after_arm_ms * 1e6
                if late and sc.reboot and not rebooted:
                    rebooted = True
                    self.boot_epoch += 1
                    self.state, self.faults = RigState.IDLE, 0
                    self._end_session()
                    self._status_round()  # a firmware's first round after its boot
                ts = true_us
                if late and sc.ts_scale != 1.0:
                    if ts_base is None:
                        ts_base = (true_us, true_us)
                    ts = ts_base[1] + int((true_us - ts_base[0]) * sc.ts_scale)
                x = self._rng.randint(-2, 2) * fp.POSITION_RESOLUTION_M
                if late and sc.alternate_mm:
                    x = (1 if k % 2 else -1) * sc.alternate_mm * 1e-3
                bits = {RigState.ARMED: SensorStatus.ARMED,
                        RigState.FAULTED: SensorStatus.FAULTED}.get(self.state, 0)
                self.newest_seq = k & 0xFF
                self._send(SensorFrame.from_readings(k & 0xFF, ts % fp.TIMESTAMP_WRAP_US,
                                                     x, 0.0, int(bits)))
                if true_us % 100_000 < sc.period_us:
                    self._status_round()
            self._flush()
            wait = (t0 + (k_done + 1) * period - time.monotonic_ns()) / 1e9
            if wait > 0:
                select.select((self.master,), (), (), wait)
