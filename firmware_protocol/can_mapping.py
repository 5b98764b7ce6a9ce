"""CAN mapping: classic CAN, 11-bit ids ``msg_type << 6 | node_id``, 8-byte E2E payloads.

Payload = ``CRC-8 || body``. The CRC is E2E profile 1's (SAE J1850 poly 0x1D, start 0x00,
final XOR 0x00) over the 16-bit data id -- here the CAN id itself, low byte then high
byte -- followed by the 7 body bytes, so a frame that lands on the wrong id, and thus the
wrong node or type, fails its CRC. The message type sits in the high bits so that Control
(Estop) outranks the cyclic traffic of every node in arbitration.
"""

from __future__ import annotations

from collections import Counter

from ._crc import CRC8_TABLE
from .errors import DecodeError, FieldRangeError, Reason
from .messages import BODY_LEN, UNPACK_BY_TYPE, Message
from .sequence import CounterCheck

NODE_BITS = 6
NODE_MASK = (1 << NODE_BITS) - 1
MAX_NODE_ID = NODE_MASK  # 0 .. 63
CAN_PAYLOAD_LEN = 1 + BODY_LEN  # 8


def can_id(msg_type: int, node_id: int) -> int:
    """The 11-bit arbitration id of ``msg_type`` for rig ``node_id``."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise FieldRangeError("CAN", "node_id", node_id, 0, MAX_NODE_ID)
    return msg_type << NODE_BITS | node_id


def split_can_id(arbitration_id: int) -> tuple[int, int]:
    """``(msg_type, node_id)`` of an arbitration id."""
    return arbitration_id >> NODE_BITS, arbitration_id & NODE_MASK


# Precomputed CRC-8 state after the two data-id bytes, one per possible 11-bit id: saves two
# table lookups per frame on the hot path.
_ID_CRC = bytes(CRC8_TABLE[CRC8_TABLE[i & 0xFF] ^ (i >> 8)] for i in range(0x800))


def e2e_crc(arbitration_id: int, body: bytes) -> int:
    """CRC-8 of a payload: data id (= CAN id, LE) then the 7 body bytes."""
    table = CRC8_TABLE
    crc = _ID_CRC[arbitration_id]
    for byte in body:
        crc = table[crc ^ byte]
    return crc


def encode_can(msg: Message, node_id: int = 1) -> tuple[int, bytes]:
    """``(arbitration_id, 8-byte payload)``; raises FieldRangeError on an out-of-range field."""
    body = msg.pack_body()
    if not 0 <= node_id <= MAX_NODE_ID:
        can_id(msg.MSG_TYPE, node_id)  # raises the range error
    arb = msg.MSG_TYPE << NODE_BITS | node_id
    return arb, bytes((e2e_crc(arb, body),)) + body


def decode_can(arbitration_id: int, data: bytes) -> tuple[int, Message]:
    """``(node_id, message)`` of one frame, without the counter check; raises DecodeError."""
    if not 0 <= arbitration_id < 0x800:
        raise DecodeError(Reason.UNKNOWN_TYPE, f"id 0x{arbitration_id:x} is not an 11-bit id")
    unpack = UNPACK_BY_TYPE.get(arbitration_id >> NODE_BITS)
    if unpack is None:
        raise DecodeError(Reason.UNKNOWN_TYPE, f"message type {arbitration_id >> NODE_BITS}")
    if len(data) != CAN_PAYLOAD_LEN:
        raise DecodeError(Reason.BAD_LENGTH, f"{len(data)} bytes, expected {CAN_PAYLOAD_LEN}")
    body = data[1:]
    crc = e2e_crc(arbitration_id, body)
    if crc != data[0]:
        raise DecodeError(Reason.BAD_CRC, f"crc 0x{data[0]:02x}, computed 0x{crc:02x}")
    return arbitration_id & NODE_MASK, unpack(body)  # type: ignore[operator]


class CanDecoder:
    """Stateful receiver for one node (or all, ``node_id=None``): CRC, fields and counters.

    :meth:`feed` returns the message, or ``None`` for a refused frame (counted in
    ``errors`` by reason, kept in ``last_error``) or a frame of another node (counted in
    ``foreign``, not an error: several rigs share the bus). It never raises on bad input.
    """

    def __init__(self, node_id: int | None = None, check_counters: bool = True) -> None:
        self.node_id = node_id
        self.check_counters = check_counters  # False: CRC/length/fields only (fuzz, sniffers)
        self.errors: Counter[Reason] = Counter()
        self.last_error: DecodeError | None = None
        self.received = 0
        self.foreign = 0
        self.counters = CounterCheck()

    @property
    def lost(self) -> int:
        """Frames inferred lost from counter steps of 2..MAX_DELTA_COUNTER."""
        return self.counters.lost

    def feed(self, arbitration_id: int, data: bytes) -> Message | None:
        if self.node_id is not None and (arbitration_id & NODE_MASK) != self.node_id:
            self.foreign += 1
            return None
        try:
            _, msg = decode_can(arbitration_id, data)
        except DecodeError as exc:
            self.errors[exc.reason] += 1
            self.last_error = exc
            return None
        if self.check_counters and msg.COUNTER_CHECKED:
            reason = self.counters.check(arbitration_id, data[1] & 0xF)
            if reason is not None:
                self.errors[reason] += 1
                self.last_error = DecodeError(reason, f"id 0x{arbitration_id:x}")
                return None
        self.received += 1
        return msg
