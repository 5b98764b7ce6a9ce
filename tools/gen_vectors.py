#!/usr/bin/env python3
"""Generate firmware_protocol/vectors.json from the Python codec.

The vectors pin the wire format for both implementations: the Python tests and the C tests
(through ``firmware_protocol/c/mp_harness.c``) check the same file, so both sides accept and
refuse the same bytes for the same reasons. Run with ``--check`` to fail if the checked-in file is
stale (the test suite does).

    python tools/gen_vectors.py            # rewrite firmware_protocol/vectors.json
    python tools/gen_vectors.py --check    # exit 1 if it differs from what the codec makes
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
from pathlib import Path
from typing import Any, NoReturn

from cobs import cobs

from firmware_protocol import (
    POSITION_RANGE_M,
    PROTOCOL_VERSION_MAJOR,
    PROTOCOL_VERSION_MINOR,
    CanDecoder,
    CoilCommand,
    Control,
    ControlReply,
    Message,
    Opcode,
    Reason,
    Result,
    SensorFrame,
    SensorStatus,
    StatusFrameErrors,
    StatusLimits,
    StatusSequenceErrors,
    StatusSession,
    StatusSummary,
    StatusUnknownPage,
    StatusVersion,
    StreamDecoder,
    encode_can,
    encode_position,
    encode_serial,
    first_session,
    next_session,
    reading_of,
)
from firmware_protocol._crc import crc16
from firmware_protocol.can_mapping import e2e_crc
from firmware_protocol.messages import MESSAGE_CLASSES, legal_fields, message_fields

OUT = Path(__file__).resolve().parent.parent / "firmware_protocol" / "vectors.json"
REASONS = [r.name.lower() for r in Reason]


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")



def _out_path(text: str) -> Path:
    """A file path whose directory exists and which is not itself a directory."""
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory")
    if not p.parent.is_dir():
        raise argparse.ArgumentTypeError(f"no such directory: {p.parent}")
    return p


def _extremes(cls: type[Message]) -> list[Message]:
    """All-minimum, all-maximum and a few seeded random messages of ``cls``."""
    rng = random.Random(cls.__name__)
    lo = cls(**legal_fields(cls, {k: r[0] for k, r in cls.RANGES.items()}))
    hi = cls(**legal_fields(cls, {k: r[1] for k, r in cls.RANGES.items()}))
    out: list[Message] = [lo, hi]
    for _ in range(3):
        out.append(cls(**legal_fields(cls, {k: rng.randint(*r) for k, r in cls.RANGES.items()})))
    return out


def _msg_json(msg: Message) -> dict[str, Any]:
    return {"message": type(msg).__name__, "fields": message_fields(msg)}


def valid_vectors() -> list[dict[str, Any]]:
    out = []
    v = PROTOCOL_VERSION_MAJOR << 8 | PROTOCOL_VERSION_MINOR
    typical = [
        SensorFrame(17, 4_000, 4_000, -3_975, 0b1101),
        SensorFrame.from_readings(18, 5_000, 0.0123, -0.040, SensorStatus.ARMED),  # lower
        SensorFrame.from_readings(19, 6_000, 0.033, None, SensorStatus.FAULTED),  # out, none
        CoilCommand(3, 17, 1_250, -800, True),
        CoilCommand(4, 17, 0, 0, False),
        Control(1, Opcode.GET_VERSION, v),
        Control(2, Opcode.SET_WATCHDOG, 5),
        Control(3, Opcode.ARM, 0x1234),
        Control(4, 0x20, 7),  # an opcode 2.0 does not define: answered UNSUPPORTED
        ControlReply(1, Opcode.GET_VERSION, Result.OK, 0, 0, v),
        ControlReply(3, Opcode.ARM, Result.OK, 1, 0, 98),
        ControlReply(3, Opcode.ARM, Result.REFUSED, 1, 0, 0),
        ControlReply(4, 0x20, Result.UNSUPPORTED, 0, 0, 0),
        ControlReply(5, Opcode.DISARM, Result.OK, 2, 0x01, 0),
        StatusSummary(9, 2, 0x03, 12, 1),
        StatusFrameErrors(10, 1, 2, 3),
        StatusSequenceErrors(11, 4, 5, 6),
        StatusVersion(12, 0, 3, 1, 2, 0, 5),
        StatusSession(13, 7, 0x1234, 98),
        StatusLimits(14, 12_000, 3, 1),
        StatusUnknownPage(15, 9, 0x0102030405),
    ]
    msgs = typical + [m for cls in MESSAGE_CLASSES for m in _extremes(cls)]
    for i, msg in enumerate(msgs):
        node = (1, 0, 63, 5)[i % 4]
        session = (first_session(7, node), 0, 255, 0x5A)[i % 4] if isinstance(
            msg, CoilCommand) else 0
        arb, payload = encode_can(msg, node, session)
        out.append(
            {
                **_msg_json(msg),
                "node_id": node,
                "session": session,
                "can_id": arb,
                "can_payload": payload.hex(),
                "serial": encode_serial(msg, session).hex(),
            }
        )
    return out


def reading_vectors() -> list[dict[str, Any]]:
    """Readings in metres -> (code, valid) as the rig must send them, and back."""
    out = []
    # no ties (a reading exactly between two codes): SPEC leaves their rounding open
    for x in (0.0, 0.99e-6, 1.01e-6, -2.99e-6, 0.01, -0.01, 0.015, 0.025, -0.02646,
              POSITION_RANGE_M[1], POSITION_RANGE_M[1] + 1.1e-6, POSITION_RANGE_M[0],
              POSITION_RANGE_M[0] - 1.1e-6, 0.033, -0.04, 1.0, -math.inf, math.nan):
        code, valid = encode_position(x)
        out.append({"metres": None if x != x else x if math.isfinite(x) else str(x),
                    "code": code, "valid": valid,
                    "reading": reading_of(code, valid).name.lower()})
    return out


# --- invalid CAN frames: hand-built payloads, some with a *valid* CRC over bad content.


def _can(arb: int, body: bytes, session: int = 0) -> tuple[int, bytes]:
    return arb, bytes((e2e_crc(arb, body, session),)) + body


def _flip(data: bytes, index: int, bit: int) -> bytes:
    b = bytearray(data)
    b[index] ^= 1 << bit
    return bytes(b)


Frame = tuple  # (can_id, payload) or (can_id, payload, {"t_us":, "extended":, "remote":})


def _can_case(name: str, frames: list[Frame], session: int = 0) -> dict[str, Any]:
    """Run ``frames`` through a fresh CanDecoder (receiver session ``session``) and record
    what it makes of each: ok + message, a refusal reason, "ignored" or "foreign"."""
    dec = CanDecoder(session=session)
    out = []
    for i, (arb, data, *opt) in enumerate(frames):
        o = {"t_us": i * 1000, "extended": False, "remote": False, **(opt[0] if opt else {})}
        before, ignored = dec.errors.copy(), dec.ignored
        msg = dec.feed(arb, data, o["t_us"] * 1000, is_extended_id=o["extended"],
                       is_remote_frame=o["remote"])
        if msg is not None:
            expect: dict[str, Any] = {"result": "ok", **_msg_json(msg)}
        elif dec.ignored > ignored:
            expect = {"result": "ignored"}
        else:
            (reason,) = list((dec.errors - before).elements())
            expect = {"result": reason.name.lower()}
        out.append({"can_id": arb, "payload": data.hex(), **o, **expect})
    return {"name": name, "session": session, "frames": out}


def invalid_can_vectors() -> list[dict[str, Any]]:
    sf = SensorFrame(16, 1000, 2500, 2500, 0b1100)
    arb, good = encode_can(sf, 1)
    s_a, s_b = first_session(3, 1), next_session(first_session(3, 1), 1)
    cc_arb, cc = encode_can(CoilCommand(0, 16, 100, -100), 1, s_a)
    capture = [encode_can(CoilCommand(c, 16 + c, 100 * c, -100 * c), 1, s_a) for c in range(4)]
    cases = [
        _can_case("bit flip in position -> bad_crc", [(arb, _flip(good, 4, 3))]),
        _can_case("bit flip in CRC byte -> bad_crc", [(arb, _flip(good, 0, 0))]),
        _can_case("node 1 payload on node 2 id -> bad_crc (data id)", [(arb + 1, good)]),
        _can_case("SensorFrame id with CoilCommand payload -> bad_crc", [(arb, cc)], s_a),
        _can_case("7 bytes -> bad_length", [(arb, good[:7])]),
        _can_case("0 bytes -> bad_length", [(arb, b"")]),
        _can_case("9 bytes -> bad_length", [(arb, good + b"\x00")]),
        _can_case("type 0 -> unknown_type", [_can(0 << 6 | 1, good[1:])]),
        _can_case("type 5 -> unknown_type (unused in 2.0)", [_can(5 << 6 | 1, good[1:])]),
        _can_case("type 31 -> unknown_type", [_can(31 << 6 | 1, good[1:])]),
        _can_case("extended id 0x0C1 with a valid CoilCommand payload -> unknown_type",
                  [(cc_arb, cc, {"extended": True})], s_a),
        _can_case("remote frame on the SensorFrame id -> unknown_type",
                  [(arb, b"", {"remote": True})]),
        _can_case("CoilCommand reserved bit 5 -> bad_field",
                  [_can(cc_arb, bytes((cc[1] | 0x20,)) + cc[2:], s_a)], s_a),
        _can_case("CoilCommand reserved byte 7 -> bad_field",
                  [_can(cc_arb, cc[1:7] + b"\x01", s_a)], s_a),
        _can_case("Control opcode 0 -> bad_field", [_can(1 << 6 | 1, bytes(7))]),
        _can_case("Control reserved byte -> bad_field",
                  [_can(1 << 6 | 1, bytes((0, 1, 0, 0, 1, 0, 0)))]),
        _can_case("ControlReply state 3 -> bad_field",
                  [_can(2 << 6 | 1, bytes((0, 1, 0, 3, 0, 0, 0)))]),
        _can_case("ControlReply result 6 -> bad_field",
                  [_can(2 << 6 | 1, bytes((0, 1, 6, 0, 0, 0, 0)))]),
        _can_case("ControlReply reserved fault bit 0x40 -> bad_field",
                  [_can(2 << 6 | 1, bytes((0, 1, 0, 2, 0x40, 0, 0)))]),
        _can_case("Status reserved fault bit 0x80 -> bad_field",
                  [_can(6 << 6 | 1, bytes((0x00, 2, 0x81, 0, 0, 0, 0)))]),
        _can_case("Status state 3 -> bad_field",
                  [_can(6 << 6 | 1, bytes((0x00, 3, 0, 0, 0, 0, 0)))]),
        _can_case("SensorFrame ARMED and FAULTED -> bad_field",
                  [_can(arb, bytes((16, 0x03, 0, 0, 0, 0, 0)))]),
        _can_case("Status page 4 reserved byte -> bad_field",
                  [_can(6 << 6 | 1, bytes((0x40, 0, 0, 0, 0, 0, 1)))]),
        _can_case("a command of a stale session -> bad_crc", [(cc_arb, cc)], s_b),
        _can_case("a capture of session A replayed in session B -> all bad_crc", capture, s_b),
        _can_case("the same capture in session A -> accepted", capture, s_a),
        _can_case("a CoilCommand without a session in a session -> bad_crc",
                  [encode_can(CoilCommand(0, 16, 0, 0), 1, 0)], s_a),
        _can_case(
            "unknown Status page of version 2 -> ignored, the stream stays in step",
            [encode_can(StatusSummary(4, 0, 0, 0, 0), 1),
             encode_can(StatusUnknownPage(5, 9, 0xABCDEF), 1),
             encode_can(StatusFrameErrors(6, 0, 0, 0), 1)],
        ),
        _can_case("same SensorFrame twice -> counter_repeat", [(arb, good), (arb, good)]),
        _can_case(
            "counter +5 -> counter_jump, then resync",
            [
                encode_can(SensorFrame(16, 1000, 2500, 2500), 1),
                encode_can(SensorFrame(21, 6000, 2500, 2500), 1),
                encode_can(SensorFrame(22, 7000, 2500, 2500), 1),
            ],
        ),
        _can_case(
            "counter +3 (two lost) -> accepted",
            [
                encode_can(SensorFrame(15, 1000, 1, 1), 1),
                encode_can(SensorFrame(18, 4000, 1, 1), 1),
            ],
        ),
        _can_case(
            "counter +5 after 8 ms -> counter_jump; after 8.001 ms -> accepted (timed reset)",
            [
                (*encode_can(SensorFrame(1, 0, 0, 0), 1), {"t_us": 0}),
                (*encode_can(SensorFrame(6, 0, 0, 0), 1), {"t_us": 8_000}),
                (*encode_can(SensorFrame(11, 0, 0, 0), 1), {"t_us": 16_001}),
            ],
        ),
        _can_case(
            "a repeat 9 ms later is still a repeat (repeats refresh the stream's time)",
            [
                (*encode_can(SensorFrame(1, 0, 0, 0), 1), {"t_us": 0}),
                (*encode_can(SensorFrame(1, 0, 0, 0), 1), {"t_us": 5_000}),
                (*encode_can(SensorFrame(1, 0, 0, 0), 1), {"t_us": 10_000}),
            ],
        ),
        _can_case(
            "CoilCommand counter wraps 15 -> 0",
            [encode_can(CoilCommand(15, 1, 0, 0), 1), encode_can(CoilCommand(0, 2, 0, 0), 1)],
        ),
        _can_case(
            "CoilCommand repeat -> counter_repeat, next accepted",
            [
                encode_can(CoilCommand(7, 1, 0, 0), 1),
                encode_can(CoilCommand(7, 2, 5, 5), 1),
                encode_can(CoilCommand(8, 2, 5, 5), 1),
            ],
        ),
        _can_case(
            "Control retransmission is not counter-checked",
            [encode_can(Control(3, 1, 9), 1), encode_can(Control(3, 1, 9), 1)],
        ),
        _can_case(
            "streams are per id: nodes 1 and 2 with the same counter",
            [encode_can(SensorFrame(1, 0, 0, 0), 1), encode_can(SensorFrame(1, 0, 0, 0), 2)],
        ),
        _can_case(
            "Status pages share one counter stream",
            [
                encode_can(StatusSummary(4, 0, 0, 0, 0), 1),
                encode_can(StatusFrameErrors(4, 0, 0, 0), 1),
                encode_can(StatusFrameErrors(5, 0, 0, 0), 1),
            ],
        ),
    ]
    expected_first = {
        0: "bad_crc", 1: "bad_crc", 2: "bad_crc", 3: "bad_crc", 4: "bad_length", 5: "bad_length",
        6: "bad_length", 7: "unknown_type", 8: "unknown_type", 9: "unknown_type",
        10: "unknown_type", 11: "unknown_type", 12: "bad_field", 13: "bad_field",
        14: "bad_field", 15: "bad_field", 16: "bad_field", 17: "bad_field", 18: "bad_field",
        19: "bad_field", 20: "bad_field", 21: "bad_field", 22: "bad_field", 23: "bad_crc",
        26: "bad_crc",
    }  # fmt: skip
    for i, want in expected_first.items():  # the generator must not drift from its intent
        got = cases[i]["frames"][0]["result"]
        assert got == want, (cases[i]["name"], got)
    assert {f["result"] for f in cases[24]["frames"]} == {"bad_crc"}
    assert {f["result"] for f in cases[25]["frames"]} == {"ok"}
    assert [f["result"] for f in cases[27]["frames"]] == ["ok", "ignored", "ok"]
    assert [f["result"] for f in cases[31]["frames"]] == ["ok", "counter_jump", "ok"]
    return cases


# --- invalid serial streams.


def _serial_raw(msg_type: int, body: bytes) -> bytes:
    raw = bytes((msg_type,)) + body
    return cobs.encode(raw + crc16(raw).to_bytes(2, "big")) + b"\x00"


def _serial_case(name: str, stream: bytes, session: int = 0) -> dict[str, Any]:
    """Feed ``stream`` into a fresh StreamDecoder in one go and in 1-byte pieces; record."""
    dec = StreamDecoder(session=session)
    msgs = dec.feed(stream, 0)
    dec1 = StreamDecoder(session=session)
    msgs1 = [m for i in range(len(stream)) for m in dec1.feed(stream[i : i + 1], 0)]
    assert msgs == msgs1 and dec.errors == dec1.errors, name  # chunking must not matter
    return {
        "name": name,
        "session": session,
        "stream": stream.hex(),
        "messages": [_msg_json(m) for m in msgs],
        "errors": {r.name.lower(): dec.errors[r] for r in Reason},
        "ignored": dec.ignored,
    }


def invalid_serial_vectors() -> list[dict[str, Any]]:
    a = encode_serial(SensorFrame(1, 100, 2000, 2050, 0b1111 & ~2))
    b = encode_serial(SensorFrame(2, 1100, 2001, 2051, 0b1101))
    c = encode_serial(SensorFrame(3, 2100, 2002, 2052, 0b1101))
    s_a, s_b = first_session(3, 1), next_session(first_session(3, 1), 1)
    cc = CoilCommand(1, 1, 12, -12).pack_body()
    rng = random.Random(7)
    noise = bytes(rng.randint(1, 255) for _ in range(50))
    broken_chain = bytes((0x0C,)) + a[1:11]  # first code byte claims a run past the end
    raw_a = cobs.decode(a[:-1])
    flipped = cobs.encode(_flip(raw_a, 4, 2)) + b"\x00"  # one bit of the body, re-framed
    code_flip = _flip(a, 0, 1)  # first COBS code byte 0x.. -> wrong run length
    capture = b"".join(encode_serial(CoilCommand(k, k, 10 * k, 0), s_a) for k in range(3))
    cases = [
        _serial_case("good frames, idle zeros around them", b"\x00\x00" + a + b"\x00" + b + c),
        _serial_case("bit flip in body -> bad_crc, next frame kept", flipped + b),
        _serial_case("bit flip in CRC -> bad_crc", cobs.encode(_flip(raw_a, 9, 0)) + b"\x00" + b),
        _serial_case("bit flip in a COBS code byte -> refused, next kept", code_flip + b),
        _serial_case("cut frame then delimiter -> bad_length", a[:6] + b"\x00" + b),
        _serial_case("cut frame runs into the next frame -> bad_length, next kept", a[:6] + b),
        _serial_case("noise runs into a frame -> bad_length, frame kept", noise + a + b),
        _serial_case("noise alone -> one bad_length", noise + b"\x00"),
        _serial_case("lost delimiter merges two frames -> first lost, second kept", a[:-1] + b + c),
        _serial_case(
            "frame split by a 0x00 bit flip -> two bad_length", a[:4] + b"\x00" + a[5:] + b
        ),
        _serial_case("broken COBS code chain -> bad_length", broken_chain + b"\x00" + b),
        _serial_case("type 0 -> unknown_type", _serial_raw(0, bytes(7)) + a),
        _serial_case("type 5 -> unknown_type", _serial_raw(5, bytes(7)) + a),
        _serial_case("type 200 -> unknown_type", _serial_raw(200, bytes(7)) + a),
        _serial_case("CoilCommand reserved bit -> bad_field", _serial_raw(3, cc[:6] + b"\x80")),
        _serial_case("reserved fault bit 0x40 -> bad_field",
                     _serial_raw(2, bytes((0, 1, 0, 2, 0x40, 0, 0)))),
        _serial_case("Status page 9 -> ignored, next page in step",
                     encode_serial(StatusSummary(1, 0, 0, 0, 0))
                     + encode_serial(StatusUnknownPage(2, 9, 0))
                     + encode_serial(StatusFrameErrors(3, 0, 0, 0))),
        _serial_case("a capture of session A replayed in session B -> all bad_crc", capture, s_b),
        _serial_case("the same capture in session A -> accepted", capture, s_a),
        _serial_case("same frame twice -> counter_repeat", a + a + b),
        _serial_case(
            "counter jump -> counter_jump then resync",
            a + encode_serial(SensorFrame(9, 0, 0, 0)) + encode_serial(SensorFrame(10, 0, 0, 0)),
        ),
        _serial_case(
            "a CAN payload is not a serial frame -> bad_length",
            encode_can(SensorFrame(1, 0, 0, 0))[1] + b"\x00",
        ),
        _serial_case("a whole frame's worth of 0xFF -> bad_length", b"\xff" * 11 + b"\x00" + b),
    ]
    return cases


def build() -> dict[str, Any]:
    return {
        "comment": "Generated by tools/gen_vectors.py from the Python codec; do not edit.",
        "protocol_version": [PROTOCOL_VERSION_MAJOR, PROTOCOL_VERSION_MINOR],
        "reasons": {r.name.lower(): int(r) for r in Reason},
        "valid": valid_vectors(),
        "readings": reading_vectors(),
        "invalid_can": invalid_can_vectors(),
        "invalid_serial": invalid_serial_vectors(),
    }


def render() -> str:
    return json.dumps(build(), indent=1) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="fail if vectors.json is stale")
    parser.add_argument("--out", type=_out_path, default=OUT, metavar="FILE",
                        help="the vectors file (default: firmware_protocol/vectors.json)")
    args = parser.parse_args(argv)
    text = render()
    try:
        if args.check:
            if not args.out.is_file() or args.out.read_bytes() != text.encode():
                print(f"{args.out} is stale: run python tools/gen_vectors.py", file=sys.stderr)
                return 1
            return 0
        args.out.write_text(text)
    except OSError as exc:
        parser.exit(2, f"{parser.prog}: error: --out {args.out}: "
                       f"{exc.strerror or exc}\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
