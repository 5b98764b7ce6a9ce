"""python-can's slcan interface, reading what the port holds in one call.

Why we override python-can (4.6): `slcanBus._read` takes one byte per `serial.read(1)`, and
pyserial's posix read is a `select` plus an `os.read` per call, so a 22-byte frame line costs
22 of each: on this project's 2-vCPU VM, 150 us per frame received (p50, 2,183 frames over
`maglev-hil rig --slcan-pty`, `bus.recv` timed one by one; 55 % of the receive time in
`select` under cProfile), and each 100 ms Status round (six lines) about 1 ms, while the
command for the frame behind them waits. `FastSlcanBus._read` reads everything waiting in
one call, splits it on the terminators and keeps the lines and the unterminated rest for
the next calls: the same lines, in the same order, with the same errors (a line that is not
text raises CanOperationError from `error_check`, as python-can's read does; python-can then
keeps the bad bytes and fails every later line too, this class drops that one line). A
timeout of 0 never waits (python-can's waits for one byte, the port's 1 ms timeout), and
`recv` returns None only when no line is held (python-can's returns None at a line that is
no frame, an adapter's "z" or a BEL, or a frame filtered out, when the time is up): lines
held here are no longer readable on the descriptor, so a reader takes every frame there is
with ``recv(0)`` until None, and selects on the descriptor for more. Everything else
(framing, send, open, close, version queries) is python-can's own.

Used by the CAN transport for ``--interface slcan`` (`open_bus`); measured by
tools/bench_link.py.
"""

from __future__ import annotations

import re
import time
from collections import deque
from typing import Any

from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

#: A line as python-can's `_read` returns it: up to and including a CR (OK) or BEL (error).
_LINE = re.compile(rb"[^\r\a]*[\r\a]")


class FastSlcanBus(slcanBus):
    """`slcanBus` whose reads take every byte waiting at once (module docstring)."""

    def __init__(self, channel: Any, **kwargs: Any) -> None:
        self._lines: deque[bytes] = deque()
        super().__init__(channel, **kwargs)

    def _read(self, timeout: float | None) -> str | None:
        import serial  # python-can's slcan needs pyserial anyway

        lines = self._lines
        with error_check("Could not read from serial device"):
            if lines:
                return lines.popleft().decode()
            deadline = serial.Timeout(timeout)  # type: ignore[arg-type]  # None: no limit
            port = self.serialPortOrig
            while True:
                waiting = port.in_waiting
                if waiting:
                    self._split(port.read(waiting))
                    if lines:
                        return lines.popleft().decode()
                if deadline.expired():  # a timeout of 0 never waits (python-can's waits 1 ms)
                    return None
                # wait for a byte within the port's own timeout, as python-can's read does
                first = port.read(1)
                if first:
                    self._split(first)
                    if lines:
                        return lines.popleft().decode()

    def _recv_internal(self, timeout: float | None) -> tuple[Any, bool]:
        """python-can's, filtered here (BusABC.recv would return None for a line that is no
        frame or a frame filtered out when the time is up): while lines are held, the
        next is taken, since the descriptor no longer shows them."""
        deadline = None if timeout is None else time.monotonic() + timeout
        left = timeout
        while True:
            msg, _ = super()._recv_internal(left)
            if msg is not None and self._matches_filters(msg):
                return msg, True
            if deadline is not None:
                left = max(0.0, deadline - time.monotonic())
                if not left and not self._lines:
                    return None, False

    def _split(self, chunk: bytes) -> None:
        """Append `chunk`; every line it completes to the lines, the rest kept."""
        buf = self._buffer
        buf.extend(chunk)
        end = 0
        for m in _LINE.finditer(buf):
            self._lines.append(m.group())
            end = m.end()
        if end:
            del buf[:end]

    def flush(self) -> None:
        self._lines.clear()
        super().flush()


def open_bus(config: dict[str, Any]) -> FastSlcanBus:
    """The bus for a python-can config already loaded (`can.util.load_config`) whose
    interface is slcan: what `can.Bus` does with it, with this class."""
    kwargs = {k: v for k, v in config.items() if k != "interface"}
    return FastSlcanBus(kwargs.pop("channel", None), **kwargs)
