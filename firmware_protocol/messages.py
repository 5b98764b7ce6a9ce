"""Message classes and their 7-byte bodies, shared by the CAN and the serial mapping.

Every message is one 7-byte *body*. On CAN the payload is ``CRC-8 || body`` (8 bytes); on
serial the frame is ``COBS(type || body || CRC-16) || 0x00``. So the two mappings carry the same
fields with the same ranges, and one set of vectors pins both. Byte 0 of every body holds the
4-bit alive counter in its low nibble. Fields are raw integers in the units their names say
(``_um``, ``_mv``, ``_us``); properties give SI units. See SPEC.md for the layouts.

Encoding validates every field and raises :class:`FieldRangeError` (a ``ValueError``) naming
the field and its range; nothing is ever clamped or wrapped. Decoding raises
:class:`DecodeError` with :data:`Reason.BAD_FIELD` for reserved bits or undefined enum values.
The range checks are one chained comparison on the fast path; only a failure walks
``RANGES`` to name the culprit, which keeps an encode well under a microsecond or two.
"""

from __future__ import annotations

import operator
import struct
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag
from typing import ClassVar

from .errors import DecodeError, FieldRangeError, Reason

PROTOCOL_VERSION_MAJOR = 1
PROTOCOL_VERSION_MINOR = 0
BODY_LEN = 7

POSITION_RESOLUTION_M = 1e-6  # 1 um per count
POSITION_MAX_UM = 0x3FFF  # 14 bits: 0 .. 16.383 mm
VOLTAGE_RESOLUTION_V = 1e-3  # 1 mV per count, int16: -32.768 V .. +32.767 V
WATCHDOG_DEFAULT_MS = 5
WATCHDOG_MIN_MS = 2
WATCHDOG_MAX_MS = 250


class MsgType(IntEnum):
    """Message id: bits 10..6 of the CAN id and the serial type byte."""

    CONTROL = 1
    CONTROL_REPLY = 2
    COIL_COMMAND = 3
    SENSOR_FRAME = 4
    STATUS = 5


class SensorStatus(IntFlag):
    """Status bits of a SensorFrame."""

    ARMED = 0x1
    FAULTED = 0x2
    UPPER_VALID = 0x4
    LOWER_VALID = 0x8


class RigState(IntEnum):
    IDLE = 0
    ARMED = 1
    FAULTED = 2


class Fault(IntFlag):
    """Latched fault bits (Status summary, ControlReply). Bits 6..7 are reserved, sent as 0."""

    WATCHDOG = 0x01  # no valid CoilCommand within the watchdog timeout while armed
    ESTOP = 0x02
    SENSOR_INVALID = 0x04  # a sensor reported invalid while armed
    OVERVOLTAGE = 0x08  # a command above the rig's own voltage limit
    BAD_STREAM = 0x10  # too many bad frames in a row
    INTERNAL = 0x20


class Opcode(IntEnum):
    ARM = 1
    DISARM = 2
    ESTOP = 3
    CLEAR_FAULT = 4
    SET_WATCHDOG = 5  # arg: timeout in ms, WATCHDOG_MIN_MS .. WATCHDOG_MAX_MS
    GET_VERSION = 6  # arg: host protocol version, major << 8 | minor (the handshake)


class Result(IntEnum):
    OK = 0
    REFUSED = 1  # not allowed in the current state (e.g. Arm while faulted)
    BAD_ARGUMENT = 2
    VERSION_MISMATCH = 3
    NOT_CONNECTED = 4  # Arm before a successful GetVersion handshake


_OPCODES = frozenset(int(o) for o in Opcode)
_RESULTS = frozenset(int(r) for r in Result)
_STATES = frozenset(int(s) for s in RigState)

_H3 = struct.Struct("<HHH")  # three little-endian uint16 after the counter byte
_COIL = struct.Struct("<BBhhB")
_CONTROL = struct.Struct("<BBH3s")
_REPLY = struct.Struct("<BBBBBH")
_PAGE_HDR = struct.Struct("<B")
_SUMMARY = struct.Struct("<BBBHH")
_VERSION = struct.Struct("<BBBBBBB")
_ZERO3 = bytes(3)


def _bad_field(msg: str) -> DecodeError:
    return DecodeError(Reason.BAD_FIELD, msg)


def _range_error(msg: object) -> FieldRangeError:
    """Slow path: find the first field that is not an integer in range and describe it."""
    name = type(msg).__name__
    for field, (lo, hi) in type(msg).RANGES.items():  # type: ignore[attr-defined]
        value = getattr(msg, field)
        try:
            iv = operator.index(value)
        except TypeError:
            raise FieldRangeError(name, field, value, lo, hi) from None
        if not lo <= iv <= hi:
            return FieldRangeError(name, field, value, lo, hi)
    return FieldRangeError(name, "?", None, 0, 0)  # pragma: no cover - fast path disagreed


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """Rig -> host every 1 ms: both laser positions and the rig's status bits.

    ``seq`` (uint8) counts frames; its low nibble is the E2E alive counter. ``timestamp_us``
    is the rig's sample time modulo 2**16 us (the host unwraps it: frames are 1 ms apart).
    Positions are unsigned 14-bit counts of 1 um (0 .. 16.383 mm), meaningful only when the
    channel's valid bit is set.
    """

    seq: int
    timestamp_us: int
    upper_um: int
    lower_um: int
    status: int = 0

    MSG_TYPE: ClassVar[int] = MsgType.SENSOR_FRAME
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "seq": (0, 0xFF),
        "timestamp_us": (0, 0xFFFF),
        "upper_um": (0, POSITION_MAX_UM),
        "lower_um": (0, POSITION_MAX_UM),
        "status": (0, 0xF),
    }

    @property
    def counter(self) -> int:
        return self.seq & 0xF

    @property
    def upper_m(self) -> float:
        return self.upper_um * POSITION_RESOLUTION_M

    @property
    def lower_m(self) -> float:
        return self.lower_um * POSITION_RESOLUTION_M

    @property
    def armed(self) -> bool:
        return bool(self.status & SensorStatus.ARMED)

    @property
    def faulted(self) -> bool:
        return bool(self.status & SensorStatus.FAULTED)

    @property
    def upper_valid(self) -> bool:
        return bool(self.status & SensorStatus.UPPER_VALID)

    @property
    def lower_valid(self) -> bool:
        return bool(self.status & SensorStatus.LOWER_VALID)

    def pack_body(self) -> bytes:
        # Body bits (little-endian): 0-7 seq, 8-11 status, 12-27 timestamp, 28-41 upper,
        # 42-55 lower. Not byte aligned, so one 56-bit integer instead of a struct.
        try:
            if (
                0 <= self.seq <= 0xFF
                and 0 <= self.status <= 0xF
                and 0 <= self.timestamp_us <= 0xFFFF
                and 0 <= self.upper_um <= POSITION_MAX_UM
                and 0 <= self.lower_um <= POSITION_MAX_UM
            ):
                return (
                    self.seq
                    | self.status << 8
                    | self.timestamp_us << 12
                    | self.upper_um << 28
                    | self.lower_um << 42
                ).to_bytes(7, "little")
        except TypeError:
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> SensorFrame:
        v = int.from_bytes(body, "little")
        return cls(
            v & 0xFF,
            (v >> 12) & 0xFFFF,
            (v >> 28) & 0x3FFF,
            v >> 42,
            (v >> 8) & 0xF,
        )


@dataclass(frozen=True, slots=True)
class CoilCommand:
    """Host -> rig every cycle: both coil voltages, answering SensorFrame ``answers_seq``.

    ``counter`` is the host's own 4-bit alive counter: it advances with every command even
    when no new SensorFrame came in (so ``answers_seq`` may legitimately repeat).
    Voltages are int16 counts of 1 mV. ``enable`` False means coils at zero whatever the
    voltages say.
    """

    counter: int
    answers_seq: int
    upper_mv: int
    lower_mv: int
    enable: bool = True

    MSG_TYPE: ClassVar[int] = MsgType.COIL_COMMAND
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "answers_seq": (0, 0xFF),
        "upper_mv": (-0x8000, 0x7FFF),
        "lower_mv": (-0x8000, 0x7FFF),
        "enable": (0, 1),
    }

    @classmethod
    def from_volts(
        cls, counter: int, answers_seq: int, upper_v: float, lower_v: float, enable: bool = True
    ) -> CoilCommand:
        """Round volts to the 1 mV grid; the range is still checked on encode."""
        return cls(counter, answers_seq, round(upper_v * 1000.0), round(lower_v * 1000.0), enable)

    @property
    def upper_v(self) -> float:
        return self.upper_mv * VOLTAGE_RESOLUTION_V

    @property
    def lower_v(self) -> float:
        return self.lower_mv * VOLTAGE_RESOLUTION_V

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF and 0 <= self.enable <= 1:
                return _COIL.pack(
                    self.counter | self.enable << 4,
                    self.answers_seq,
                    self.upper_mv,
                    self.lower_mv,
                    0,
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> CoilCommand:
        b0, seq, up, lo, b6 = _COIL.unpack(body)
        if b0 & 0xE0 or b6:
            raise _bad_field("CoilCommand reserved bits set")
        return cls(b0 & 0xF, seq, up, lo, bool(b0 & 0x10))


@dataclass(frozen=True, slots=True)
class Control:
    """Host -> rig request; the rig answers each with a ControlReply echoing ``counter``.

    Not counter-checked: the counter is a request tag, and every opcode is idempotent, so a
    retransmitted request is simply executed (and answered) again.
    """

    counter: int
    opcode: int
    arg: int = 0

    MSG_TYPE: ClassVar[int] = MsgType.CONTROL
    COUNTER_CHECKED: ClassVar[bool] = False
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "opcode": (min(_OPCODES), max(_OPCODES)),
        "arg": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF and self.opcode in _OPCODES:
                return _CONTROL.pack(self.counter, self.opcode, self.arg, _ZERO3)
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> Control:
        b0, opcode, arg, rest = _CONTROL.unpack(body)
        if b0 & 0xF0 or rest != _ZERO3:
            raise _bad_field("Control reserved bits set")
        if opcode not in _OPCODES:
            raise _bad_field(f"Control opcode {opcode} undefined")
        return cls(b0, opcode, arg)


@dataclass(frozen=True, slots=True)
class ControlReply:
    """Rig -> host answer to a Control, with the state and faults after executing it.

    ``value``: GET_VERSION -> the rig's protocol version (major << 8 | minor);
    SET_WATCHDOG -> the timeout now in force (ms); otherwise 0.
    """

    counter: int
    opcode: int
    result: int
    state: int
    faults: int = 0
    value: int = 0

    MSG_TYPE: ClassVar[int] = MsgType.CONTROL_REPLY
    COUNTER_CHECKED: ClassVar[bool] = False
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "opcode": (min(_OPCODES), max(_OPCODES)),
        "result": (min(_RESULTS), max(_RESULTS)),
        "state": (min(_STATES), max(_STATES)),
        "faults": (0, 0xFF),
        "value": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if (
                0 <= self.counter <= 0xF
                and self.opcode in _OPCODES
                and self.result in _RESULTS
                and self.state in _STATES
            ):
                return _REPLY.pack(
                    self.counter, self.opcode, self.result, self.state, self.faults, self.value
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> ControlReply:
        b0, opcode, result, state, faults, value = _REPLY.unpack(body)
        if b0 & 0xF0:
            raise _bad_field("ControlReply reserved bits set")
        if opcode not in _OPCODES or result not in _RESULTS or state not in _STATES:
            raise _bad_field("ControlReply opcode/result/state undefined")
        return cls(b0, opcode, result, state, faults, value)


# --- Status: one CAN id / serial type, four pages multiplexed by the high nibble of byte 0.


@dataclass(frozen=True, slots=True)
class StatusSummary:
    """Status page 0: state, latched faults, missed commands, watchdog trips (wrapping u16)."""

    counter: int
    state: int
    faults: int
    missed_commands: int
    watchdog_trips: int

    MSG_TYPE: ClassVar[int] = MsgType.STATUS
    PAGE: ClassVar[int] = 0
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "state": (min(_STATES), max(_STATES)),
        "faults": (0, 0xFF),
        "missed_commands": (0, 0xFFFF),
        "watchdog_trips": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF and self.state in _STATES:
                return _SUMMARY.pack(
                    self.counter,
                    self.state,
                    self.faults,
                    self.missed_commands,
                    self.watchdog_trips,
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> StatusSummary:
        b0, state, faults, missed, trips = _SUMMARY.unpack(body)
        if state not in _STATES:
            raise _bad_field(f"Status state {state} undefined")
        return cls(b0 & 0xF, state, faults, missed, trips)


@dataclass(frozen=True, slots=True)
class StatusFrameErrors:
    """Status page 1: frames the rig refused, by reason (wrapping u16 counters)."""

    counter: int
    bad_crc: int
    bad_length: int
    unknown_type: int

    MSG_TYPE: ClassVar[int] = MsgType.STATUS
    PAGE: ClassVar[int] = 1
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "bad_crc": (0, 0xFFFF),
        "bad_length": (0, 0xFFFF),
        "unknown_type": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF:
                return bytes((self.counter | 0x10,)) + _H3.pack(
                    self.bad_crc, self.bad_length, self.unknown_type
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> StatusFrameErrors:
        return cls(body[0] & 0xF, *_H3.unpack_from(body, 1))


@dataclass(frozen=True, slots=True)
class StatusSequenceErrors:
    """Status page 2: frames the rig refused, by reason (wrapping u16 counters)."""

    counter: int
    bad_field: int
    counter_repeat: int
    counter_jump: int

    MSG_TYPE: ClassVar[int] = MsgType.STATUS
    PAGE: ClassVar[int] = 2
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "bad_field": (0, 0xFFFF),
        "counter_repeat": (0, 0xFFFF),
        "counter_jump": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF:
                return bytes((self.counter | 0x20,)) + _H3.pack(
                    self.bad_field, self.counter_repeat, self.counter_jump
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> StatusSequenceErrors:
        return cls(body[0] & 0xF, *_H3.unpack_from(body, 1))


@dataclass(frozen=True, slots=True)
class StatusVersion:
    """Status page 3: firmware and protocol versions, and the watchdog timeout in force."""

    counter: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    proto_major: int
    proto_minor: int
    watchdog_ms: int

    MSG_TYPE: ClassVar[int] = MsgType.STATUS
    PAGE: ClassVar[int] = 3
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "fw_major": (0, 0xFF),
        "fw_minor": (0, 0xFF),
        "fw_patch": (0, 0xFF),
        "proto_major": (0, 0xFF),
        "proto_minor": (0, 0xFF),
        "watchdog_ms": (0, 0xFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF:
                return _VERSION.pack(
                    self.counter | 0x30,
                    self.fw_major,
                    self.fw_minor,
                    self.fw_patch,
                    self.proto_major,
                    self.proto_minor,
                    self.watchdog_ms,
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> StatusVersion:
        b0, *rest = _VERSION.unpack(body)
        return cls(b0 & 0xF, *rest)


Message = (
    SensorFrame
    | CoilCommand
    | Control
    | ControlReply
    | StatusSummary
    | StatusFrameErrors
    | StatusSequenceErrors
    | StatusVersion
)

MESSAGE_CLASSES: tuple[type[Message], ...] = (
    Control,
    ControlReply,
    CoilCommand,
    SensorFrame,
    StatusSummary,
    StatusFrameErrors,
    StatusSequenceErrors,
    StatusVersion,
)
_STATUS_PAGES = (StatusSummary, StatusFrameErrors, StatusSequenceErrors, StatusVersion)
_BY_TYPE = {
    MsgType.CONTROL: Control.unpack_body,
    MsgType.CONTROL_REPLY: ControlReply.unpack_body,
    MsgType.COIL_COMMAND: CoilCommand.unpack_body,
    MsgType.SENSOR_FRAME: SensorFrame.unpack_body,
}
KNOWN_TYPES = frozenset(int(t) for t in MsgType)
COUNTER_CHECKED_TYPES = frozenset((MsgType.SENSOR_FRAME, MsgType.COIL_COMMAND, MsgType.STATUS))


def _unpack_status(body: bytes) -> Message:
    page = body[0] >> 4
    if page >= len(_STATUS_PAGES):
        raise _bad_field(f"Status page {page} undefined")
    return _STATUS_PAGES[page].unpack_body(body)


_BY_TYPE[MsgType.STATUS] = _unpack_status
UNPACK_BY_TYPE: dict[int, object] = {int(k): v for k, v in _BY_TYPE.items()}


def unpack_body(msg_type: int, body: bytes) -> Message:
    """Decode a 7-byte body of a known type; raises DecodeError(BAD_FIELD / UNKNOWN_TYPE)."""
    unpack = _BY_TYPE.get(msg_type)  # type: ignore[call-overload]
    if unpack is None:
        raise DecodeError(Reason.UNKNOWN_TYPE, f"message type {msg_type}")
    return unpack(body)  # type: ignore[no-any-return]


def message_fields(msg: Message) -> dict[str, int]:
    """Field name -> integer value, in declaration order (the vectors' canonical form)."""
    return {f.name: int(getattr(msg, f.name)) for f in fields(msg)}


def message_from_fields(name: str, values: dict[str, int]) -> Message:
    """Inverse of :func:`message_fields` given the class name (used by the vector tools)."""
    cls = {c.__name__: c for c in MESSAGE_CLASSES}[name]
    return cls(**values)  # type: ignore[no-any-return]
