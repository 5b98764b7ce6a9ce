"""Backend factories, in the shape of moteus's ``transport_factory``: each backend owns a
frozen options dataclass and a factory with ``add_args(parser)``, ``from_args(args)``
(options from the parsed command line), ``given(args)`` (which of its options the user set)
and ``create(options, context)`` (the transport, not yet opened). Generic code loops over the
factories only; nothing reads another backend's options or argparse's internals.

How ownership is known without argparse internals: every backend option is declared with
``default=argparse.SUPPRESS``, so the parsed namespace holds it only if the user gave it, and
its default lives in one place, the options dataclass. Each dataclass field names its flag
(``option("--seed", 0)``), so a field present on the namespace is an option the user set:
`foreign_option` refuses one that the chosen backend's dataclass does not have, in one line.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from maglev_hil.transport.base import Transport


def option(flag: str, default: Any = None) -> Any:
    """A field of a backend's options dataclass, declared on the command line as `flag` (its
    dest: the flag's name, as argparse derives it)."""
    return dataclasses.field(default=default, metadata={"flag": flag})


def flag_of(f: dataclasses.Field[Any]) -> str:
    """The command-line flag of an options field."""
    return str(f.metadata["flag"])


@dataclass(frozen=True)
class LinkContext:
    """What the main job gives every backend besides its own options: the loop's period, the
    plant config, the rig-side fault injections ("kind@frame"), the frame of a host-stall
    drill (None: none) and the run's length in slots (0: not known)."""

    period_s: float = 1e-3
    plant: Any = None
    inject: tuple[str, ...] = ()
    drill_at: int | None = None
    n_slots: int = 0


class BackendFactory:
    """One backend's factory; subclasses set `name` and `options` and write `add_args` and
    `create`."""

    name: ClassVar[str] = "abstract"
    #: the backend's frozen options dataclass (every field made by `option`)
    options: ClassVar[type[Any]]

    @classmethod
    def add_args(cls, parser: argparse.ArgumentParser) -> None:
        """Declare this backend's options (`default=argparse.SUPPRESS`) in its own group."""
        raise NotImplementedError

    @classmethod
    def group(cls, parser: argparse.ArgumentParser) -> Any:
        """The backend's own argument group, titled as --help shows it."""
        return parser.add_argument_group(f"--transport {cls.name}")

    @classmethod
    def given(cls, args: argparse.Namespace) -> dict[str, Any]:
        """This backend's options the user set: {field name: value}."""
        have = vars(args)
        return {f.name: have[f.name] for f in dataclasses.fields(cls.options)
                if f.name in have}

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Any:
        """The options from the parsed command line (what was not given: the defaults)."""
        return cls.options(**{k: tuple(v) if isinstance(v, list) else v
                               for k, v in cls.given(args).items()})

    @classmethod
    def create(cls, options: Any, context: LinkContext) -> Transport:
        """The transport of these options (not yet opened); ValueError (exit status 2) for
        what this backend cannot honour."""
        raise NotImplementedError


def foreign_option(args: argparse.Namespace, chosen: type[BackendFactory],
                   factories: list[type[BackendFactory]]) -> str | None:
    """The one-line refusal of an option the user set that belongs to another backend only
    (an option several backends share, such as the wire backends', is the chosen one's too),
    or None."""
    mine = {f.name for f in dataclasses.fields(chosen.options)}
    have = vars(args)
    for other in factories:
        for f in dataclasses.fields(other.options):
            if f.name in have and f.name not in mine:
                return f"{flag_of(f)} does not apply to --transport {chosen.name}"
    return None
