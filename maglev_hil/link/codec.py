"""The one place that knows `firmware_protocol`'s API: both ends of a wire link go through it.

The host's wire transports (`transport.wire`) and the rig process (`rig.endpoint`,
`rig.ports`) never call the codec directly; they build and read messages through this
adapter, so a protocol change lands here and nowhere else.

Contract, in host units (protocol 2.0, firmware_protocol/SPEC.md):
  * positions: signed counts of 2 um with x1 = 0 at code 0 (the rig's commissioned sensor
    zero: docs/rig.md), so the host's x1 is the wire's reading. A reading out of range
    travels saturated with its valid bit clear; the host reads it as `BEYOND_M` (one step
    past what the wire carries, on that side) with the valid bit set, so the supervisor
    reports a sensor-range fault (not an invalid sensor, not a timeout). Any other invalid
    reading stays invalid.
  * voltages: volts on the host, the wire's 1 mV counts on the link; `volts_to_wire` refuses
    what the wire cannot carry (ValueError, never a clamp).
  * sessions: the host tags its Arm (one random tag per host process); the rig's reply
    opens a session, which enters the CRC of every CoilCommand (`encode(msg, session)`);
    decoders take the session whose commands pass.
  * framing: `SerialFraming` (bytes: COBS + CRC-16) and `CanFraming` (classic frames of one
    node) encode a message and make the stateful decoders, which count refusals by reason
    and take each arrival's time (integer ns) for the alive counter's timed reset.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from typing import Any

import firmware_protocol as fp
from firmware_protocol import (
    OVERVOLTAGE_NONE,
    PROTOCOL_VERSION_MAJOR,
    PROTOCOL_VERSION_MINOR,
    WATCHDOG_MAX_MS,
    WATCHDOG_MIN_MS,
    ArmRefusedError,
    CanDecoder,
    CoilCommand,
    Control,
    ControlReply,
    DecodeError,
    FrameClock,
    Message,
    MsgType,
    Opcode,
    ProtocolError,
    ProtocolVersionError,
    Reading,
    Reason,
    Result,
    SensorFrame,
    SensorStatus,
    StatusFrameErrors,
    StatusLimits,
    StatusSequenceErrors,
    StatusSession,
    StatusSummary,
    StatusVersion,
    StreamDecoder,
    V1Detector,
    check_arm_reply,
    check_version_reply,
    decode_position,
    encode_can,
    encode_serial,
    is_reply_to,
    make_arm_request,
    new_host_tag,
    reading_of,
)
from maglev_hil.link.serial_rx import CommandFrame

__all__ = [
    "HOST_RECEIVES", "PROTOCOL_MAJOR", "PROTOCOL_MINOR", "RIG_RECEIVES", "ArmRefusedError",
    "CanFraming", "CoilCommand", "Control", "ControlReply", "DecodeError", "FrameClock",
    "HostCodec", "Message", "MsgType", "Opcode", "ProtocolError", "ProtocolVersionError",
    "Reason", "Result", "RigCodec", "SensorFrame", "SerialFraming", "StatusSession",
    "StatusSummary", "V1Detector", "VOLTAGE_STEP_V", "WATCHDOG_MAX_MS", "WATCHDOG_MIN_MS",
    "position_from_wire", "version_line", "volts_from_wire", "volts_on_wire", "volts_to_wire",
]

PROTOCOL_MAJOR: int = PROTOCOL_VERSION_MAJOR
PROTOCOL_MINOR: int = PROTOCOL_VERSION_MINOR

_MV_MIN, _MV_MAX = CoilCommand.RANGES["upper_mv"]
_UPPER_VALID = int(SensorStatus.UPPER_VALID)
_LOWER_VALID = int(SensorStatus.LOWER_VALID)
_STATE_BITS = int(SensorStatus.ARMED | SensorStatus.FAULTED)
_ABOVE, _BELOW = Reading.ABOVE_RANGE, Reading.BELOW_RANGE
#: What the host reads for a reading out of range: one 2 um step past the wire's extreme
#: code (32.768 mm), a finite lower bound of the truth.
BEYOND_M: float = (fp.POSITION_MAX + 1) * fp.POSITION_RESOLUTION_M

#: Message types each side receives (a frame of another type is someone else's traffic).
HOST_RECEIVES = frozenset((MsgType.SENSOR_FRAME, MsgType.CONTROL_REPLY, MsgType.STATUS))
RIG_RECEIVES = frozenset((MsgType.CONTROL, MsgType.COIL_COMMAND))


def version_line(major: int, minor: int | None) -> str:
    return f"{major}.{'x' if minor is None else minor}"


def position_from_wire(code: int) -> float:
    """x1 [m] of a position code (the rig's zero at code 0)."""
    return decode_position(code)


#: The coil voltage's step on the wire (SPEC §1: int16 counts of 1 mV).
VOLTAGE_STEP_V: float = fp.VOLTAGE_RESOLUTION_V


def volts_to_wire(v: float) -> int:
    """1 mV counts of v [V] (to the nearest, ties to even); ValueError for NaN or a voltage
    the wire cannot carry."""
    mv = round(v * 1000.0) if v == v and -1e6 < v < 1e6 else None
    if mv is None or not _MV_MIN <= mv <= _MV_MAX:
        raise ValueError(f"coil voltage {v!r} V is not in the wire's range "
                         f"[{_MV_MIN / 1000:g}, {_MV_MAX / 1000:g}] V")
    return mv


def volts_from_wire(mv: int) -> float:
    """The voltage [V] of 1 mV counts: what the rig reads from a CoilCommand."""
    return mv * VOLTAGE_STEP_V


def volts_on_wire(v: float) -> float:
    """v [V] as a CoilCommand carries it to the rig: encoded (`volts_to_wire`) and read back
    (`volts_from_wire`); ValueError where `volts_to_wire` refuses."""
    return volts_from_wire(volts_to_wire(v))


class HostCodec:
    """The host's side of one link: request tags, its Arm tag, the session, the command
    counter, sample decoding.

    major/minor: the version this host announces (a test may pretend to be another host);
    tag: its Arm tag (default: random, one per host)."""

    def __init__(self, major: int = PROTOCOL_MAJOR, minor: int = PROTOCOL_MINOR,
                 tag: int | None = None) -> None:
        self.major, self.minor = major, minor
        self.tag = new_host_tag() if tag is None else tag
        self.session = 0  # the session Arm opened (enters every CoilCommand's CRC)
        self._req = 0
        self._counter = 0

    def control(self, opcode: int, arg: int = 0) -> Control:
        """A Control request with a fresh request tag."""
        self._req = (self._req + 1) & 0xF
        return Control(self._req, opcode, arg)

    def version_request(self) -> Control:
        return self.control(Opcode.GET_VERSION, self.major << 8 | self.minor)

    def arm_request(self) -> Control:
        self._req = (self._req + 1) & 0xF
        return make_arm_request(self._req, self.tag)

    is_reply_to = staticmethod(is_reply_to)

    def check_version(self, reply: ControlReply) -> tuple[int, int]:
        """The rig's (major, minor); ProtocolVersionError (one line) on a major mismatch,
        ProtocolError on another refusal."""
        if (self.major, self.minor) == (PROTOCOL_MAJOR, PROTOCOL_MINOR):
            return check_version_reply(reply)
        remote = (reply.value >> 8, reply.value & 0xFF)
        if remote[0] != self.major or reply.result == Result.VERSION_MISMATCH:
            raise ProtocolVersionError((self.major, self.minor), remote)
        return remote

    def accept_arm(self, reply: ControlReply) -> int:
        """The session an Arm reply opened (ArmRefusedError if it refused); kept for the
        commands that follow."""
        self.session = check_arm_reply(reply)
        return self.session

    def end_session(self) -> None:
        self.session = 0

    def coil_command(self, answers_seq: int, upper_v: float, lower_v: float,
                     enable: bool) -> CoilCommand:
        """The next CoilCommand (alive counter advanced); ValueError for a voltage the wire
        cannot carry. Encode it with `session`."""
        c = self._counter = (self._counter + 1) & 0xF
        if not enable:
            return CoilCommand(c, answers_seq & 0xFF, 0, 0, False)
        return CoilCommand(c, answers_seq & 0xFF, volts_to_wire(upper_v),
                           volts_to_wire(lower_v), True)

    def coil_frame(self, out: CommandFrame, answers_seq: int, upper_v: float, lower_v: float,
                   enable: bool) -> bytearray:
        """The next CoilCommand's serial frame encoded into `out` (what `coil_command` and
        `SerialFraming.encode` with the session make, without a message or new bytes)."""
        c = self._counter = (self._counter + 1) & 0xF
        if not enable:
            return out.encode(c, answers_seq & 0xFF, 0, 0, self.session)
        return out.encode(c | 0x10, answers_seq & 0xFF, volts_to_wire(upper_v),
                          volts_to_wire(lower_v), self.session)

    @staticmethod
    def readings(upper_pos: int, lower_pos: int, status: int) -> tuple[float, float, int]:
        """(x1 [m], lower x1 [m], status bits) of a frame's fields; an upper reading out of
        range becomes +-BEYOND_M with its valid bit set."""
        x1 = decode_position(upper_pos)
        if not status & _UPPER_VALID:
            r = reading_of(upper_pos, False)
            if r is _ABOVE or r is _BELOW:
                x1 = BEYOND_M if r is _ABOVE else -BEYOND_M
                status |= _UPPER_VALID
        x1b = decode_position(lower_pos) if status & _LOWER_VALID else math.nan
        return x1, x1b, status

    @staticmethod
    def sample(frame: SensorFrame) -> tuple[int, int, float, float, int]:
        """(seq mod 256, raw timestamp, x1 [m], lower x1 [m], status bits) of a frame
        (`readings`)."""
        x1, x1b, status = HostCodec.readings(frame.upper_pos, frame.lower_pos, frame.status)
        return frame.seq, frame.timestamp_us, x1, x1b, status

    @staticmethod
    def clock(period_s: float) -> FrameClock:
        """The unwrapper of seq and timestamp for frames every period_s."""
        return FrameClock(max(1, round(period_s * 1e6)))


class RigCodec:
    """The rig's side of one link: frames, replies and Status pages out, commands in.

    major/minor: the version this rig announces (a drill may pretend to be another rig);
    boot_epoch: this boot's epoch (Status page 4)."""

    #: The major version this codebase implements (a rig announcing another only pretends).
    native_major = PROTOCOL_MAJOR

    def __init__(self, major: int = PROTOCOL_MAJOR, minor: int = PROTOCOL_MINOR,
                 boot_epoch: int = 0) -> None:
        self.major, self.minor = major, minor
        self.boot_epoch = boot_epoch & 0xFFFF
        self._status_counter = 0

    @property
    def version(self) -> int:
        return self.major << 8 | self.minor

    @staticmethod
    def sensor_frame(seq: int, t_us: int, x1_m: float, status: int) -> SensorFrame:
        """The frame of the rig's seq-th sample at t_us (both any int) with reading x1_m and
        `status` (ARMED/FAULTED, UPPER_VALID); out of range: saturated, valid clear."""
        reading = x1_m if status & _UPPER_VALID else None
        return SensorFrame.from_readings(seq, t_us, reading, None, status & _STATE_BITS)

    @staticmethod
    def position_code(frame: SensorFrame) -> int:
        """The upper position's wire code of a frame (for the rig's record)."""
        return frame.upper_pos

    @staticmethod
    def reply(request: Control, result: int, state: int, faults: int,
              value: int = 0) -> ControlReply:
        return ControlReply(request.counter, request.opcode, int(result), int(state),
                            faults & fp.FAULT_MASK, value & 0xFFFF)

    @staticmethod
    def host_version(request: Control) -> tuple[int, int]:
        return request.arg >> 8, request.arg & 0xFF

    @staticmethod
    def command_volts(cmd: CoilCommand) -> tuple[float, float, bool]:
        return volts_from_wire(cmd.upper_mv), volts_from_wire(cmd.lower_mv), bool(cmd.enable)

    def _next(self) -> int:
        c = self._status_counter
        self._status_counter = (c + 1) & 0xF
        return c

    def summary_page(self, sm: Any) -> StatusSummary:
        """Status page 0 of a `RigStateMachine`."""
        return StatusSummary(self._next(), int(sm.state), sm.faults & fp.FAULT_MASK,
                             sm.missed_commands & 0xFFFF, sm.watchdog_trips & 0xFFFF)

    def status_pages(self, sm: Any, errors: Counter[Reason]) -> list[Message]:
        """Pages 0..5 of one Status round (SPEC §2) of a `RigStateMachine`."""
        e = errors
        ov = sm.overvoltage_mv
        return [
            self.summary_page(sm),
            StatusFrameErrors(self._next(), e[Reason.BAD_CRC] & 0xFFFF,
                              e[Reason.BAD_LENGTH] & 0xFFFF, e[Reason.UNKNOWN_TYPE] & 0xFFFF),
            StatusSequenceErrors(self._next(), e[Reason.BAD_FIELD] & 0xFFFF,
                                 e[Reason.COUNTER_REPEAT] & 0xFFFF,
                                 e[Reason.COUNTER_JUMP] & 0xFFFF),
            StatusVersion(self._next(), 0, 1, 0, self.major, self.minor,
                          sm.watchdog_ms & 0xFF),
            StatusSession(self._next(), self.boot_epoch, sm.owner_tag & 0xFFFF,
                          sm.session & 0xFF),
            StatusLimits(self._next(), OVERVOLTAGE_NONE if ov is None else ov & 0xFFFF,
                         sm.stale_commands & 0xFFFF, sm.unsupported & 0xFFFF),
        ]


class SerialFraming:
    """The serial mapping: 12 bytes per message; `decoder()` makes a stream decoder
    (`feed(bytes, t_ns) -> [Message]`, refusals in `errors` by Reason, `session` settable)."""

    name = "serial"

    @staticmethod
    def encode(msg: Message, session: int = 0) -> bytes:
        return encode_serial(msg, session)

    @staticmethod
    def decoder(session: int = 0) -> StreamDecoder:
        return StreamDecoder(session=session)


class CanFraming:
    """The CAN mapping for rig `node`: (id, 8-byte payload) per message; `decoder()` makes
    the node's decoder (`feed(id, data, t_ns, is_extended_id=, is_remote_frame=)`);
    `filters(types)`: python-can filters passing this node's ids of those types."""

    name = "can"

    def __init__(self, node: int = 1) -> None:
        fp.can_id(MsgType.CONTROL, node)  # FieldRangeError for a node the id plan lacks
        self.node = node

    def encode(self, msg: Message, session: int = 0) -> tuple[int, bytes]:
        return encode_can(msg, self.node, session)

    def decoder(self, session: int = 0) -> CanDecoder:
        return CanDecoder(self.node, session=session)

    def v1_detector(self) -> V1Detector:
        """Recognises a protocol 1.x peer among the frames the decoder refused."""
        return V1Detector(self.node)

    def ids(self, types: Iterable[int]) -> list[int]:
        return [fp.can_id(t, self.node) for t in types]

    def filters(self, types: Iterable[int]) -> list[dict[str, Any]]:
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in self.ids(types)]
