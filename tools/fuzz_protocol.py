#!/usr/bin/env python3
"""Fuzz the serial stream decoder and the CAN decoder, in Python and in C (ASan + UBSan).

Builds a corpus of good frames interleaved with bad inputs (random noise, mutated frames --
bit flips, replaced / inserted / deleted bytes, cuts, lost delimiters --, repeats, counter
jumps, CoilCommands of another session, extended-id and remote CAN frames, and frames with a
valid CRC but an unknown type or a bad field), then checks:

* no exception escapes either Python decoder;
* with counter checks off, every frame put into the corpus intact is recovered, in order;
  anything else accepted is a real CRC collision (a frame that is valid by the spec), and
  every corrupt input is counted under a reason;
* with counter checks on, every good frame is recovered, except at most one per collision
  (a colliding frame can disturb its stream's counter);
* the C decoders, built with ``-fsanitize=address,undefined -fno-sanitize-recover=all``,
  accept exactly the same messages and count exactly the same refusals as Python.

    python tools/fuzz_protocol.py --inputs 1000000           # the full run
    python tools/fuzz_protocol.py --inputs 20000 --no-c      # Python only
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import random
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

from cobs import cobs

from firmware_protocol import (
    CanDecoder,
    DecodeError,
    Reason,
    StatusUnknownPage,
    StreamDecoder,
    encode_can,
    encode_serial,
)
from firmware_protocol._crc import crc16
from firmware_protocol.can_mapping import e2e_crc
from firmware_protocol.messages import MESSAGE_CLASSES, Message, legal_fields, unpack_body

ROOT = Path(__file__).resolve().parent.parent
C_DIR = ROOT / "firmware_protocol" / "c"
KIND = {cls: i + 1 for i, cls in enumerate(MESSAGE_CLASSES)}  # mp_kind numbering
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"]
C_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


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


def _templates(rng: random.Random, per_class: int = 300) -> list[Message]:
    """Random legal messages of every class a receiver delivers (an unknown Status page is
    ignored, not delivered: not a template)."""
    out: list[Message] = []
    for cls in MESSAGE_CLASSES:
        if cls is StatusUnknownPage:
            continue
        for _ in range(per_class):
            values = {k: rng.randint(lo, hi) for k, (lo, hi) in cls.RANGES.items()}
            out.append(cls(**legal_fields(cls, values)))
    return out





def _with_counter(msg: Message, counter: int) -> Message:
    if msg.MSG_TYPE == 4:
        return dataclasses.replace(msg, seq=(msg.seq & 0xF0) | counter)  # type: ignore[arg-type]
    return dataclasses.replace(msg, counter=counter)  # type: ignore[arg-type]


def _mutate(rng: random.Random, frame: bytes, delimited: bool = True) -> bytes:
    """1..3 mutations of ``frame``'s bytes (not of its delimiter), then maybe drop the 0x00.

    The delimiter is handled apart so that a mutation never leaves the original frame
    intact before it (an insert after the 0x00 would).
    """
    data = frame[:-1] if delimited else frame
    b = bytearray(data)
    cut = False
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(5)
        if op == 0 and b:  # bit flip
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif op == 1 and b:  # replace a byte
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif op == 2:  # insert a byte
            b.insert(rng.randint(0, len(b)), rng.randrange(256))
        elif op == 3 and b:  # delete a byte
            del b[rng.randrange(len(b))]
        elif b:  # cut: the rest of the frame never arrives
            del b[rng.randrange(len(b)) :]
            cut = True
    if bytes(b) == data or not any(b):
        b.append(rng.randrange(1, 256))
    while data in b:  # e.g. a byte inserted in front: the original frame is still whole
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    if delimited and rng.random() < (0.3 if cut else 0.7):
        b.append(0)
    return bytes(b)


@dataclass
class Corpus:
    inputs: int = 0
    kinds: Counter[str] = field(default_factory=Counter)
    intact: list[Message] = field(default_factory=list)  # valid frames incl. repeats, jumps
    good: list[Message] = field(default_factory=list)  # what a counter-checking rx must keep
    corrupt: int = 0  # inputs that must each produce at least one refusal (or a collision)


@dataclass
class SerialCorpus(Corpus):
    stream: bytes = b""


@dataclass
class CanCorpus(Corpus):
    records: list[tuple[int, int, bytes]] = field(default_factory=list)  # (id, flags, data)


def make_serial_corpus(n: int, seed: int) -> SerialCorpus:
    rng = random.Random(seed)
    tpl = _templates(rng)
    by_type = {t: [m for m in tpl if t == m.MSG_TYPE] for t in {m.MSG_TYPE for m in tpl}}
    last: dict[int, tuple[int, bytes]] = {}  # msg type -> (counter, wire bytes)
    out: list[bytes] = []
    c = SerialCorpus()

    def good() -> None:
        msg = rng.choice(tpl)
        if msg.COUNTER_CHECKED:
            prev = last.get(msg.MSG_TYPE)
            msg = _with_counter(msg, ((prev[0] + 1) & 0xF) if prev else rng.randrange(16))
        wire = encode_serial(msg)
        if msg.COUNTER_CHECKED:
            last[msg.MSG_TYPE] = (msg.counter if msg.MSG_TYPE != 4 else msg.seq & 0xF, wire)
        out.append(wire)
        c.intact.append(msg)
        c.good.append(msg)
        c.kinds["good"] += 1

    while c.inputs < n:
        good()
        c.inputs += 1
        kind = rng.choices(("none", "noise", "mutated", "repeat", "jump", "crafted", "session"),
                           (30, 20, 35, 5, 5, 4, 1))[0]  # fmt: skip
        if kind == "none" or c.inputs >= n:
            continue
        c.inputs += 1
        c.kinds[kind] += 1
        if kind == "noise":
            noise = bytes(rng.randrange(256) if rng.random() < 0.05 else rng.randrange(1, 256)
                          for _ in range(rng.randint(1, 40)))  # fmt: skip
            noise += b"\x00" if rng.random() < 0.5 else b""
            out.append(noise)
            c.corrupt += any(noise)
        elif kind == "mutated":
            out.append(_mutate(rng, encode_serial(rng.choice(tpl))))
            c.corrupt += 1
        elif kind == "session":
            cmd = rng.choice(by_type[3])
            out.append(encode_serial(cmd, rng.randrange(1, 256)))
            c.corrupt += 1
        elif kind == "repeat" and last:
            t = rng.choice(sorted(last))
            out.append(last[t][1])
            c.intact.append(_last_msg(c.intact, t))
        elif kind == "jump" and last:
            t = rng.choice(sorted(last))
            msg = rng.choice(by_type[t])
            ctr = (last[t][0] + rng.randint(4, 15)) & 0xF
            msg = _with_counter(msg, ctr)
            wire = encode_serial(msg)
            last[t] = (ctr, wire)
            out.append(wire)
            c.intact.append(msg)
        else:  # crafted: valid CRC, unknown type or bad field
            typ, body = _crafted(rng)
            raw = bytes((typ,)) + body
            out.append(cobs.encode(raw + crc16(raw).to_bytes(2, "big")) + b"\x00")
            c.corrupt += 1
    # the link goes idle at the end: a delimiter, so that a cut or noise input at the very
    # end is decided (and counted) rather than left pending in the decoder's buffer
    c.stream = b"".join(out) + (b"" if out[-1].endswith(b"\x00") else b"\x00")
    return c


def _last_msg(intact: list[Message], msg_type: int) -> Message:
    for m in reversed(intact):
        if msg_type == m.MSG_TYPE:
            return m
    raise AssertionError


_UNDEFINED_TYPES = [0, 5, *range(7, 256)]


def _crafted(rng: random.Random) -> tuple[int, bytes]:
    """A body with a valid CRC that must still be refused: an undefined type, or a field
    value 2.0 reserves or does not define."""
    body = bytearray(rng.randbytes(7))
    choice = rng.randrange(6)
    if choice == 0:
        return rng.choice(_UNDEFINED_TYPES), bytes(body)
    if choice == 1:  # CoilCommand reserved bits
        body[6] = rng.randrange(1, 256)
        return 3, bytes(body)
    if choice == 2:  # Control opcode 0
        body[0] &= 0x0F
        body[1] = 0
        return 1, bytes(body)
    if choice == 3:  # ControlReply undefined result
        body[0] &= 0x0F
        body[1] = rng.randrange(1, 256)
        body[2] = rng.randrange(6, 256)
        return 2, bytes(body)
    if choice == 4:  # SensorFrame ARMED and FAULTED
        body[1] |= 0x03
        return 4, bytes(body)
    body[0] &= 0x0F  # Status summary with a reserved fault bit
    body[1] = rng.randrange(3)
    body[2] |= rng.choice((0x40, 0x80, 0xC0))
    return 6, bytes(body)


def make_can_corpus(n: int, seed: int) -> CanCorpus:
    """CAN records 1 us apart (the receivers' time input), flags bit 0 extended, bit 1 RTR."""
    rng = random.Random(seed + 1)
    tpl = _templates(rng)
    coil = [m for m in tpl if m.MSG_TYPE == 3]
    last: dict[int, tuple[int, Message, bytes]] = {}  # arbitration id -> (counter, msg, payload)
    c = CanCorpus()
    nodes = (1, 2, 63)
    while c.inputs < n:
        c.inputs += 1
        kind = rng.choices(("good", "noise", "mutated", "repeat", "jump", "crafted", "session",
                            "flags"), (55, 12, 20, 5, 4, 3, 1, 1))[0]  # fmt: skip
        c.kinds[kind] += 1
        if kind == "good" or (kind in ("repeat", "jump") and not last):
            msg = rng.choice(tpl)
            node = rng.choice(nodes)
            arb = msg.MSG_TYPE << 6 | node
            if msg.COUNTER_CHECKED:
                prev = last.get(arb)
                msg = _with_counter(msg, ((prev[0] + 1) & 0xF) if prev else rng.randrange(16))
            arb, payload = encode_can(msg, node)
            if msg.COUNTER_CHECKED:
                last[arb] = (payload[1] & 0xF, msg, payload)
            c.records.append((arb, 0, payload))
            c.intact.append(msg)
            c.good.append(msg)
        elif kind == "noise":
            arb = rng.randrange(0x800) if rng.random() < 0.9 else rng.randrange(0x10000)
            flags = 0 if rng.random() < 0.95 else rng.randrange(1, 4)
            c.records.append((arb, flags, rng.randbytes(rng.choice((8, 8, rng.randint(0, 12))))))
            c.corrupt += 1
        elif kind == "mutated":
            arb, payload = encode_can(rng.choice(tpl), rng.choice(nodes))
            if rng.random() < 0.2:
                arb ^= 1 << rng.randrange(11)
            else:
                payload = _mutate(rng, payload, delimited=False)
            c.records.append((arb, 0, payload))
            c.corrupt += 1
        elif kind == "session":  # a CoilCommand of another session: the CRC refuses it
            arb, payload = encode_can(rng.choice(coil), rng.choice(nodes), rng.randrange(1, 256))
            c.records.append((arb, 0, payload))
            c.corrupt += 1
        elif kind == "flags":  # a valid payload as an extended-id or a remote frame
            arb, payload = encode_can(rng.choice(tpl), rng.choice(nodes))
            flags = rng.randrange(1, 4)
            c.records.append((arb, flags, b"" if flags & 2 and rng.random() < 0.5 else payload))
            c.corrupt += 1
        elif kind == "repeat":
            arb = rng.choice(sorted(last))
            c.records.append((arb, 0, last[arb][2]))
            c.intact.append(last[arb][1])
        elif kind == "jump":
            arb = rng.choice(sorted(last))
            ctr = (last[arb][0] + rng.randint(4, 15)) & 0xF
            msg = _with_counter(last[arb][1], ctr)
            arb, payload = encode_can(msg, arb & 0x3F)
            last[arb] = (ctr, msg, payload)
            c.records.append((arb, 0, payload))
            c.intact.append(msg)
        else:
            typ, body = _crafted(rng)
            typ &= 0x1F  # only 5 bits of type in an 11-bit id
            if _decodes(typ, body):  # an undefined type folded onto a defined one
                typ = 0
            arb = typ << 6 | rng.choice(nodes)
            c.records.append((arb, 0, bytes((e2e_crc(arb, bytes(body)),)) + bytes(body)))
            c.corrupt += 1
    return c


def _decodes(typ: int, body: bytes) -> bool:
    """Whether a body is a valid message of type ``typ``."""
    try:
        unpack_body(typ, body)
    except DecodeError:
        return False
    return True


@dataclass
class Run:
    accepted: list[Message]
    errors: Counter[Reason]
    seconds: float
    ignored: int = 0  # Status pages 6..15: passed the CRC (a collision, here), not delivered


def run_serial(corpus: SerialCorpus, check_counters: bool, seed: int = 0) -> Run:
    """Feed the stream in random pieces of 1..64 bytes: chunk boundaries must not matter.
    (All at time 0, as the C run: the serial counters never time out here.)"""
    rng = random.Random(seed)
    dec = StreamDecoder(check_counters=check_counters)
    out: list[Message] = []
    data = corpus.stream
    t0 = time.perf_counter()
    i = 0
    while i < len(data):
        n = rng.randint(1, 64)
        out.extend(dec.feed(data[i : i + n], 0))
        i += n
    return Run(out, dec.errors, time.perf_counter() - t0, dec.ignored)


def run_can(corpus: CanCorpus, check_counters: bool) -> Run:
    dec = CanDecoder(check_counters=check_counters)
    out: list[Message] = []
    t0 = time.perf_counter()
    for i, (arb, flags, data) in enumerate(corpus.records):
        msg = dec.feed(arb, data, i * 1000, is_extended_id=bool(flags & 1),
                       is_remote_frame=bool(flags & 2))
        if msg is not None:
            out.append(msg)
    assert dec.received + sum(dec.errors.values()) + dec.ignored == len(corpus.records)
    return Run(out, dec.errors, time.perf_counter() - t0, dec.ignored)


def _match(expected: list[Message], got: list[Message]) -> tuple[int, int]:
    """(expected frames not found, extra frames), matching in order with a short look-ahead
    so that one lost frame does not shift the rest."""
    i = extra = lost = 0
    for m in got:
        for k in range(i, min(i + 4, len(expected))):
            if m == expected[k]:
                lost += k - i
                i = k + 1
                break
        else:
            extra += 1
    return lost + len(expected) - i, extra


def check(name: str, corpus: Corpus, loose: Run, strict: Run) -> dict[str, object]:
    """Assert the invariants in the module docstring; return the figures."""
    missing, collisions = _match(corpus.intact, loose.accepted)
    assert missing == 0, f"{name}: {missing} intact frames not recovered (counters off)"
    # a corrupt input that passed the CRC as an unknown Status page is ignored: a collision
    collisions += loose.ignored
    assert sum(loose.errors.values()) + collisions >= corpus.corrupt, f"{name}: uncounted input"
    lost, extra = _match(corpus.good, strict.accepted)
    assert lost <= collisions, f"{name}: {lost} good frames lost, only {collisions} collisions"
    assert extra <= collisions, f"{name}: {extra} unexpected frames accepted"
    return {
        "inputs": corpus.inputs,
        "input kinds": dict(corpus.kinds),
        "good frames": len(corpus.good),
        "good recovered": len(corpus.good) - lost,
        "refused by reason": {r.name.lower(): strict.errors[r] for r in Reason},
        "crc collisions accepted": collisions,
        "of which ignored (unknown Status page)": loose.ignored,
        "python seconds": round(strict.seconds, 2),
    }


def _line(msg: Message, node: int | None = None) -> str:
    vals = [int(getattr(msg, f.name)) for f in dataclasses.fields(msg)]
    s = " ".join(map(str, [KIND[type(msg)], *vals]))
    return s if node is None else f"{s} {node}"


def build_harness(out_dir: Path, sanitize: bool = True) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc not found")
    exe = out_dir / ("mp_harness_san" if sanitize else "mp_harness")
    cmd = [gcc, *C_FLAGS, *(SANITIZE if sanitize else ["-O2"]), "-o", str(exe),
           *(str(C_DIR / f) for f in ("maglev_protocol.c", "mp_rig.c", "mp_harness.c"))]
    subprocess.run(cmd, check=True)
    return exe


def run_c(exe: Path, serial: SerialCorpus, can: CanCorpus, strict_serial: Run,
          strict_can: Run, work: Path) -> dict[str, object]:  # fmt: skip
    """Run the corpus through the sanitized C harness and compare with Python, exactly."""
    (work / "serial.bin").write_bytes(serial.stream)
    with open(work / "can.bin", "wb") as f:
        for arb, flags, data in can.records:
            f.write(arb.to_bytes(4, "little") + bytes((flags, len(data))) + data)
    t0 = time.perf_counter()
    proc = subprocess.run([str(exe), "fuzz", str(work / "serial.bin"), str(work / "can.bin")],
                          capture_output=True, text=True)  # fmt: skip
    seconds = time.perf_counter() - t0
    assert proc.returncode == 0, f"C harness failed ({proc.returncode}): {proc.stderr[-2000:]}"
    assert "runtime error" not in proc.stderr and "Sanitizer" not in proc.stderr, proc.stderr
    lines = proc.stdout.splitlines()
    cut = next(i for i, s in enumerate(lines) if s.startswith("SERIAL END"))
    c_serial, c_can = lines[:cut], lines[cut + 1 : -1]
    py_serial = [_line(m) for m in strict_serial.accepted]
    py_can = _can_lines(can)
    counts = " ".join(str(strict_serial.errors[r]) for r in Reason)
    want = f"SERIAL END {len(py_serial)} {counts} {strict_serial.ignored}"
    assert lines[cut] == want, (lines[cut], want)
    assert _digest(c_serial) == _digest(py_serial), "C and Python accept different serial frames"
    counts = " ".join(str(strict_can.errors[r]) for r in Reason)
    want = f"CAN END {len(py_can)} {counts} {strict_can.ignored}"
    assert lines[-1] == want, (lines[-1], want)
    assert _digest(c_can) == _digest(py_can), "C and Python accept different CAN frames"
    return {"c seconds (sanitized)": round(seconds, 2), "c findings": 0,
            "c accepted serial": len(c_serial), "c accepted can": len(c_can)}  # fmt: skip


def _can_lines(can: CanCorpus) -> list[str]:
    dec = CanDecoder()
    out = []
    for i, (arb, flags, data) in enumerate(can.records):
        msg = dec.feed(arb, data, i * 1000, is_extended_id=bool(flags & 1),
                       is_remote_frame=bool(flags & 2))
        if msg is not None:
            out.append(_line(msg, arb & 0x3F))
    return out


def _digest(lines: list[str]) -> str:
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


def fuzz(inputs: int, seed: int, with_c: bool) -> dict[str, object]:
    serial = make_serial_corpus(inputs, seed)
    can = make_can_corpus(inputs, seed)
    s_loose, s_strict = run_serial(serial, False, seed), run_serial(serial, True, seed + 1)
    c_loose, c_strict = run_can(can, False), run_can(can, True)
    report: dict[str, object] = {
        "serial": {**check("serial", serial, s_loose, s_strict), "bytes": len(serial.stream)},
        "can": check("can", can, c_loose, c_strict),
    }
    if with_c:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            exe = build_harness(work)
            report["c"] = run_c(exe, serial, can, s_strict, c_strict, work)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--inputs", type=_positive_int, default=1_000_000,
                        help="inputs per decoder, >= 1 (default: 1000000)")
    parser.add_argument("--seed", type=int, default=1, help="corpus seed (default: 1)")
    parser.add_argument("--no-c", action="store_true", help="skip the sanitized C run")
    args = parser.parse_args(argv)
    if not args.no_c and shutil.which("gcc") is None:
        parser.exit(2, f"{parser.prog}: error: gcc not found on PATH: install it for the "
                       "sanitized C run, or pass --no-c\n")
    t0 = time.perf_counter()
    report = fuzz(args.inputs, args.seed, not args.no_c)
    for section, figures in report.items():
        print(f"[{section}]")
        for k, v in figures.items():  # type: ignore[attr-defined]
            print(f"  {k}: {v}")
    print(f"all invariants held; {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
