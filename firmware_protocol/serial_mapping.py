"""Serial mapping: ``COBS(type || body || CRC-16 big-endian) || 0x00``, 12 bytes per frame.

COBS comes from the ``cobs`` package (C extension). Every message has a 7-byte body, so the
raw frame is 10 bytes and its COBS form exactly 11 bytes; the stream decoder relies on
that fixed length to resynchronise: when noise or a cut frame runs into a good frame
without a 0x00 between them, the chunk is longer than 11 bytes, and its last 11 bytes are
tried as a frame on their own (the CRC-16 guards against a false accept). So garbage never
costs the next good frame.
"""

from __future__ import annotations

from collections import Counter

from cobs import cobs

from ._crc import crc16
from .errors import DecodeError, Reason
from .messages import BODY_LEN, UNPACK_BY_TYPE, Message
from .sequence import CounterCheck

RAW_LEN = 1 + BODY_LEN + 2  # type, body, CRC-16
COBS_LEN = RAW_LEN + 1  # COBS adds one byte to frames shorter than 254 bytes
WIRE_LEN = COBS_LEN + 1  # plus the 0x00 delimiter
DELIMITER = b"\x00"


def encode_serial(msg: Message) -> bytes:
    """The 12 wire bytes of ``msg``, delimiter included; raises FieldRangeError."""
    raw = bytes((msg.MSG_TYPE,)) + msg.pack_body()
    return cobs.encode(raw + crc16(raw).to_bytes(2, "big")) + DELIMITER


def decode_serial_frame(frame: bytes) -> Message:
    """Decode one COBS frame (delimiter stripped), without the counter check.

    Checks in this order, each with its own reason: length / COBS structure, CRC-16,
    type byte, fields.
    """
    if len(frame) != COBS_LEN:
        raise DecodeError(Reason.BAD_LENGTH, f"{len(frame)} bytes, expected {COBS_LEN}")
    try:
        raw = cobs.decode(frame)
    except cobs.DecodeError as exc:
        raise DecodeError(Reason.BAD_LENGTH, f"broken COBS code chain: {exc}") from None
    if len(raw) != RAW_LEN:
        raise DecodeError(Reason.BAD_LENGTH, f"COBS decodes to {len(raw)} bytes")
    if crc16(raw[:-2]) != (raw[-2] << 8 | raw[-1]):
        raise DecodeError(Reason.BAD_CRC, "CRC-16 mismatch")
    unpack = UNPACK_BY_TYPE.get(raw[0])
    if unpack is None:
        raise DecodeError(Reason.UNKNOWN_TYPE, f"message type {raw[0]}")
    return unpack(raw[1:-2])  # type: ignore[operator, no-any-return]


class StreamDecoder:
    """Incremental serial receiver: bytes in, whole checked messages out.

    :meth:`feed` never raises on any byte sequence and never returns a partial message.
    Every refused frame is counted in ``errors`` by reason (``last_error`` keeps the last);
    empty chunks (back-to-back delimiters, idle fill) are not errors. Memory is bounded:
    at most the last 11 bytes of an unterminated chunk are kept.
    """

    def __init__(self, check_counters: bool = True) -> None:
        self.check_counters = check_counters  # False: CRC/length/fields only (fuzz, sniffers)
        self._buf = b""
        self._overlong = False  # the kept tail was preceded by more bytes in its chunk
        self.errors: Counter[Reason] = Counter()
        self.last_error: DecodeError | None = None
        self.received = 0
        self.counters = CounterCheck()

    @property
    def lost(self) -> int:
        """Frames inferred lost from counter steps of 2..MAX_DELTA_COUNTER."""
        return self.counters.lost

    def reset(self) -> None:
        """Drop buffered bytes and counter references (e.g. after reopening the port)."""
        self._buf = b""
        self._overlong = False
        self.counters.reset()

    def _refuse(self, err: DecodeError) -> None:
        self.errors[err.reason] += 1
        self.last_error = err

    def _frame(self, frame: bytes, overlong: bool) -> Message | None:
        """One delimited chunk (at most one message out, errors counted)."""
        try:
            msg = decode_serial_frame(frame)
        except DecodeError as exc:
            self._refuse(
                DecodeError(Reason.BAD_LENGTH, "overlong chunk, tail not a frame either")
                if overlong
                else exc
            )
            return None
        if overlong:  # the bytes before this good frame were a cut frame or noise
            self._refuse(DecodeError(Reason.BAD_LENGTH, "bytes before a frame without 0x00"))
        if self.check_counters and msg.COUNTER_CHECKED:
            reason = self.counters.check(msg.MSG_TYPE, frame_counter(msg))
            if reason is not None:
                self._refuse(DecodeError(reason, type(msg).__name__))
                return None
        self.received += 1
        return msg

    def feed(self, data: bytes) -> list[Message]:
        out: list[Message] = []
        if not data:
            return out
        parts = (self._buf + data).split(DELIMITER)
        overlong = self._overlong  # applies to the first chunk only: it holds the old tail
        for chunk in parts[:-1]:
            if len(chunk) > COBS_LEN:
                chunk = chunk[-COBS_LEN:]
                overlong = True
            if chunk or overlong:
                msg = self._frame(chunk, overlong)
                if msg is not None:
                    out.append(msg)
            overlong = False
        rest = parts[-1]
        self._overlong = len(rest) > COBS_LEN
        self._buf = rest[-COBS_LEN:] if self._overlong else rest
        return out


def frame_counter(msg: Message) -> int:
    """The 4-bit alive counter a message carries (SensorFrame: low nibble of ``seq``)."""
    return msg.seq & 0xF if msg.MSG_TYPE == 4 else msg.counter  # type: ignore[union-attr]
