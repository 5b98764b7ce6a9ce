"""Message classes and their 7-byte bodies, shared by the CAN and the serial mapping.

Every message is one 7-byte *body*. On CAN the payload is ``CRC-8 || body`` (8 bytes); on
serial the frame is ``COBS(type || body || CRC-16) || 0x00``. So the two mappings carry the same
fields with the same ranges, and one set of vectors pins both. Byte 0 of every body holds the
4-bit alive counter in its low nibble. Fields are raw integers in the units their names say
(``_mv``, ``_us``; positions in counts of ``POSITION_RESOLUTION_M``); properties give SI units.
See SPEC.md for the layouts.

Encoding validates every field and raises :class:`FieldRangeError` (a ``ValueError``) naming
the field and its range; nothing is ever clamped or wrapped (``SensorFrame.from_readings`` is
the one helper that saturates, as SPEC §1 tells the rig to). Decoding raises
:class:`DecodeError` with :data:`Reason.BAD_FIELD` for reserved bits or undefined values.
The range checks are one chained comparison on the fast path; only a failure walks
``RANGES`` to name the culprit.
"""

from __future__ import annotations

import operator
import struct
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag
from typing import Any, ClassVar

from .errors import DecodeError, FieldRangeError, Reason

PROTOCOL_VERSION_MAJOR = 2
PROTOCOL_VERSION_MINOR = 0
BODY_LEN = 7

#: Positions: signed 15-bit counts of 2 um, 0 = the sensor's commissioned zero (x1 = 0).
POSITION_RESOLUTION_M = 2e-6
POSITION_BITS = 15
POSITION_MIN = -(1 << (POSITION_BITS - 1))  # -16384: "below range" (saturated, valid clear)
POSITION_MAX = (1 << (POSITION_BITS - 1)) - 1  # +16383: "above range" (saturated, valid clear)
#: The readings a valid position can carry: the codes strictly between the two extremes.
POSITION_RANGE_M = (
    (POSITION_MIN + 1) * POSITION_RESOLUTION_M,
    (POSITION_MAX - 1) * POSITION_RESOLUTION_M,
)
#: Rig timestamps: microseconds modulo 2**14 (wrap 16.384 ms); unwrap with FrameClock.
TIMESTAMP_BITS = 14
TIMESTAMP_WRAP_US = 1 << TIMESTAMP_BITS
VOLTAGE_RESOLUTION_V = 1e-3  # 1 mV per count, int16: -32.768 V .. +32.767 V
WATCHDOG_DEFAULT_MS = 5
WATCHDOG_MIN_MS = 2
WATCHDOG_MAX_MS = 250
#: A CoilCommand feeds the watchdog only if its answers_seq is at most this many frames
#: behind the newest SensorFrame the rig has sent (SPEC §5).
MAX_COMMAND_AGE = 4
#: BAD_STREAM latches after this many frames in a row refused by an armed rig (SPEC §5).
BAD_STREAM_FRAMES = 8
#: The Status pages are sent every this many ms (all pages back to back).
STATUS_PERIOD_MS = 100
#: The rig's overvoltage limit value meaning "no limit configured" (Status page 5).
OVERVOLTAGE_NONE = 0xFFFF


class MsgType(IntEnum):
    """Message id: bits 10..6 of the CAN id and the serial type byte (5 is not used: §3)."""

    CONTROL = 1
    CONTROL_REPLY = 2
    COIL_COMMAND = 3
    SENSOR_FRAME = 4
    STATUS = 6


class SensorStatus(IntFlag):
    """Status bits of a SensorFrame (ARMED and FAULTED together are refused)."""

    ARMED = 0x1
    FAULTED = 0x2
    UPPER_VALID = 0x4
    LOWER_VALID = 0x8


class RigState(IntEnum):
    IDLE = 0
    ARMED = 1
    FAULTED = 2


class Fault(IntFlag):
    """Latched fault bits (Status summary, ControlReply). 0x40, 0x80 are reserved: refused."""

    WATCHDOG = 0x01  # no fresh CoilCommand within the watchdog timeout while armed
    ESTOP = 0x02
    SENSOR_INVALID = 0x04  # a sensor reported invalid while armed (firmware's decision)
    OVERVOLTAGE = 0x08  # an enabled command beyond the rig's own limit
    BAD_STREAM = 0x10  # BAD_STREAM_FRAMES refused frames in a row while armed
    INTERNAL = 0x20


FAULT_MASK = 0x3F


class Opcode(IntEnum):
    """The opcodes 2.0 defines. A Control may carry any opcode 1..255: the rig answers the
    ones it does not know with Result.UNSUPPORTED."""

    ARM = 1  # arg: the host's tag (1..65535); reply value: the session (1..255)
    DISARM = 2
    ESTOP = 3
    CLEAR_FAULT = 4
    SET_WATCHDOG = 5  # arg: timeout in ms, WATCHDOG_MIN_MS .. WATCHDOG_MAX_MS
    GET_VERSION = 6  # arg: host protocol version, major << 8 | minor (the handshake)


class Result(IntEnum):
    OK = 0
    REFUSED = 1  # not allowed now (Arm while faulted, or while another host's session runs)
    BAD_ARGUMENT = 2
    VERSION_MISMATCH = 3
    NOT_CONNECTED = 4  # Arm before a successful GetVersion handshake
    UNSUPPORTED = 5  # an opcode this rig does not implement


class Reading(IntEnum):
    """What a position field says, from its code and its valid bit (SPEC §1)."""

    VALID = 0
    INVALID = 1  # valid bit clear, no reading (sensor fault, no target)
    BELOW_RANGE = 2  # valid bit clear, code POSITION_MIN
    ABOVE_RANGE = 3  # valid bit clear, code POSITION_MAX


_RESULTS = frozenset(int(r) for r in Result)
_STATES = frozenset(int(s) for s in RigState)

_H3 = struct.Struct("<HHH")  # three little-endian uint16 after the counter byte
_COIL = struct.Struct("<BBhhB")
_CONTROL = struct.Struct("<BBH3s")
_REPLY = struct.Struct("<BBBBBH")
_SUMMARY = struct.Struct("<BBBHH")
_VERSION = struct.Struct("<BBBBBBB")
_SESSION = struct.Struct("<BHHBB")
_ZERO3 = bytes(3)
_POS_MASK = (1 << POSITION_BITS) - 1
_POS_SIGN = 1 << (POSITION_BITS - 1)
_TS_MASK = TIMESTAMP_WRAP_US - 1
_INV_RES = 1.0 / POSITION_RESOLUTION_M
_ARMED_FAULTED = int(SensorStatus.ARMED | SensorStatus.FAULTED)


def _maker(cls: type, names: tuple[str, ...]):
    """A fast constructor for a frozen slots dataclass, for the decoders: sets the slots
    through their descriptors (no __init__, no object.__setattr__ lookups), about twice
    as fast. Only for values the decoder has already validated."""
    new = object.__new__
    setters = [cls.__dict__[n].__set__ for n in names]
    if len(setters) == 5:
        s0, s1, s2, s3, s4 = setters

        def make5(a, b, c, d, e):
            o = new(cls)
            s0(o, a)
            s1(o, b)
            s2(o, c)
            s3(o, d)
            s4(o, e)
            return o

        return make5
    raise ValueError("only 5-field messages are made fast")  # pragma: no cover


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
    extra = getattr(msg, "_extra_error", None)
    if extra is not None:
        return extra()
    return FieldRangeError(name, "?", None, 0, 0)  # pragma: no cover - fast path disagreed


# -- positions (SPEC §1) ---------------------------------------------------------------------


def encode_position(x_m: float | None) -> tuple[int, bool]:
    """``(code, valid)`` of a reading in metres, as the rig must send it: rounded to the
    2 um grid; None or NaN -> ``(0, False)`` (no reading); at or beyond the extremes ->
    the extreme code on that side, ``False`` (out of range, never wrapped)."""
    if x_m is None or x_m != x_m:
        return 0, False
    if not -1.0 < x_m < 1.0:  # also +-inf; keeps round() in range
        return (POSITION_MAX, False) if x_m > 0 else (POSITION_MIN, False)
    code = round(x_m * _INV_RES)
    if code >= POSITION_MAX:
        return POSITION_MAX, False
    if code <= POSITION_MIN:
        return POSITION_MIN, False
    return code, True


def decode_position(code: int) -> float:
    """Metres of a position code (meaningful only with its valid bit set)."""
    return code * POSITION_RESOLUTION_M


def reading_of(code: int, valid: bool) -> Reading:
    """The host's reading of a position field: valid, invalid, or out of range on one side."""
    if valid:
        return Reading.VALID
    if code == POSITION_MAX:
        return Reading.ABOVE_RANGE
    if code == POSITION_MIN:
        return Reading.BELOW_RANGE
    return Reading.INVALID


# -- messages ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """Rig -> host every 1 ms: both laser positions and the rig's status bits.

    ``seq`` (uint8) counts frames; its low nibble is the alive counter. ``timestamp_us`` is
    the rig's sample time modulo 2**14 us (unwrap with :class:`FrameClock`). Positions are
    signed 15-bit counts of 2 um (x1 = 0 at code 0), meaningful only with the channel's
    valid bit; an out-of-range reading is the extreme code with the valid bit clear
    (:func:`reading_of`). ``status``: :class:`SensorStatus` bits, ARMED and FAULTED never
    both. Build a rig's frame with :meth:`from_readings`, which applies SPEC §1's rules.
    """

    seq: int
    timestamp_us: int
    upper_pos: int
    lower_pos: int
    status: int = 0

    MSG_TYPE: ClassVar[int] = MsgType.SENSOR_FRAME
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "seq": (0, 0xFF),
        "timestamp_us": (0, TIMESTAMP_WRAP_US - 1),
        "upper_pos": (POSITION_MIN, POSITION_MAX),
        "lower_pos": (POSITION_MIN, POSITION_MAX),
        "status": (0, 0xF),
    }

    @classmethod
    def from_readings(cls, seq: int, t_us: int, upper_m: float | None,
                      lower_m: float | None, state_bits: int = 0) -> SensorFrame:
        """The rig's frame number ``seq`` (any int, sent mod 256) sampled at rig time
        ``t_us`` (any int, sent mod 2**14) with readings in metres (None / NaN: no reading;
        out of range: saturated, valid clear); ``state_bits``: ARMED or FAULTED."""
        up, up_ok = encode_position(upper_m)
        lo, lo_ok = encode_position(lower_m)
        status = (state_bits & _ARMED_FAULTED) | (4 if up_ok else 0) | (8 if lo_ok else 0)
        return cls(seq & 0xFF, t_us & _TS_MASK, up, lo, status)

    @property
    def counter(self) -> int:
        return self.seq & 0xF

    @property
    def upper_m(self) -> float:
        return self.upper_pos * POSITION_RESOLUTION_M

    @property
    def lower_m(self) -> float:
        return self.lower_pos * POSITION_RESOLUTION_M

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

    @property
    def upper_reading(self) -> Reading:
        return reading_of(self.upper_pos, self.upper_valid)

    @property
    def lower_reading(self) -> Reading:
        return reading_of(self.lower_pos, self.lower_valid)

    def _extra_error(self) -> FieldRangeError:
        return FieldRangeError("SensorFrame", "status", self.status, 0, 0xF,
                               "has ARMED and FAULTED both set")

    def pack_body(self) -> bytes:
        # Body bits (little-endian): 0-7 seq, 8-11 status, 12-25 timestamp, 26-40 upper,
        # 41-55 lower. Not byte aligned, so one 56-bit integer instead of a struct.
        try:
            if (
                0 <= self.seq <= 0xFF
                and 0 <= self.status <= 0xF
                and self.status & 3 != 3
                and 0 <= self.timestamp_us <= _TS_MASK
                and POSITION_MIN <= self.upper_pos <= POSITION_MAX
                and POSITION_MIN <= self.lower_pos <= POSITION_MAX
            ):
                return (
                    self.seq
                    | self.status << 8
                    | self.timestamp_us << 12
                    | (self.upper_pos & _POS_MASK) << 26
                    | (self.lower_pos & _POS_MASK) << 41
                ).to_bytes(7, "little")
        except TypeError:
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> SensorFrame:
        v = int.from_bytes(body, "little")
        status = (v >> 8) & 0xF
        if status & 3 == 3:
            raise _bad_field("SensorFrame ARMED and FAULTED both set")
        up = (v >> 26) & _POS_MASK
        lo = v >> 41
        return _make_sensor_frame(v & 0xFF, (v >> 12) & _TS_MASK, up - ((up & _POS_SIGN) << 1),
                                  lo - ((lo & _POS_SIGN) << 1), status)


@dataclass(frozen=True, slots=True)
class CoilCommand:
    """Host -> rig every cycle: both coil voltages, answering SensorFrame ``answers_seq``.

    ``counter`` is the host's own 4-bit alive counter: it advances with every command even
    when no new SensorFrame came in (so ``answers_seq`` may legitimately repeat).
    Voltages are int16 counts of 1 mV. ``enable`` False means coils at zero whatever the
    voltages say. The session is not a field: it enters the CRC (``encode_*(session=)``).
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
        return _make_coil_command(b0 & 0xF, seq, up, lo, b0 & 0x10 != 0)


_make_sensor_frame = _maker(SensorFrame, ("seq", "timestamp_us", "upper_pos", "lower_pos",
                                           "status"))
_make_coil_command = _maker(CoilCommand, ("counter", "answers_seq", "upper_mv", "lower_mv",
                                          "enable"))


@dataclass(frozen=True, slots=True)
class Control:
    """Host -> rig request; the rig answers each with a ControlReply echoing ``counter``.

    ``opcode`` may be any 1..255 (:class:`Opcode` lists 2.0's; the rig answers others with
    UNSUPPORTED). Not counter-checked: the counter is a request tag, and every opcode is
    idempotent, so a retransmitted request is simply executed (and answered) again.
    """

    counter: int
    opcode: int
    arg: int = 0

    MSG_TYPE: ClassVar[int] = MsgType.CONTROL
    COUNTER_CHECKED: ClassVar[bool] = False
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "opcode": (1, 0xFF),
        "arg": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF and 1 <= self.opcode <= 0xFF:
                return _CONTROL.pack(self.counter, self.opcode, self.arg, _ZERO3)
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> Control:
        b0, opcode, arg, rest = _CONTROL.unpack(body)
        if b0 & 0xF0 or rest != _ZERO3:
            raise _bad_field("Control reserved bits set")
        if not opcode:
            raise _bad_field("Control opcode 0")
        return cls(b0, opcode, arg)


@dataclass(frozen=True, slots=True)
class ControlReply:
    """Rig -> host answer to a Control, with the state and faults after executing it.

    ``value``: ARM -> the session opened (or still running), 0 when refused;
    GET_VERSION -> the rig's protocol version (major << 8 | minor);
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
        "opcode": (1, 0xFF),
        "result": (min(_RESULTS), max(_RESULTS)),
        "state": (min(_STATES), max(_STATES)),
        "faults": (0, FAULT_MASK),
        "value": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if (
                0 <= self.counter <= 0xF
                and 1 <= self.opcode <= 0xFF
                and self.result in _RESULTS
                and self.state in _STATES
                and 0 <= self.faults <= FAULT_MASK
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
        if b0 & 0xF0 or faults & ~FAULT_MASK:
            raise _bad_field("ControlReply reserved bits set")
        if not opcode or result not in _RESULTS or state not in _STATES:
            raise _bad_field("ControlReply opcode/result/state undefined")
        return cls(b0, opcode, result, state, faults, value)


# --- Status: one CAN id / serial type, pages multiplexed by the high nibble of byte 0.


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
        "faults": (0, FAULT_MASK),
        "missed_commands": (0, 0xFFFF),
        "watchdog_trips": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF and self.state in _STATES and 0 <= self.faults <= 0x3F:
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
        if faults & ~FAULT_MASK:
            raise _bad_field("Status reserved fault bits set")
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


@dataclass(frozen=True, slots=True)
class StatusSession:
    """Status page 4: the boot epoch, the open session (0: none) and its owner's Arm tag."""

    counter: int
    boot_epoch: int
    owner_tag: int
    session: int

    MSG_TYPE: ClassVar[int] = MsgType.STATUS
    PAGE: ClassVar[int] = 4
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "boot_epoch": (0, 0xFFFF),
        "owner_tag": (0, 0xFFFF),
        "session": (0, 0xFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF:
                return _SESSION.pack(
                    self.counter | 0x40, self.boot_epoch, self.owner_tag, self.session, 0
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> StatusSession:
        b0, epoch, owner, session, res = _SESSION.unpack(body)
        if res:
            raise _bad_field("Status page 4 reserved byte set")
        return cls(b0 & 0xF, epoch, owner, session)


@dataclass(frozen=True, slots=True)
class StatusLimits:
    """Status page 5: the rig's overvoltage limit (mV, OVERVOLTAGE_NONE: none), commands
    refused as stale (not fed to the watchdog), requests answered UNSUPPORTED (u16, wrap)."""

    counter: int
    overvoltage_mv: int
    stale_commands: int
    unsupported: int

    MSG_TYPE: ClassVar[int] = MsgType.STATUS
    PAGE: ClassVar[int] = 5
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "overvoltage_mv": (0, 0xFFFF),
        "stale_commands": (0, 0xFFFF),
        "unsupported": (0, 0xFFFF),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF:
                return bytes((self.counter | 0x50,)) + _H3.pack(
                    self.overvoltage_mv, self.stale_commands, self.unsupported
                )
        except (TypeError, struct.error):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> StatusLimits:
        return cls(body[0] & 0xF, *_H3.unpack_from(body, 1))


@dataclass(frozen=True, slots=True)
class StatusUnknownPage:
    """A Status page 6..15, which a later 2.x minor version may define: decoded so that its
    counter keeps the Status stream in step, then ignored by the receivers (counted in their
    ``ignored``, never delivered, never refused). ``data``: bytes 1..6, little-endian."""

    counter: int
    page: int
    data: int = 0

    MSG_TYPE: ClassVar[int] = MsgType.STATUS
    COUNTER_CHECKED: ClassVar[bool] = True
    RANGES: ClassVar[dict[str, tuple[int, int]]] = {
        "counter": (0, 0xF),
        "page": (6, 15),
        "data": (0, (1 << 48) - 1),
    }

    def pack_body(self) -> bytes:
        try:
            if 0 <= self.counter <= 0xF and 6 <= self.page <= 15 and 0 <= self.data < 1 << 48:
                return bytes((self.counter | self.page << 4,)) + self.data.to_bytes(6, "little")
        except (TypeError, AttributeError):
            pass
        raise _range_error(self)

    @classmethod
    def unpack_body(cls, body: bytes) -> StatusUnknownPage:
        return cls(body[0] & 0xF, body[0] >> 4, int.from_bytes(body[1:], "little"))


Message = (
    SensorFrame
    | CoilCommand
    | Control
    | ControlReply
    | StatusSummary
    | StatusFrameErrors
    | StatusSequenceErrors
    | StatusVersion
    | StatusSession
    | StatusLimits
    | StatusUnknownPage
)

#: Every message class, in the order of the C ``mp_kind`` numbering (1, 2, ...).
MESSAGE_CLASSES: tuple[type[Message], ...] = (
    Control,
    ControlReply,
    CoilCommand,
    SensorFrame,
    StatusSummary,
    StatusFrameErrors,
    StatusSequenceErrors,
    StatusVersion,
    StatusSession,
    StatusLimits,
    StatusUnknownPage,
)
_STATUS_PAGES = (StatusSummary, StatusFrameErrors, StatusSequenceErrors, StatusVersion,
                 StatusSession, StatusLimits)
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
        return StatusUnknownPage.unpack_body(body)
    return _STATUS_PAGES[page].unpack_body(body)


_BY_TYPE[MsgType.STATUS] = _unpack_status
UNPACK_BY_TYPE: dict[int, object] = {int(k): v for k, v in _BY_TYPE.items()}


def unpack_body(msg_type: int, body: bytes) -> Message:
    """Decode a 7-byte body of a known type; raises DecodeError(BAD_FIELD / UNKNOWN_TYPE)."""
    unpack = _BY_TYPE.get(msg_type)  # type: ignore[call-overload]
    if unpack is None:
        raise DecodeError(Reason.UNKNOWN_TYPE, f"message type {msg_type}")
    return unpack(body)


def message_counter(msg: Message) -> int:
    """The 4-bit alive counter (or request tag) a message carries."""
    return msg.seq & 0xF if msg.MSG_TYPE == MsgType.SENSOR_FRAME else msg.counter  # type: ignore[union-attr]


def message_fields(msg: Message) -> dict[str, int]:
    """Field name -> integer value, in declaration order (the vectors' canonical form)."""
    return {f.name: int(getattr(msg, f.name)) for f in fields(msg)}


def legal_fields(cls: type[Message], values: dict[str, int]) -> dict[str, int]:
    """``values`` (each within ``cls.RANGES``) made a legal message: the one rule RANGES
    cannot express, a SensorFrame never ARMED and FAULTED at once, applied (FAULTED wins).
    For generators of random messages (vectors, fuzz, property tests)."""
    if cls is SensorFrame and values.get("status", 0) & 3 == 3:
        return {**values, "status": values["status"] & ~1}
    return values


def message_from_fields(name: str, values: dict[str, int]) -> Message:
    """Inverse of :func:`message_fields` given the class name (used by the vector tools)."""
    cls = {c.__name__: c for c in MESSAGE_CLASSES}[name]
    kwargs: dict[str, Any] = values  # the class is chosen at run time; a bool field comes as 0/1
    return cls(**kwargs)
