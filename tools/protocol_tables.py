#!/usr/bin/env python3
"""The computed tables of firmware_protocol/SPEC.md: CRC Hamming distances, CAN id aliasing,
bus load and serial baud rates for protocol 2.0. SPEC carries them between
``<!-- table:NAME -->`` and ``<!-- /table -->`` markers; this tool recomputes them.

    python tools/protocol_tables.py            # print the tables
    python tools/protocol_tables.py --write    # rewrite them in SPEC.md
    python tools/protocol_tables.py --check    # exit 1 if SPEC.md's tables are stale
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import NoReturn

from firmware_protocol import STATUS_PERIOD_MS, WIRE_LEN, MsgType, session_allowed
from firmware_protocol._crc import CRC8_TABLE
from firmware_protocol.can_mapping import _ID_STATE, NODE_BITS

SPEC = Path(__file__).resolve().parent.parent / "firmware_protocol" / "SPEC.md"
CAN_DATA_BITS = 8 * (3 + 7)  # the CRC's data word on CAN: 3-byte data id + 7-byte body
STATUS_PAGES = 6
CYCLE_HZ = 1000


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


# -- CRC ----------------------------------------------------------------------------------------


def _residues(poly: int, n: int) -> list[int]:
    """x^i mod g for i < n (8-bit CRC, x^8 implicit in ``poly``)."""
    r = [1]
    for _ in range(1, n):
        v = r[-1] << 1
        r.append((v ^ poly) & 0xFF if v & 0x100 else v)
    return r


def _has_codeword(poly: int, n: int, weight: int) -> bool:
    """Whether a codeword of ``weight`` (2..4) fits in n bits: an undetected error pattern.
    The code is cyclic, so one bit of the pattern can be fixed at position 0."""
    r = _residues(poly, n)
    if weight == 2:
        return 1 in r[1:]
    if weight == 3:
        seen: set[int] = set()
        for v in r[1:]:
            if v ^ 1 in seen:
                return True
            seen.add(v)
        return False
    seen = set()
    for k in range(1, n):
        for v in r[k + 1:]:
            if 1 ^ r[k] ^ v in seen:
                return True
        seen.add(r[k])
    return False


def max_data_bits(poly: int, hd: int, limit: int = 300) -> int:
    """The longest data word (bits) at which an 8-bit CRC still has Hamming distance >= hd."""
    for k in range(1, limit):
        if any(_has_codeword(poly, k + 8, w) for w in range(2, hd)):
            return k - 1
    return limit


def crc_table() -> str:
    rows = ["| CRC-8 | polynomial (Koopman / explicit) | HD >= 3 up to | HD >= 4 up to | "
            f"HD at our {CAN_DATA_BITS}-bit data word |", "|---|---|---|---|---|"]
    for name, poly in (("2.0: CRC-8/AUTOSAR (CRC8H2F)", 0x2F), ("1.0: SAE J1850", 0x1D)):
        h3, h4 = max_data_bits(poly, 3), max_data_bits(poly, 4)
        hd = 4 if h4 >= CAN_DATA_BITS else 3 if h3 >= CAN_DATA_BITS else 2
        koop = (0x100 | poly) >> 1
        rows.append(f"| {name} | 0x{koop:02x} / 0x{0x100 | poly:03x} | {h3} bits | {h4} bits "
                    f"| **{hd}** |")
    return "\n".join(rows)


# -- id aliasing ----------------------------------------------------------------------------


def _state(t: int, n: int, session: int = 0) -> int:
    """The CRC-8 register after the data id of type t, node n (and session, CoilCommand)."""
    st = _ID_STATE[t << NODE_BITS | n]
    return CRC8_TABLE[st ^ session] if t == MsgType.COIL_COMMAND else st


def alias_pairs() -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """Pairs of (type, node) of the id plan whose frames pass each other's CRC (no
    session open): equal CRC states after the data id, whatever the body."""
    by_state: dict[int, list[tuple[int, int]]] = {}
    for t in MsgType:
        for n in range(64):
            by_state.setdefault(_state(t, n), []).append((int(t), n))
    return [(a, b) for ids in by_state.values() for i, a in enumerate(ids) for b in ids[i + 1:]]


def alias_table() -> str:
    pairs = alias_pairs()
    same_node = [p for p in pairs if p[0][1] == p[1][1]]
    kinds = sorted({(MsgType(a[0]).name, MsgType(b[0]).name, a[1] ^ b[1]) for a, b in pairs})
    low = [p for p in pairs if p[0][1] < 32 and p[1][1] < 32]
    forbidden = [sum(not session_allowed(n, s) for s in range(1, 256)) for n in range(64)]
    coil = MsgType.COIL_COMMAND
    cross = []
    for n in range(64):
        others = {_state(t, m) for t in MsgType if t != coil for m in range(64) if m != n}
        mine = [s for s in range(1, 256) if session_allowed(n, s)]
        cross.append(sum(_state(coil, n, s) in others for s in mine) / len(mine))
    kind_text = "; ".join(f"{a} of node n with {b} of node n ^ 0x{d:02x}" for a, b, d in kinds)
    return "\n".join([
        "| what | count |", "|---|---|",
        f"| id pairs of one node that alias (any session) | **{len(same_node)}** |",
        f"| id pairs of the whole plan (5 types x 64 nodes) that alias, no session | "
        f"{len(pairs)}: {kind_text} |",
        f"| of those, with both node ids in 0..31 | **{len(low)}** |",
        f"| sessions a rig may not open (they would alias another id of its node) | "
        f"{min(forbidden)} of 255 per node |",
        f"| share of a rig's sessions in which its CoilCommand id aliases a sessionless id "
        f"of another node | {min(cross):.0%} .. {max(cross):.0%} |",
    ])


# -- bus load and baud rates ----------------------------------------------------------------

CAN_FRAME_BITS = 1 + 11 + 1 + 1 + 1 + 4 + 64 + 15 + 1 + 2 + 7 + 3  # SOF .. EOF + IFS = 111
CAN_STUFFED_BITS = 1 + 11 + 1 + 1 + 1 + 4 + 64 + 15  # SOF .. CRC: 98 bits are stuffed
CAN_WORST_BITS = CAN_FRAME_BITS + (CAN_STUFFED_BITS - 1) // 4  # 111 + 24 = 135


def frames_per_second() -> tuple[int, int, int]:
    """(SensorFrames, CoilCommands, Status frames) per rig and second."""
    return CYCLE_HZ, CYCLE_HZ, STATUS_PAGES * 1000 // STATUS_PERIOD_MS


def bus_load_table() -> str:
    sf, cc, st = frames_per_second()
    n = sf + cc + st
    rows = [f"Per rig and second: {sf} SensorFrames + {cc} CoilCommands + {st} Status frames "
            f"({STATUS_PAGES} pages every {STATUS_PERIOD_MS} ms) = **{n} frames**, "
            f"{CAN_FRAME_BITS} bits each (interframe space included), {CAN_WORST_BITS} with "
            f"worst-case stuffing.", "",
            "| bit rate | one frame (worst) | SensorFrame + CoilCommand per cycle (worst) | "
            "load per rig, no stuffing | load per rig, worst case | rigs per bus at <= 80 % "
            "worst case |", "|---|---|---|---|---|---|"]
    for rate in (250_000, 500_000, 1_000_000):
        t = CAN_WORST_BITS / rate * 1e6
        nominal = n * CAN_FRAME_BITS / rate
        worst = n * CAN_WORST_BITS / rate
        rows.append(f"| {rate // 1000} kbit/s | {t:.0f} us | {2 * t:.0f} us | "
                    f"{nominal:.1%} | **{worst:.1%}** | {int(0.8 // worst)} |")
    return "\n".join(rows)


def baud_table() -> str:
    _, _, st = frames_per_second()
    rig_bytes = WIRE_LEN + st * WIRE_LEN / 1000  # per 1 ms cycle, rig -> host
    rows = [f"Per 1 ms cycle: rig -> host {WIRE_LEN} bytes (SensorFrame) + "
            f"{st * WIRE_LEN / 1000:.2f} bytes ({STATUS_PAGES} Status frames per "
            f"{STATUS_PERIOD_MS} ms) = {rig_bytes:.2f} bytes; host -> rig {WIRE_LEN} bytes "
            f"(CoilCommand). The busier direction needs {rig_bytes * 10:.1f} kbit/s.", "",
            "| baud | bytes/ms | load rig -> host | one frame on the wire | frame + command | "
            "carries 1 kHz? |", "|---|---|---|---|---|---|"]
    for baud in (115_200, 230_400, 460_800, 921_600, 1_000_000, 2_000_000):
        per_ms = baud / 10 / 1000
        frame_ms = WIRE_LEN * 10 / baud * 1e3
        load = rig_bytes / per_ms
        verdict = ("**no**" if load > 1 else
                   "throughput yes, but frame + command take longer than a cycle: the command "
                   "lands a cycle late" if 2 * frame_ms > 1 else
                   "yes (recommended)" if baud == 921_600 else "yes")
        name = f"{baud:,}".replace(",", " ")
        rows.append(f"| {name} | {per_ms:.2f} | {load:.1%} | {frame_ms:.2f} ms | "
                    f"{2 * frame_ms:.2f} ms | {verdict} |")
    return "\n".join(rows)


TABLES = {"crc": crc_table, "aliasing": alias_table, "bus_load": bus_load_table,
          "baud": baud_table}


def render_spec(text: str) -> str:
    """SPEC's text with every marked table recomputed."""
    for name, fn in TABLES.items():
        pat = re.compile(rf"(<!-- table:{name} -->\n).*?(\n<!-- /table -->)", re.S)
        if not pat.search(text):
            raise ValueError(f"SPEC.md has no table:{name} markers")
        text = pat.sub(lambda m, f=fn: m.group(1) + f() + m.group(2), text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the tables in SPEC.md")
    mode.add_argument("--check", action="store_true", help="fail if SPEC.md's are stale")
    args = parser.parse_args(argv)
    if not (args.write or args.check):
        for name, fn in TABLES.items():
            print(f"## {name}\n\n{fn()}\n")
        return 0
    text = SPEC.read_text()
    new = render_spec(text)
    if args.check:
        if new != text:
            print(f"{SPEC} tables are stale: run python tools/protocol_tables.py --write",
                  file=sys.stderr)
            return 1
        return 0
    SPEC.write_text(new)
    print(f"wrote {SPEC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
