"""Why a port or bus did not open, in one line, for the host's backends and the rig process
alike (both open pyserial ports and python-can buses)."""

from __future__ import annotations

import os
import re

#: What to do when an interface's bus cannot be opened: its own error ("[Errno 97] Address
#: family not supported by protocol") does not say.
OPEN_HINTS = {
    "socketcan": "socketcan needs a Linux CAN netdevice such as can0 or vcan0, up: see `ip "
                 "link`; without one use --interface slcan (a serial CAN adapter, or "
                 "`maglev-hil rig --slcan-pty`) or python-can's virtual",
    "slcan": "slcan needs the serial port of a CAN adapter as --channel, e.g. /dev/ttyACM0 "
             "or the pty `maglev-hil rig --slcan-pty` prints",
}


def open_failure(exc: BaseException, port: str) -> str:
    """Why a port or bus did not open, for a line that names it already: pyserial (also
    under python-can's slcan) repeats the port and the errno ("[Errno 2] could not open
    port P: [Errno 2] No such file or directory: 'P'"), which the line would show thrice."""
    errno = getattr(exc, "errno", None)
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(errno, int) and errno > 0:
        reason = os.strerror(errno)
        if "exclusively lock" in text:
            return f"another process holds its exclusive lock ({reason})"
        return reason
    prefix, errno_text = f"could not open port {port}: ".lower(), re.compile(r"^\[Errno \d+\] ")
    text = errno_text.sub("", text)
    if text.lower().startswith(prefix):
        text = errno_text.sub("", text[len(prefix):])
    return text.removesuffix(f": '{port}'")
