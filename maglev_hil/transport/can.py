"""The CAN transport: the rig on any python-can bus (firmware_protocol's CAN mapping: classic
frames, 11-bit ids of one node, E2E-protected 8-byte payloads).

Configured the python-can way, by python-can's own loader (`can.util.load_config`): what the
command line gives (`--interface`, `--channel`, `--bitrate`, `--bus-kwargs K=V ...`, as
python-can's own tools spell them) wins over the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
``CAN_BITRATE`` / ``CAN_CONFIG`` environment variables, which win over the config file
(``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``, or `--can-config FILE`);
`--can-context` picks a section of that file and a ``_CONTEXT`` suffix of the variables.
Any interface python-can supports works: socketcan on a rig, ``slcan`` on a serial CAN adapter
(or `maglev-hil rig --slcan-pty`), ``virtual`` inside one process. slcan goes through
`transport.slcan_fast.FastSlcanBus`, python-can's own class with a read that takes a whole
chunk at once instead of a byte per call (the figures are in that module).

The bus gets id filters for this node's rig-to-host messages, so other nodes' traffic and
other hosts' commands never reach the decoder. Extended-id and remote frames are refused
(counted as ``unknown_type``); a frame the interface itself cannot parse (a corrupted slcan
line) is counted as ``interface``.

I/O: where the bus has a file descriptor (socketcan, slcan) the bounded waits are a `select`
on it and frames are taken while it stays readable and the time lasts (once a message is in
hand); otherwise `recv` with the time left.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import select
import time
from dataclasses import dataclass
from typing import Any

import can
from can.util import cast_from_string, load_config

from maglev_hil.argtypes import bounded_int
from maglev_hil.link.codec import HOST_RECEIVES, CanFraming, Message
from maglev_hil.link.opening import OPEN_HINTS, open_failure
from maglev_hil.transport.base import LinkLostError, TransportOpenError, one_line
from maglev_hil.transport.factory import BackendFactory, LinkContext, option
from maglev_hil.transport.wire import (
    WireOptions,
    WireTransport,
    add_wire_args,
    driver_bounds,
    real_time_only,
)

DEFAULT_NODE = 1
#: Frames taken per readable wake-up at most (7 per ms at 1 kHz: a flood's guard).
_DRAIN_MAX = 256
_KWARG = re.compile(r"([_a-zA-Z][_a-zA-Z0-9]*)=(\S*)")


def bus_kwarg(text: str) -> tuple[str, Any]:
    """argparse type of one ``--bus-kwargs`` item, as python-can's CLI parses it."""
    m = _KWARG.fullmatch(text)
    if m is None:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text[:40]!r}")
    return m[1], cast_from_string(m[2])


class CanTransport(WireTransport):
    """A rig, node `node`, on the python-can bus that `config` (given keys; the rest from
    python-can's loader) describes."""

    name = "can"

    def __init__(self, config: dict[str, Any] | None = None, node: int = DEFAULT_NODE,
                 period_s: float = 1e-3, config_path: str | None = None,
                 context: str | None = None, **kwargs: Any) -> None:
        super().__init__(period_s, **kwargs)
        self.framing = CanFraming(node)
        self.node = node
        self.given = {k: v for k, v in (config or {}).items() if v is not None}
        self.config_path, self.context = config_path, context
        self.config: dict[str, Any] = {}
        self.bus: Any = None
        self.where = f"can node {node}"
        self._fd: int | None = None
        self._encode = self.framing.encode
        self._v1 = self.framing.v1_detector()
        # pyserial (slcan) fails a write that took longer than its timeout, even when it
        # completed: only a stall that long counts as a lost link
        self._send_timeout = max(0.050, 10 * period_s)

    # -- the link ---------------------------------------------------------------------------
    def _new_decoder(self) -> Any:
        self._v1 = self.framing.v1_detector()
        return self.framing.decoder()

    def _no_reply_hint(self) -> str | None:
        err = self._v1.error()  # the frames refused came from a protocol 1.x node
        return None if err is None else str(err)

    def _link_open(self) -> None:
        try:
            config = dict(load_config(path=self.config_path, config=dict(self.given),
                                      context=self.context))
        except can.CanInterfaceNotImplementedError as exc:
            if '"None"' in str(exc):  # no source named one
                config = {}
            else:
                raise TransportOpenError(f"can: {one_line(exc)}") from None
        except (can.CanError, ValueError, TypeError, OSError) as exc:
            raise TransportOpenError(f"can: bad configuration: {one_line(exc)}") from None
        if not config.get("interface"):
            raise TransportOpenError("can: no interface: give --interface, set CAN_INTERFACE, "
                                     "or name one in a python-can config file")
        config["can_filters"] = self.framing.filters(HOST_RECEIVES)
        config.setdefault("receive_own_messages", False)
        self.config = config
        self.where = f"can {config['interface']}:{config.get('channel')} node {self.node}"
        try:
            self.bus = bus = _open_bus(config)
        except Exception as exc:  # noqa: BLE001 - interfaces raise anything; one line
            why = open_failure(exc, str(config.get("channel")))
            hint = OPEN_HINTS.get(str(config["interface"]))
            raise TransportOpenError(f"{self.where}: cannot open the bus: {why}"
                                     + (f"; {hint}" if hint else "")) from None
        try:
            fd = bus.fileno()
            self._fd = fd if isinstance(fd, int) and fd >= 0 else None
        except Exception:  # noqa: BLE001 - NotImplementedError, CanOperationError, ...
            self._fd = None

    def _link_close(self) -> None:
        bus, self.bus, self._fd = self.bus, None, None
        if bus is not None:
            with contextlib.suppress(Exception):  # a dead adapter: nothing to save
                bus.shutdown()

    def _link_send(self, msg: Message) -> None:
        bus = self.bus
        if bus is None:
            raise LinkLostError(f"{self.where}: the bus is closed")
        arb, data = self._encode(msg, self.codec.session)
        try:
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False),
                     timeout=self._send_timeout)
        except (can.CanError, OSError, ValueError) as exc:
            raise LinkLostError(f"{self.where}: send failed: {one_line(exc)}") from None

    def _link_poll(self, timeout_s: float) -> int:
        bus = self.bus
        if bus is None:
            raise LinkLostError(f"{self.where}: the bus is closed")
        out: list[Message] = []
        dec = self._decoder
        fd = self._fd
        try:
            if fd is not None:
                # frames while the descriptor stays readable, until the time is up (an
                # interface that parses slowly must not run the read past its deadline:
                # what is left waits for the next read)
                end = time.monotonic() + max(0.0, timeout_s)
                wait = max(0.0, timeout_s)
                while select.select((fd,), (), (), wait)[0]:
                    # every frame the bus holds: slcan_fast keeps the lines of a chunk,
                    # which the descriptor no longer shows (at most _DRAIN_MAX: a flood)
                    n = 0
                    while n < _DRAIN_MAX and self._take(bus.recv, 0.0, dec, out):
                        n += 1
                    left = end - time.monotonic()
                    if out and left <= 0.0:
                        break
                    wait = 0.0 if out else max(0.0, left)  # then only what is there now
            else:
                end = time.monotonic() + max(0.0, timeout_s)
                wait = max(0.0, timeout_s)
                while self._take(bus.recv, wait, dec, out):
                    wait = 0.0
                    if time.monotonic() > end + 0.001:
                        break
        except (can.CanError, OSError) as exc:
            raise LinkLostError(f"{self.where}: receive failed: {one_line(exc)}") from None
        if out:  # python-can's Message and the decoder's objects: per frame, theirs
            now = time.monotonic_ns()
            for m in out:
                self._dispatch(m, now)
        return len(out)

    def _take(self, recv: Any, timeout: float, dec: Any, out: list[Message]) -> bool:
        """One frame from the bus into `out` (if it decodes; a refused one is shown to the
        1.x detector); False if none came."""
        try:
            frame = recv(timeout)
        except (ValueError, IndexError):  # the interface could not parse what it got
            self.stats.bad("interface")
            return True
        if frame is None:
            return False
        if frame.is_error_frame:
            self.stats.bad("error_frame")
            return True
        if frame.is_fd:
            self.stats.bad("bad_length")
            return True
        errors = dec.errors.total()
        data = bytes(frame.data)
        msg = dec.feed(frame.arbitration_id, data, time.monotonic_ns(),
                       is_extended_id=frame.is_extended_id,
                       is_remote_frame=frame.is_remote_frame)
        if msg is not None:
            out.append(msg)
        elif dec.errors.total() != errors:
            self._v1.feed(frame.arbitration_id, data, is_extended_id=frame.is_extended_id,
                          is_remote_frame=frame.is_remote_frame)
        return True


def _open_bus(config: dict[str, Any]) -> Any:
    """`can.Bus` of the loaded config; slcan through our subclass that reads a whole chunk
    at once (python-can's reads byte by byte: transport/slcan_fast.py, with the figures)."""
    if config.get("interface") == "slcan":
        from maglev_hil.transport.slcan_fast import open_bus

        return open_bus(config)
    return can.Bus(**config)


@dataclass(frozen=True)
class CanOptions(WireOptions):
    """The CAN backend's options: what python-can's loader is given (`interface`,
    `channel`, `bitrate`, `bus_kwargs`; the rest from its environment variables and config
    file) and the rig's node (`CanTransport`'s arguments)."""

    interface: str | None = option("--interface")
    channel: str | None = option("--channel")
    bitrate: int | None = option("--bitrate")
    node: int = option("--node", DEFAULT_NODE)
    bus_kwargs: tuple[tuple[str, Any], ...] = option("--bus-kwargs", ())
    can_config: str | None = option("--can-config")
    can_context: str | None = option("--can-context")


class CanFactory(BackendFactory):
    """A CAN rig from the command line (moteus's transport_factory shape)."""

    name = "can"
    options = CanOptions

    @classmethod
    def add_args(cls, parser: argparse.ArgumentParser) -> None:
        group = cls.group(parser)
        off = argparse.SUPPRESS  # the defaults are CanOptions' (transport.factory)
        group.add_argument("--interface", metavar="I", default=off,
                           help="python-can interface (socketcan, slcan, virtual, pcan, ...; "
                                "default: CAN_INTERFACE or the python-can config file)")
        group.add_argument("--channel", metavar="C", default=off,
                           help="python-can channel (can0, /dev/ttyACM0, ...; default: "
                                "CAN_CHANNEL or the config file)")
        group.add_argument("--bitrate", metavar="B", type=bounded_int(1), default=off,
                           help="bit rate (default: CAN_BITRATE, the config file or the "
                                "interface's own)")
        group.add_argument("--node", metavar="N", type=bounded_int(0, 63), default=off,
                           help=f"the rig's node id (default: {DEFAULT_NODE})")
        group.add_argument("--bus-kwargs", metavar="K=V", nargs="+", type=bus_kwarg,
                           default=off, help="more keyword arguments for can.Bus, as in "
                                             "python-can's tools (e.g. sleep_after_open=0)")
        group.add_argument("--can-config", metavar="FILE", default=off,
                           help="python-can config file (default: python-can's own search)")
        group.add_argument("--can-context", metavar="NAME", default=off,
                           help="python-can config context: that section of the file and "
                                "CAN_*_NAME variables")
        add_wire_args(parser)

    @classmethod
    def create(cls, options: CanOptions, context: LinkContext) -> CanTransport:
        real_time_only("can", context)
        given: dict[str, Any] = {"interface": options.interface, "channel": options.channel,
                                 "bitrate": options.bitrate}
        given.update(dict(options.bus_kwargs))
        return CanTransport(given, options.node, context.period_s, options.can_config,
                            options.can_context, watchdog_ms=options.watchdog_ms,
                            command_limits_v=driver_bounds(context.plant),
                            plant=context.plant, reply_timeout_ms=options.reply_timeout_ms)
