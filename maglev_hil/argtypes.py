"""argparse value types shared by the commands, the transport backends and the tools: each
turns a bad value into argparse's one-line usage error."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from maglev_hil.config import ConfigError, packaged_names, resolve_config


def finite_float(ok: Callable[[float], bool], requirement: str) -> Callable[[str], float]:
    """An argparse type: a finite float that satisfies `ok`."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(v) and ok(v)):
            raise argparse.ArgumentTypeError(f"{requirement}, got {text!r}")
        return v

    return parse


positive_float = finite_float(lambda v: v > 0.0, "must be a positive number")
non_negative_float = finite_float(lambda v: v >= 0.0, "must be >= 0")


def bounded_int(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            span = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"must be {span}, got {text!r}")
        return v

    return parse


def config_file(*kinds: str) -> Callable[[str], Path]:
    """An argparse type: a config file by path, or by the name of a packaged config of
    `kinds` (`config.resolve_config`); an unknown name is a usage error listing the names."""

    def parse(text: str) -> Path:
        try:
            return resolve_config(text, *kinds)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def config_help(what: str, *kinds: str, default: Path | None = None) -> str:
    """The help text of a config option: what it is, its default (a packaged config), and
    the packaged names it takes (listed from the package, so the help cannot go stale)."""
    names = ", ".join(n for kind in kinds for n in packaged_names(kind))
    return (f"{what}{f' (default: {default.stem})' if default else ''}; a YAML file, or the "
            f"name of a packaged one: {names}")
