"""What every command's parser shares: one-line usage errors, number parsers, exit help."""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
from collections.abc import Callable, Iterable
from typing import Any

from maglev_hil import __version__, exitcodes
from maglev_hil.argtypes import (
    bounded_int,
    config_file,
    config_help,
    finite_float,
    non_negative_float,
    positive_float,
)
from maglev_hil.config import DEFAULT_CONTROLLER, DEFAULT_PLANT

__all__ = ["PROG", "Parser", "add_config_arguments", "bounded_int", "config_file",
           "config_help", "fail", "finite_float", "non_negative_float", "positive_float",
           "warn"]

PROG = "maglev-hil"

#: argparse reads "-5e-3,0" as an option unless the parser's "negative number" pattern
#: admits it; this one admits numbers with exponents and comma-separated pairs.
_NEGATIVE_VALUE = re.compile(r"^-\d*\.?\d+([eE][-+]?\d+)?(,[-+]?\d*\.?\d+([eE][-+]?\d+)?)*$")


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (after the usage) and exit status 2, and
    negative numbers (-5e-3,0) are values, not options."""

    def __init__(self, *args: Any, exit_statuses: Iterable[int] = tuple(exitcodes.MEANINGS),
                 more_help: Callable[[], str] | None = None, **kwargs: Any) -> None:
        """exit_statuses: what the command can return (the epilog lists those); more_help:
        text put before them, made only when the help is shown (it may import a lot)."""
        kwargs.setdefault("epilog", exitcodes.help_text(exit_statuses))
        # the epilog's tables are laid out by hand, so argparse must not re-wrap them; the
        # description, one long string, is wrapped here instead
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        if kwargs.get("description"):
            kwargs["description"] = textwrap.fill(kwargs["description"], exitcodes.HELP_WIDTH)
        super().__init__(*args, **kwargs)
        self._more_help = more_help
        self._negative_number_matcher = _NEGATIVE_VALUE
        self.add_argument("--version", action="version", version=f"{PROG} {__version__}")

    def format_help(self) -> str:
        if self._more_help is not None:
            self.epilog = f"{self._more_help()}\n{self.epilog or ''}"
            self._more_help = None
        return super().format_help()

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(exitcodes.BAD_INPUT)


def warn(message: str) -> None:
    """One warning line on stderr (the work goes on)."""
    print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def fail(message: str, status: int = exitcodes.BAD_INPUT) -> int:
    """Print one error line; return the exit status."""
    print(f"{PROG}: error: {message}", file=sys.stderr, flush=True)
    return status


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """--plant and --controller, with the packaged defaults."""
    p.add_argument("--plant", type=config_file("plant"), default=DEFAULT_PLANT,
                   metavar="CONFIG", help=config_help("the plant config", "plant",
                                                      default=DEFAULT_PLANT))
    p.add_argument("--controller", type=config_file("controllers"), default=DEFAULT_CONTROLLER,
                   metavar="CONFIG", help=config_help("the controller config", "controllers",
                                                      default=DEFAULT_CONTROLLER))
