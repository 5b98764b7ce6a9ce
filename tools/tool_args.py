"""What the tools' command lines share: usage errors in one line, positive numbers, the load
beside a measurement (--busy, --writers), and the packaged safety limits for a machine that
stalls now and then."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NoReturn

#: configs/safety/shared-machine.yaml: a 200-cycle sensor timeout, inside a 250 ms watchdog.
SHARED_SAFETY = (Path(__file__).resolve().parent.parent / "maglev_hil" / "configs" / "safety"
                 / "shared-machine.yaml")


class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def positive(text: str) -> float:
    """A number in (0, 1e6), for argparse."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 < v < 1e6:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def count(text: str) -> int:
    """A whole number >= 0, for argparse."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def add_load_arguments(p: argparse.ArgumentParser, beside: str) -> None:
    """--busy N and --writers N: what `background_load.BackgroundLoad` runs beside `beside`
    (none by default: an idle machine)."""
    p.add_argument("--busy", type=count, default=0, metavar="N",
                   help=f"busy CPU processes beside {beside} (0)")
    p.add_argument("--writers", type=count, default=0, metavar="N",
                   help=f"processes writing and syncing a 64 MiB file in a loop beside {beside} "
                        "(0)")
