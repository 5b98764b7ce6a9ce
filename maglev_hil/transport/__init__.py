"""Transports by name, from a lazy registry (python-can's BACKENDS): a backend's module is
imported only when it is used, so a missing optional dependency of one backend (pyserial,
python-can) cannot break the others. An unknown name and a failed import are different errors.
Each name gives the backend's factory (`transport.factory`): its options and how it is built.
"""

from __future__ import annotations

import importlib

from maglev_hil.transport.base import (
    PROTOCOL_VERSION,
    DriveCommand,
    LinkLostError,
    LinkTraits,
    RigInfo,
    SensorSample,
    Transport,
    TransportClosedError,
    TransportError,
    TransportOpenError,
    TransportReport,
    make_drive,
)
from maglev_hil.transport.factory import BackendFactory, LinkContext

#: name -> (module, factory class).
BACKENDS: dict[str, tuple[str, str]] = {
    "virtual": ("maglev_hil.transport.virtual", "VirtualFactory"),
    "serial": ("maglev_hil.transport.serial", "SerialFactory"),
    "can": ("maglev_hil.transport.can", "CanFactory"),
}


class UnknownTransportError(ValueError):
    """No backend of that name: a usage error (exit status 2)."""


def transport_factory(name: str) -> type[BackendFactory]:
    """The factory of the backend registered as `name`."""
    try:
        module_name, class_name = BACKENDS[name]
    except KeyError:
        raise UnknownTransportError(
            f"unknown transport {name!r} (available: {', '.join(sorted(BACKENDS))})") from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise TransportError(f"transport {name!r} cannot be loaded: {exc}") from exc
    factory: type[BackendFactory] = getattr(module, class_name)
    return factory


def create_transport(name: str, options: object, context: LinkContext) -> Transport:
    """The backend `name` built from its options (not yet opened)."""
    return transport_factory(name).create(options, context)


__all__ = [
    "BACKENDS",
    "PROTOCOL_VERSION",
    "BackendFactory",
    "DriveCommand",
    "LinkContext",
    "LinkLostError",
    "LinkTraits",
    "RigInfo",
    "SensorSample",
    "Transport",
    "TransportClosedError",
    "TransportError",
    "TransportOpenError",
    "TransportReport",
    "UnknownTransportError",
    "create_transport",
    "make_drive",
    "transport_factory",
]
