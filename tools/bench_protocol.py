#!/usr/bin/env python3
"""Benchmark the Python codec: encode + decode of one SensorFrame and one CoilCommand.

One "pair" = encode and decode a SensorFrame plus encode and decode a CoilCommand (in a
session, as every 2.0 command is), i.e. the codec's share of one 1 kHz control cycle on each
side. Printed per mapping as the median and best of several repeats (microseconds per pair).
Target: <= 10 us per pair.

    python tools/bench_protocol.py [--number 100000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import timeit
from typing import NoReturn

from firmware_protocol import (
    CanDecoder,
    CoilCommand,
    SensorFrame,
    StreamDecoder,
    decode_can,
    decode_serial_frame,
    encode_can,
    encode_serial,
)

SF = SensorFrame(17, 4_000, 4_000, -3_975, 0b1101)
CC = CoilCommand(3, 17, 1_250, -800, True)
SESSION = 37


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def pair_can() -> None:
    arb, data = encode_can(SF, 1)
    decode_can(arb, data)
    arb, data = encode_can(CC, 1, SESSION)
    decode_can(arb, data, session=SESSION)


def pair_serial() -> None:
    decode_serial_frame(encode_serial(SF)[:-1])
    decode_serial_frame(encode_serial(CC, SESSION)[:-1], SESSION)


def _receivers() -> tuple[object, object]:
    """The same pair through the stateful receivers (counter check with its time input,
    stream framing), a new frame and command each time."""
    can_rx = CanDecoder(node_id=1, session=SESSION)
    ser_rx = StreamDecoder(session=SESSION)
    state = {"n": 0}

    def can_rx_pair() -> None:
        n = state["n"] = state["n"] + 1
        t = n * 1_000_000
        arb, data = encode_can(SensorFrame(n & 0xFF, n & 0x3FFF, 4_000, -3_975, 0b1101), 1)
        can_rx.feed(arb, data, t)
        arb, data = encode_can(CoilCommand(n & 0xF, n & 0xFF, 1_250, -800, True), 1, SESSION)
        can_rx.feed(arb, data, t)

    def serial_rx_pair() -> None:
        n = state["n"] = state["n"] + 1
        t = n * 1_000_000
        ser_rx.feed(encode_serial(SensorFrame(n & 0xFF, n & 0x3FFF, 4_000, -3_975, 0b1101)), t)
        ser_rx.feed(encode_serial(CoilCommand(n & 0xF, n & 0xFF, 1_250, -800, True), SESSION),
                    t)

    return can_rx_pair, serial_rx_pair


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--number", type=_positive_int, default=100_000,
                        help="pairs per repeat, >= 1 (default: 100000)")
    parser.add_argument("--repeat", type=_positive_int, default=7,
                        help="repeats; the median and best are printed, >= 1 (default: 7)")
    args = parser.parse_args(argv)
    can_rx_pair, serial_rx_pair = _receivers()
    print(f"python {platform.python_version()} on {platform.machine()}, "
          f"{args.repeat} x {args.number} pairs")  # fmt: skip
    for name, fn in (
        ("CAN    encode+decode", pair_can),
        ("serial encode+decode", pair_serial),
        ("CAN    encode+CanDecoder.feed", can_rx_pair),
        ("serial encode+StreamDecoder.feed", serial_rx_pair),
    ):
        runs = timeit.repeat(fn, number=args.number, repeat=args.repeat)  # type: ignore[arg-type]
        per = [t / args.number * 1e6 for t in runs]
        print(f"  {name:34s} median {statistics.median(per):5.2f} us/pair, "
              f"best {min(per):5.2f} us/pair")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
