"""The connect-time version handshake (GetVersion), host side.

The host sends ``Control(GET_VERSION, arg=major << 8 | minor)``; the rig answers with its own
version in ``value`` and ``Result.VERSION_MISMATCH`` if the majors differ (and then refuses
Arm). The host refuses too, whatever the rig says, so a rig with a buggy check cannot slip
through. The layouts of GetVersion and its reply are frozen across major versions.
"""

from __future__ import annotations

from .errors import ProtocolError, ProtocolVersionError
from .messages import (
    PROTOCOL_VERSION_MAJOR,
    PROTOCOL_VERSION_MINOR,
    Control,
    ControlReply,
    Opcode,
    Result,
)


def make_version_request(counter: int = 0) -> Control:
    """The GetVersion request carrying this codec's protocol version."""
    version = PROTOCOL_VERSION_MAJOR << 8 | PROTOCOL_VERSION_MINOR
    return Control(counter, Opcode.GET_VERSION, version)


def check_version_reply(reply: ControlReply) -> tuple[int, int]:
    """The rig's ``(major, minor)``; raises ProtocolVersionError on a major mismatch."""
    if reply.opcode != Opcode.GET_VERSION:
        raise ProtocolError(f"expected a GetVersion reply, got opcode {reply.opcode}")
    remote = (reply.value >> 8, reply.value & 0xFF)
    local = (PROTOCOL_VERSION_MAJOR, PROTOCOL_VERSION_MINOR)
    if remote[0] != local[0] or reply.result == Result.VERSION_MISMATCH:
        raise ProtocolVersionError(local, remote)
    if reply.result != Result.OK:
        raise ProtocolError(f"GetVersion refused: {Result(reply.result).name}")
    return remote
