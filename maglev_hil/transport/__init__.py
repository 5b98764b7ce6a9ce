"""Transports by name, from a lazy registry (python-can's BACKENDS): a backend's module is
imported only when it is used, so a missing optional dependency of one backend (pyserial,
python-can) cannot break the others. An unknown name and a failed import are different errors.
"""

from __future__ import annotations

import importlib

from maglev_hil.transport.base import (
    PROTOCOL_VERSION,
    DriveCommand,
    LinkLostError,
    RigInfo,
    SensorSample,
    Transport,
    TransportClosedError,
    TransportError,
    TransportOpenError,
    TransportOptions,
    make_drive,
)

#: name -> (module, class).
BACKENDS: dict[str, tuple[str, str]] = {
    "virtual": ("maglev_hil.transport.virtual", "VirtualTransport"),
    "serial": ("maglev_hil.transport.serial", "SerialTransport"),
    "can": ("maglev_hil.transport.can", "CanTransport"),
}


class UnknownTransportError(ValueError):
    """No backend of that name: a usage error (exit status 2)."""


def transport_class(name: str) -> type[Transport]:
    """The backend class registered as `name`."""
    try:
        module_name, class_name = BACKENDS[name]
    except KeyError:
        raise UnknownTransportError(
            f"unknown transport {name!r} (available: {', '.join(sorted(BACKENDS))})") from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise TransportError(f"transport {name!r} cannot be loaded: {exc}") from exc
    return getattr(module, class_name)


def create_transport(name: str, options: TransportOptions) -> Transport:
    """A backend built from `options` (not yet opened)."""
    return transport_class(name).from_options(options)


__all__ = [
    "BACKENDS",
    "PROTOCOL_VERSION",
    "DriveCommand",
    "RigInfo",
    "SensorSample",
    "Transport",
    "LinkLostError",
    "TransportClosedError",
    "TransportError",
    "TransportOpenError",
    "TransportOptions",
    "UnknownTransportError",
    "create_transport",
    "make_drive",
    "transport_class",
]
