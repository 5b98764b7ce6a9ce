"""The serial transport: the rig over any pyserial port (firmware_protocol's serial mapping,
COBS + CRC-16, 12 bytes a message).

`--port` takes whatever `serial.serial_for_url` takes: a device path (/dev/ttyUSB0, a pty
that `maglev-hil rig --pty` printed), ``loop://``, ``socket://HOST:PORT``, ``spy://PORT``
(a traffic dump), ``rfc2217://``... The port is opened exclusively (a second host gets a
one-line refusal, not half the bytes), non-blocking, with a write timeout of ten periods
(at least 10 ms: a rig that stops reading is a lost link, not a hung loop), and in
low-latency mode where the driver offers it (Linux ASYNC_LOW_LATENCY: an FTDI adapter's
16 ms latency timer drops to 1 ms; a pty or a URL handler has no such mode, which
`low_latency` reports).

I/O: where the port has a file descriptor (devices, ptys, sockets) the bounded waits are a
`select` on it (a wait of at most `SPIN_S`, the loop's read phase, polls the descriptor
instead: no sleep, no wake-up latency) and a read takes everything queued in one call; URL
handlers without one (``loop://``) are polled every 50 us within the same bound.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import select
import time
from dataclasses import dataclass
from typing import Any

import serial

from maglev_hil.argtypes import bounded_int
from maglev_hil.link.codec import Message, SerialFraming
from maglev_hil.link.opening import open_failure
from maglev_hil.link.serial_rx import READ_MAX, CommandFrame, SerialReader
from maglev_hil.transport.base import LinkLostError, TransportOpenError, one_line
from maglev_hil.transport.factory import BackendFactory, LinkContext, option
from maglev_hil.transport.wire import (
    WireOptions,
    WireTransport,
    add_wire_args,
    driver_bounds,
    real_time_only,
)

#: SPEC §4: 921 600 baud carries 1 kHz with room (13.5 % load); the recommended rate.
DEFAULT_BAUD = 921_600
_POLL_S = 50e-6
#: Waits up to this long (the loop's read phase, half a period at 1 kHz) poll the port
#: instead of sleeping in select: the frame is taken the moment it lands.
SPIN_S = 0.6e-3


class SerialTransport(WireTransport):
    """A rig on one pyserial port (`url`) at `baud`."""

    name = "serial"

    def __init__(self, url: str, baud: int = DEFAULT_BAUD, period_s: float = 1e-3,
                 **kwargs: Any) -> None:
        super().__init__(period_s, **kwargs)
        if not url:
            raise ValueError("serial: a port is needed (--port PATH or URL)")
        self.url = url
        self.baud = baud
        self.where = f"serial {url}"
        self.port: Any = None
        self.low_latency = "not tried"
        self._fd: int | None = None
        self._encode = SerialFraming.encode
        self._reader: SerialReader | None = None
        self._command = CommandFrame()
        self._write_timeout = max(0.010, 10 * period_s)
        self._posix = False

    # -- the link ---------------------------------------------------------------------------
    def _new_decoder(self) -> Any:
        dec = SerialFraming.decoder()
        self._reader = SerialReader(dec, self._on_sensor, self._dispatch)
        return dec

    def _link_open(self) -> None:
        try:
            port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0,
                                         write_timeout=self._write_timeout, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportOpenError(f"{self.where}: cannot open: "
                                     f"{open_failure(exc, self.url)}") from None
        self.port = port
        try:
            port.set_low_latency_mode(True)
            self.low_latency = "on"
        except (AttributeError, NotImplementedError, ValueError, OSError) as exc:
            self.low_latency = f"not offered ({one_line(exc)})"
        try:
            fd = port.fileno()
            self._fd = fd if isinstance(fd, int) else None
        except (AttributeError, OSError, ValueError, serial.SerialException):
            self._fd = None
        self._posix = isinstance(port, serial.Serial) and type(port).read is serial.Serial.read
        with contextlib.suppress(serial.SerialException, OSError):
            port.reset_input_buffer()

    def _link_close(self) -> None:
        port, self.port, self._fd = self.port, None, None
        if port is not None:
            with contextlib.suppress(Exception):  # closing a dead port: nothing to save
                port.close()

    def _link_send(self, msg: Message) -> None:
        port = self.port
        if port is None:
            raise LinkLostError(f"{self.where}: port is closed")
        self._put(self._encode(msg, self.codec.session))

    def _link_command(self, answers_seq: int, upper_v: float, lower_v: float,
                      enable: bool) -> None:
        if self.port is None:
            raise LinkLostError(f"{self.where}: port is closed")
        self._put(self.codec.coil_frame(self._command, answers_seq, upper_v, lower_v, enable))

    def _put(self, data: bytes | bytearray) -> None:
        port = self.port
        try:
            if self._posix and self._fd is not None:
                self._write_fd(self._fd, data)
                return
            n = port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise self._lost("write", exc) from None
        if n is not None and n != len(data):
            raise LinkLostError(f"{self.where}: write cut short ({n} of {len(data)} bytes)")

    def _write_fd(self, fd: int, data: bytes | bytearray) -> None:
        """All of data, waiting for room at most the write timeout (a stall while writing
        is not a lost link; a port that takes nothing for that long is)."""
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            n = 0
        if n == len(data):
            return
        end = time.monotonic() + self._write_timeout
        view = memoryview(data)[n:]
        while view:
            left = end - time.monotonic()
            if left <= 0 or not select.select((), (fd,), (), left)[1]:
                raise LinkLostError(f"{self.where}: the port took no data for "
                                    f"{self._write_timeout * 1e3:g} ms")
            try:
                view = view[os.write(fd, view):]
            except BlockingIOError:
                continue

    def _link_poll(self, timeout_s: float) -> int:
        reader = self._reader
        assert reader is not None  # made with the decoder, before the port opens
        n = self._read(reader, timeout_s)
        return reader.scan(n, time.monotonic_ns()) if n else 0

    def _take(self, reader: SerialReader, fd: int) -> int:
        """Read what the descriptor holds into the reader's buffer (readable: something is
        there, or the other end is gone)."""
        n = reader.read_fd(fd)
        if not n:
            raise LinkLostError(f"{self.where}: the port hung up (rig gone?)")
        return n

    def _spin(self, reader: SerialReader, fd: int, timeout_s: float) -> int:
        """Poll the descriptor until something comes or timeout_s is over: a short wait (the
        loop's read phase) is not worth a sleep and the wake-up after it."""
        end = time.monotonic_ns() + int(timeout_s * 1e9)
        poll, clock, fds, none = select.select, time.monotonic_ns, (fd,), ()
        while not poll(fds, none, none, 0.0)[0]:  # (a tty read can return b"" for "nothing")
            if clock() >= end:
                return 0
        return self._take(reader, fd)

    def _read(self, reader: SerialReader, timeout_s: float) -> int:
        """Bytes arrived within timeout_s (at once if something is queued), put into the
        reader's buffer; how many."""
        fd, port = self._fd, self.port
        if port is None:
            raise LinkLostError(f"{self.where}: port is closed")
        try:
            if fd is not None and self._posix and 0.0 < timeout_s <= SPIN_S:
                return self._spin(reader, fd, timeout_s)
            if fd is not None:
                if not select.select((fd,), (), (), max(0.0, timeout_s))[0]:
                    return 0
                if self._posix:
                    return self._take(reader, fd)
                return reader.put(port.read(READ_MAX))
            end = time.monotonic() + timeout_s
            while True:
                data = port.read(READ_MAX)
                if data or time.monotonic() >= end:
                    return reader.put(data)
                time.sleep(_POLL_S)
        except BlockingIOError:
            return 0
        except (serial.SerialException, OSError) as exc:
            raise self._lost("read", exc) from None

    def _lost(self, what: str, exc: BaseException) -> LinkLostError:
        """The one line of a failed read or write: EIO on a tty is its other end gone (a
        pty whose rig process died), whichever of the two meets it first."""
        if isinstance(exc, OSError) and exc.errno == errno.EIO:
            return LinkLostError(f"{self.where}: the port hung up (rig gone?)")
        return LinkLostError(f"{self.where}: {what} failed: {one_line(exc)}")


@dataclass(frozen=True)
class SerialOptions(WireOptions):
    """The serial backend's options (`SerialTransport`'s arguments of the same meaning)."""

    port: str | None = option("--port")
    baud: int = option("--baud", DEFAULT_BAUD)


class SerialFactory(BackendFactory):
    """A serial rig from the command line (moteus's transport_factory shape)."""

    name = "serial"
    options = SerialOptions

    @classmethod
    def add_args(cls, parser: argparse.ArgumentParser) -> None:
        group = cls.group(parser)
        group.add_argument("--port", metavar="PORT", default=argparse.SUPPRESS,
                           help="the rig's serial port: a device path, a pty, or a pyserial "
                                "URL (loop://, socket://HOST:PORT, spy://PORT, ...)")
        group.add_argument("--baud", metavar="B", type=bounded_int(1),
                           default=argparse.SUPPRESS,
                           help=f"baud rate (default: {DEFAULT_BAUD}; ignored by ptys and "
                                "URL handlers)")
        add_wire_args(parser)

    @classmethod
    def create(cls, options: SerialOptions, context: LinkContext) -> SerialTransport:
        real_time_only("serial", context)
        if not options.port:
            raise ValueError("--transport serial needs --port PATH or URL")
        return SerialTransport(options.port, options.baud, context.period_s,
                               watchdog_ms=options.watchdog_ms,
                               command_limits_v=driver_bounds(context.plant),
                               plant=context.plant, reply_timeout_ms=options.reply_timeout_ms)
