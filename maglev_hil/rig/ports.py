"""The rig process's ends of a link: a byte stream (a pty pair or any pyserial port), a slcan
adapter emulated on ptys, or any python-can bus.

Every port decodes what it receives (`receive`: the messages readable now, never blocking;
refusals counted in `errors` by reason) and sends messages through `LinkFaults` (`send`;
delayed units go out with `flush`). `fileno()` is what the rig process waits on (None: poll).
A unit is one encoded message: a serial frame's 12 bytes, or one CAN frame.

Writes never block the rig: a unit that does not fit (no host reading a pty) is dropped
whole and counted in `unsent`, so framing is never cut.
"""

from __future__ import annotations

import contextlib
import errno
import os
import pty
import time
import tty
from abc import ABC, abstractmethod
from collections import Counter
from typing import Any

from firmware_protocol.can_mapping import CanDecoder
from firmware_protocol.serial_mapping import StreamDecoder
from maglev_hil.link.codec import (
    RIG_RECEIVES,
    CanFraming,
    Message,
    Reason,
    SerialFraming,
)
from maglev_hil.link.opening import OPEN_HINTS, open_failure
from maglev_hil.rig.linkfaults import LinkFaults
from maglev_hil.rig.slcan import CanFrame, SlcanChannel

_READ_MAX = 4096


class PortError(RuntimeError):
    """The port could not be opened or failed (one line)."""


class RigPort(ABC):
    """One link of the rig process."""

    name = "port"
    path: str | None = None  # what the host opens (a pty's path), where that applies
    _decoder: StreamDecoder | CanDecoder  # set by each port; `set_session` tells it the session

    def __init__(self, faults: LinkFaults | None = None) -> None:
        self.faults = faults if faults is not None else LinkFaults()
        self.errors: Counter[Reason] = Counter()
        self.unsent = 0  # units dropped because the other end was not reading
        self.units_out = 0

    @abstractmethod
    def fileno(self) -> int | None: ...

    def filenos(self) -> list[int]:
        """Every descriptor to wait on (none: the rig process polls)."""
        fd = self.fileno()
        return [] if fd is None else [fd]

    @abstractmethod
    def receive(self) -> list[Message]: ...

    @abstractmethod
    def _encode(self, msg: Message) -> Any: ...

    @abstractmethod
    def _write(self, unit: Any) -> bool:
        """Write one unit whole, or not at all (False)."""

    def close(self) -> None:  # noqa: B027 - most ports have something to release
        pass

    def set_session(self, session: int) -> None:
        """The session whose CoilCommands the decoder lets through (0: none)."""
        self._decoder.session = session

    def send(self, msgs: list[Message], now_ns: int) -> list[bool]:
        """Send each message (through the faults); for each, whether it went out now."""
        apply = self.faults.apply
        went = []
        for m in msgs:
            ok = False
            for unit in apply(self._encode(m), now_ns):
                ok = self._put(unit) or ok
            went.append(ok)
        return went

    def flush(self, now_ns: int) -> None:
        """Send the delayed units that are due."""
        for unit in self.faults.pop_due(now_ns):
            self._put(unit)

    def _put(self, unit: Any) -> bool:
        if self._write(unit):
            self.units_out += 1
            return True
        self.unsent += 1
        return False

    def summary(self) -> dict[str, Any]:
        return {"port": self.name, "units_out": self.units_out, "unsent": self.unsent,
                "faults": vars(self.faults.counts).copy()}


def _write_whole(fd: int, data: bytes) -> bool:
    try:
        n = os.write(fd, data)
    except BlockingIOError:
        return False
    except OSError as exc:
        if exc.errno in (errno.EIO, errno.EAGAIN):
            return False
        raise
    return n == len(data)  # a pty takes a small write whole or not at all


def open_pty() -> tuple[int, int, str]:
    """(master fd, slave fd, slave path) of a new raw pty pair; the master non-blocking.
    The rig keeps the slave open too, so a host closing its end never hangs the pair up."""
    master, slave = pty.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class SerialPort(RigPort):
    """The serial mapping on a new pty pair (`url` None: `path` is the host's end) or on a
    pyserial port or URL."""

    def __init__(self, url: str | None = None, baud: int = 921_600,
                 faults: LinkFaults | None = None) -> None:
        super().__init__(faults)
        self._decoder: StreamDecoder = SerialFraming.decoder()
        self.errors = self._decoder.errors
        self._port: Any = None
        self._fd: int | None = None
        self._slave: int | None = None
        if url is None:
            self._fd, self._slave, self.path = open_pty()
            self.name = f"pty {self.path}"
            return
        import serial

        try:
            self._port = serial.serial_for_url(url, baudrate=baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PortError(f"cannot open {url}: {open_failure(exc, url)}") from None
        self.name = f"serial {url}"
        try:
            self._fd = self._port.fileno()
        except (OSError, ValueError, AttributeError):
            self._fd = None

    def _encode(self, msg: Message) -> bytes:
        return SerialFraming.encode(msg)

    def fileno(self) -> int | None:
        return self._fd

    def receive(self) -> list[Message]:
        if self._port is not None:
            data = self._port.read(_READ_MAX)
        else:
            try:
                data = os.read(self._fd, _READ_MAX)  # type: ignore[arg-type]
            except (BlockingIOError, InterruptedError):
                return []
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return []
                raise
        return self._decoder.feed(data, time.monotonic_ns()) if data else []

    def _write(self, unit: bytes) -> bool:
        if self._port is not None:
            try:
                return self._port.write(unit) == len(unit)
            except Exception:  # noqa: BLE001 - a full or dead port: the unit is not sent
                return False
        return _write_whole(self._fd, unit)  # type: ignore[arg-type]

    def close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.close()
            return
        for fd in (self._fd, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._fd = self._slave = None


class SlcanPort(RigPort):
    """A CAN bus with the rig's `node` on it and `hosts` slcan adapters, each on its own pty
    (`paths`): a frame one adapter's host transmits reaches the rig and every other adapter,
    as on a bus; the rig's frames reach every adapter."""

    def __init__(self, node: int = 1, hosts: int = 1, faults: LinkFaults | None = None) -> None:
        super().__init__(faults)
        self.framing = CanFraming(node)
        self._decoder: CanDecoder = self.framing.decoder()
        self.errors = self._decoder.errors
        self._rig_ids = frozenset(self.framing.ids(RIG_RECEIVES))
        self._ptys = [open_pty() for _ in range(hosts)]
        self._channels = [SlcanChannel(f"MGLV{i}") for i in range(hosts)]
        self.paths = [p[2] for p in self._ptys]
        self.path = self.paths[0]
        self.name = "slcan " + ", ".join(self.paths)
        self._ready: list[int] = []

    def fileno(self) -> int | None:
        return self._ptys[0][0]

    def filenos(self) -> list[int]:
        return [p[0] for p in self._ptys]

    def _encode(self, msg: Message) -> tuple[int, bytes]:
        return self.framing.encode(msg)

    def receive(self) -> list[Message]:
        out: list[Message] = []
        for i, (fd, _, _) in enumerate(self._ptys):
            try:
                data = os.read(fd, _READ_MAX)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as exc:
                if exc.errno == errno.EIO:
                    continue
                raise
            if not data:
                continue
            reply, frames = self._channels[i].feed(data)
            if reply:
                _write_whole(fd, reply)
            for f in frames:
                self._bus(f, origin=i, out=out)
        return out

    def _bus(self, f: CanFrame, origin: int, out: list[Message]) -> None:
        """A frame a host transmitted: to the other adapters, and to the rig's node."""
        for j, (fd, _, _) in enumerate(self._ptys):
            if j != origin:
                line = self._channels[j].deliver(f)
                if line:
                    _write_whole(fd, line)
        if f.arbitration_id in self._rig_ids or f.extended or f.remote:
            msg = self._decoder.feed(f.arbitration_id, f.data, time.monotonic_ns(),
                                     is_extended_id=f.extended, is_remote_frame=f.remote)
            if msg is not None:
                out.append(msg)

    def _write(self, unit: tuple[int, bytes]) -> bool:
        frame = CanFrame(unit[0], unit[1])
        ok = False
        for (fd, _, _), ch in zip(self._ptys, self._channels, strict=True):
            line = ch.deliver(frame)
            if line and _write_whole(fd, line):
                ok = True
        return ok

    def close(self) -> None:
        for m, s, _ in self._ptys:
            for fd in (m, s):
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._ptys = []


class CanBusPort(RigPort):
    """The rig's node on a python-can bus (`config`: python-can's, completed by its loader)."""

    def __init__(self, config: dict[str, Any], node: int = 1,
                 faults: LinkFaults | None = None) -> None:
        super().__init__(faults)
        import can
        from can.util import load_config

        self._can = can
        self.framing = CanFraming(node)
        self._decoder: CanDecoder = self.framing.decoder()
        self.errors = self._decoder.errors
        try:
            cfg = dict(load_config(config={k: v for k, v in config.items() if v is not None}))
            cfg["can_filters"] = self.framing.filters(RIG_RECEIVES)
            cfg.setdefault("receive_own_messages", False)
            self.bus = can.Bus(**cfg)
        except Exception as exc:  # noqa: BLE001 - interfaces raise anything; one line
            hint = OPEN_HINTS.get(str(config.get("interface")))
            raise PortError(f"cannot open the CAN bus: "
                            f"{open_failure(exc, str(config.get('channel')))}"
                            + (f"; {hint}" if hint else "")) from None
        self.name = f"can {cfg.get('interface')}:{cfg.get('channel')} node {node}"
        try:
            fd = self.bus.fileno()
            self._fd = fd if isinstance(fd, int) and fd >= 0 else None
        except Exception:  # noqa: BLE001
            self._fd = None

    def fileno(self) -> int | None:
        return self._fd

    def _encode(self, msg: Message) -> tuple[int, bytes]:
        return self.framing.encode(msg)

    def receive(self) -> list[Message]:
        out: list[Message] = []
        recv, feed = self.bus.recv, self._decoder.feed
        while True:
            f = recv(0.0)
            if f is None:
                return out
            msg = feed(f.arbitration_id, bytes(f.data), time.monotonic_ns(),
                       is_extended_id=f.is_extended_id, is_remote_frame=f.is_remote_frame)
            if msg is not None:
                out.append(msg)

    def _write(self, unit: tuple[int, bytes]) -> bool:
        try:
            self.bus.send(self._can.Message(arbitration_id=unit[0], data=unit[1],
                                            is_extended_id=False), timeout=0.0005)
        except Exception:  # noqa: BLE001 - a full or dead bus: the unit is not sent
            return False
        return True

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.bus.shutdown()
