"""Serial mapping: ``COBS(type || body || CRC-16 big-endian) || 0x00``, 12 bytes per frame.

The CRC-16 covers type and body; for a CoilCommand it covers the session byte first (not
sent), so a command of another session fails its CRC. Every other frame is byte for byte
what protocol 1.0 sent for the same body, so a 1.x rig answers a 2.0 GetVersion.

COBS comes from the ``cobs`` package (C extension). Every message has a 7-byte body, so the
raw frame is 10 bytes and its COBS form exactly 11 bytes; the stream decoder relies on
that fixed length to resynchronise: when noise or a cut frame runs into a good frame
without a 0x00 between them, the chunk is longer than 11 bytes, and its last 11 bytes are
tried as a frame on their own (the CRC-16 guards against a false accept). So garbage never
costs the next good frame.
"""

from __future__ import annotations

from binascii import crc_hqx
from collections import Counter

from cobs import cobs

from ._crc import CRC16_INIT
from .errors import DecodeError, FieldRangeError, Reason
from .messages import BODY_LEN, UNPACK_BY_TYPE, Message, MsgType, StatusUnknownPage, message_counter
from .sequence import CounterCheck

RAW_LEN = 1 + BODY_LEN + 2  # type, body, CRC-16
COBS_LEN = RAW_LEN + 1  # COBS adds one byte to frames shorter than 254 bytes
WIRE_LEN = COBS_LEN + 1  # plus the 0x00 delimiter
DELIMITER = b"\x00"
_COIL = int(MsgType.COIL_COMMAND)
# CRC-16 register after the session byte, one per session: a CoilCommand's CRC starts there.
_SESSION_INIT = tuple(crc_hqx(bytes((s,)), CRC16_INIT) for s in range(256))


def _crc(raw: bytes, session: int) -> int:
    if raw[0] == _COIL:
        if not (isinstance(session, int) and 0 <= session <= 0xFF):
            raise FieldRangeError("serial", "session", session, 0, 0xFF)
        return crc_hqx(raw, _SESSION_INIT[session])
    return crc_hqx(raw, CRC16_INIT)


def encode_serial(msg: Message, session: int = 0) -> bytes:
    """The 12 wire bytes of ``msg``, delimiter included; ``session`` enters a CoilCommand's
    CRC (ignored for other messages). Raises FieldRangeError."""
    raw = bytes((msg.MSG_TYPE,)) + msg.pack_body()
    return cobs.encode(raw + _crc(raw, session).to_bytes(2, "big")) + DELIMITER


def decode_serial_frame(frame: bytes, session: int = 0) -> Message:
    """Decode one COBS frame (delimiter stripped), without the counter check.

    Checks in this order, each with its own reason: length / COBS structure, CRC-16 (with
    ``session`` for a CoilCommand), type byte, fields.
    """
    if len(frame) != COBS_LEN:
        raise DecodeError(Reason.BAD_LENGTH, f"{len(frame)} bytes, expected {COBS_LEN}")
    try:
        raw = cobs.decode(frame)
    except cobs.DecodeError as exc:
        raise DecodeError(Reason.BAD_LENGTH, f"broken COBS code chain: {exc}") from None
    if len(raw) != RAW_LEN:
        raise DecodeError(Reason.BAD_LENGTH, f"COBS decodes to {len(raw)} bytes")
    if _crc(raw[:-2], session) != (raw[-2] << 8 | raw[-1]):
        raise DecodeError(Reason.BAD_CRC, "CRC-16 mismatch")
    unpack = UNPACK_BY_TYPE.get(raw[0])
    if unpack is None:
        raise DecodeError(Reason.UNKNOWN_TYPE, f"message type {raw[0]}")
    return unpack(raw[1:-2])  # type: ignore[operator]


class StreamDecoder:
    """Incremental serial receiver: bytes in, whole checked messages out.

    :meth:`feed` never raises on any byte sequence and never returns a partial message.
    Every refused frame is counted in ``errors`` by reason (``last_error`` keeps the last);
    empty chunks (back-to-back delimiters, idle fill) are not errors; a Status page this
    version does not know is counted in ``ignored`` (after its counter check) and not
    returned. Memory is bounded: at most the last 11 bytes of an unterminated chunk are
    kept. ``session``: as for :class:`CanDecoder`; ``t_ns``: the arrival time of the bytes
    (integer ns) for the counters' timed reset.
    """

    def __init__(self, check_counters: bool = True, session: int = 0) -> None:
        if not (isinstance(session, int) and 0 <= session <= 0xFF):
            raise FieldRangeError("serial", "session", session, 0, 0xFF)
        self.check_counters = check_counters  # False: CRC/length/fields only (fuzz, sniffers)
        self.session = session
        self.ignored = 0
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

    def refuse(self, err: DecodeError) -> None:
        """Count a refused frame (also for a receiver's own fast path)."""
        self.errors[err.reason] += 1
        self.last_error = err

    _refuse = refuse

    def frame(self, frame: bytes, overlong: bool, t_ns: int) -> Message | None:
        """One delimited chunk (at most one message out, errors counted), for a receiver
        that delimits the stream itself; ``overlong``: the chunk is the last COBS_LEN bytes
        of a longer one."""
        try:
            msg = decode_serial_frame(frame, self.session)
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
            reason = self.counters.check(msg.MSG_TYPE, message_counter(msg), t_ns)
            if reason is not None:
                self._refuse(DecodeError(reason, type(msg).__name__))
                return None
        if type(msg) is StatusUnknownPage:
            self.ignored += 1
            return None
        self.received += 1
        return msg

    def feed(self, data: bytes, t_ns: int) -> list[Message]:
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
                msg = self.frame(chunk, overlong, t_ns)
                if msg is not None:
                    out.append(msg)
            overlong = False
        rest = parts[-1]
        self._overlong = len(rest) > COBS_LEN
        self._buf = rest[-COBS_LEN:] if self._overlong else rest
        return out

