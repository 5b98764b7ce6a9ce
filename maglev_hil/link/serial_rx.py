"""The host's serial byte path without a new object per frame: bytes read into one
preallocated buffer, a SensorFrame decoded from it into plain ints, a CoilCommand encoded
into one preallocated 12-byte frame.

Why by hand: the ``cobs`` package (C) takes and returns ``bytes``, and firmware_protocol's
`StreamDecoder` splits the stream into new ``bytes`` and builds a message object per frame;
measured on the pty path that is 3.4 objects still held per cycle and about a dozen made
and freed (tests/test_receiver_alloc.py). COBS of a fixed 10-byte frame is a few lines; the
CRC stays `binascii.crc_hqx` (C, over a preallocated view). Only the steady state's case
takes the fast path: an 11-byte chunk whose COBS chain, CRC-16 and fields are good and whose
type is SensorFrame. Everything else (Status pages, replies, any refusal) goes to
`StreamDecoder.frame`, which counts refusals by reason exactly as before.
"""

from __future__ import annotations

import os
import struct
from binascii import crc_hqx
from collections.abc import Callable
from typing import Any

from firmware_protocol import DecodeError, MsgType, StreamDecoder
from firmware_protocol.serial_mapping import COBS_LEN, RAW_LEN, WIRE_LEN

#: The most bytes one read takes.
READ_MAX = 4096
_CRC_INIT = 0xFFFF
_SENSOR = int(MsgType.SENSOR_FRAME)
_COIL = int(MsgType.COIL_COMMAND)
# the CRC register after the session byte, one per session (firmware_protocol's rule)
_SESSION_INIT = tuple(crc_hqx(bytes((s,)), _CRC_INIT) for s in range(256))
_TYPE_AND_COIL = struct.Struct("<BBBhhB")  # type, counter|enable<<4, seq, up, lo, 0

#: on_sensor(seq mod 256, timestamp mod 2**14 us, upper code, lower code, status, t_ns)
SensorSink = Callable[[int, int, int, int, int, int], None]
MessageSink = Callable[[Any, int], None]


class SerialReader:
    """Delimits, checks and decodes the host's incoming serial stream (SPEC §4) with the
    semantics of `StreamDecoder.feed`: a chunk longer than a frame is tried as its last 11
    bytes (and counted), at most 11 bytes of an unterminated chunk are kept."""

    def __init__(self, decoder: StreamDecoder, on_sensor: SensorSink,
                 on_message: MessageSink) -> None:
        self.decoder = decoder
        self._on_sensor, self._on_message = on_sensor, on_message
        self.buf = bytearray(COBS_LEN + READ_MAX)
        view = memoryview(self.buf)
        # os.readv targets, one per length of kept tail (a slice per read would be a new view)
        self._into = [[view[k:k + READ_MAX]] for k in range(COBS_LEN + 1)]
        self.fill = 0  # bytes of an unterminated chunk kept at the front of buf
        self._overlong = False
        self._raw = bytearray(RAW_LEN)  # type, body, CRC-16
        raw = memoryview(self._raw)
        self._checked = raw[:RAW_LEN - 2]
        self._body = raw[1:RAW_LEN - 2]

    def read_fd(self, fd: int) -> int:
        """Read what the descriptor holds after the kept tail; the bytes read (0: EOF)."""
        return os.readv(fd, self._into[self.fill])

    def put(self, data: bytes) -> int:
        """Copy bytes read elsewhere (a pyserial URL handler) after the kept tail."""
        n = len(data)
        self.buf[self.fill:self.fill + n] = data
        return n

    def scan(self, n: int, t_ns: int) -> int:
        """Decode the n new bytes (and the kept tail); the messages delivered."""
        buf = self.buf
        end = self.fill + n
        i = 0
        got = 0
        overlong = self._overlong
        while True:
            j = buf.find(0, i, end)
            if j < 0:
                break
            if j - i > COBS_LEN:
                i = j - COBS_LEN
                overlong = True
            if not overlong and j - i == COBS_LEN and self._fast(i, t_ns):
                got += 1
            elif j > i or overlong:
                msg = self.decoder.frame(bytes(buf[i:j]), overlong, t_ns)
                if msg is not None:
                    got += 1
                    self._on_message(msg, t_ns)
            overlong = False
            i = j + 1
        rest = end - i
        self._overlong = rest > COBS_LEN
        if self._overlong:
            i = end - COBS_LEN
            rest = COBS_LEN
        k = 0
        while k < rest:  # (a slice would be a new bytearray)
            buf[k] = buf[i + k]
            k += 1
        self.fill = rest
        return got

    def _fast(self, i: int, t_ns: int) -> bool:
        """The 11 COBS bytes at i, if they are a good SensorFrame: decoded, counter-checked
        and delivered (True); False leaves the chunk to `StreamDecoder.frame`."""
        buf, raw = self.buf, self._raw
        src, end, o = i, i + COBS_LEN, 0
        while src < end:
            code = buf[src]
            src += 1
            stop = src + code - 1
            if stop > end or o + code - 1 > RAW_LEN:
                return False
            while src < stop:
                raw[o] = buf[src]
                o += 1
                src += 1
            if src < end:
                if code == 0xFF or o >= RAW_LEN:
                    return False
                raw[o] = 0
                o += 1
        if (o != RAW_LEN or raw[0] != _SENSOR
                or crc_hqx(self._checked, _CRC_INIT) != raw[8] << 8 | raw[9]):
            return False
        v = int.from_bytes(self._body, "little")  # SensorFrame.unpack_body's layout
        status = (v >> 8) & 0xF
        if status & 3 == 3:
            return False
        dec = self.decoder
        seq = v & 0xFF
        reason = dec.counters.check(_SENSOR, seq & 0xF, t_ns) if dec.check_counters else None
        if reason is not None:
            dec.refuse(DecodeError(reason, "SensorFrame"))
            return True
        dec.received += 1
        up = (v >> 26) & 0x7FFF
        lo = v >> 41
        self._on_sensor(seq, (v >> 12) & 0x3FFF, up - ((up & 0x4000) << 1),
                        lo - ((lo & 0x4000) << 1), status, t_ns)
        return True


class CommandFrame:
    """One CoilCommand's 12 wire bytes, encoded in place (`struct.pack_into`, CRC-16 with
    the session, COBS by hand: `cobs.encode` would return new bytes every cycle)."""

    def __init__(self) -> None:
        self.raw = bytearray(RAW_LEN)  # type, body, CRC-16
        self._checked = memoryview(self.raw)[:RAW_LEN - 2]
        self.wire = bytearray(WIRE_LEN)

    def encode(self, counter_enable: int, answers_seq: int, upper_mv: int, lower_mv: int,
               session: int) -> bytearray:
        """The frame of a CoilCommand (fields already checked by the codec)."""
        raw = self.raw
        _TYPE_AND_COIL.pack_into(raw, 0, _COIL, counter_enable, answers_seq, upper_mv,
                                 lower_mv, 0)
        crc = crc_hqx(self._checked, _SESSION_INIT[session])
        raw[RAW_LEN - 2] = crc >> 8
        raw[RAW_LEN - 1] = crc & 0xFF
        out = self.wire
        code_at, o, code = 0, 1, 1
        k = 0
        while k < RAW_LEN:
            b = raw[k]
            if b:
                out[o] = b
                code += 1
            else:
                out[code_at] = code
                code_at, code = o, 1
            o += 1
            k += 1
        out[code_at] = code
        out[o] = 0
        return out
