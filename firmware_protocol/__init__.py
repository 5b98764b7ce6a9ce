"""Wire protocol between the maglev rig firmware and the host: SensorFrame, CoilCommand,
Status, Control, over classic CAN (E2E-protected 8-byte payloads) or serial (COBS + CRC-16).

Self-contained on purpose: nothing here imports ``maglev_hil``, so the firmware side needs
only SPEC.md, ``c/`` and ``vectors.json``.
"""

from .can_mapping import (
    CAN_PAYLOAD_LEN,
    MAX_NODE_ID,
    CanDecoder,
    can_id,
    decode_can,
    encode_can,
    split_can_id,
)
from .errors import DecodeError, FieldRangeError, ProtocolError, ProtocolVersionError, Reason
from .handshake import check_version_reply, make_version_request
from .messages import (
    MESSAGE_CLASSES,
    POSITION_MAX_UM,
    POSITION_RESOLUTION_M,
    PROTOCOL_VERSION_MAJOR,
    PROTOCOL_VERSION_MINOR,
    VOLTAGE_RESOLUTION_V,
    WATCHDOG_DEFAULT_MS,
    CoilCommand,
    Control,
    ControlReply,
    Fault,
    Message,
    MsgType,
    Opcode,
    Result,
    RigState,
    SensorFrame,
    SensorStatus,
    StatusFrameErrors,
    StatusSequenceErrors,
    StatusSummary,
    StatusVersion,
)
from .sequence import MAX_DELTA_COUNTER, CounterCheck
from .serial_mapping import WIRE_LEN, StreamDecoder, decode_serial_frame, encode_serial

__all__ = [
    "CAN_PAYLOAD_LEN",
    "MAX_DELTA_COUNTER",
    "MAX_NODE_ID",
    "MESSAGE_CLASSES",
    "POSITION_MAX_UM",
    "POSITION_RESOLUTION_M",
    "PROTOCOL_VERSION_MAJOR",
    "PROTOCOL_VERSION_MINOR",
    "VOLTAGE_RESOLUTION_V",
    "WATCHDOG_DEFAULT_MS",
    "WIRE_LEN",
    "CanDecoder",
    "CoilCommand",
    "Control",
    "ControlReply",
    "CounterCheck",
    "DecodeError",
    "Fault",
    "FieldRangeError",
    "Message",
    "MsgType",
    "Opcode",
    "ProtocolError",
    "ProtocolVersionError",
    "Reason",
    "Result",
    "RigState",
    "SensorFrame",
    "SensorStatus",
    "StatusFrameErrors",
    "StatusSequenceErrors",
    "StatusSummary",
    "StatusVersion",
    "StreamDecoder",
    "can_id",
    "check_version_reply",
    "decode_can",
    "decode_serial_frame",
    "encode_can",
    "encode_serial",
    "make_version_request",
    "split_can_id",
]
