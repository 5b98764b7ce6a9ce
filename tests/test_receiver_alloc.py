"""The serial receive and send path allocates nothing per cycle in steady state (issue 16,
Build 3): 1,000 read+write cycles of an armed `SerialTransport` over a real pty against the
fake rig (tests/fake_rig.py, in a process of its own: its allocations are not this
process's, and it shares no GIL), the caller keeping every sample `read` returned.

What is counted: tracemalloc's blocks still allocated after the 1,000 cycles minus those
before them, whose allocating frame is in maglev_hil/ or firmware_protocol/, leaving out:
int objects (28, 32, 36 bytes: an int above 256 is a heap object in CPython, so a counter
passing 256 during the window holds one: a value, not a per-cycle allocation), and what a
refused frame keeps (the decoder's `last_error`, the counts by reason: a fake rig that
skipped ticks on a loaded machine sends a counter jump, refused; a refusal, not a cycle).
Holding every sample makes a new sample per read (main's: a SensorSample, its floats) show
as blocks. Temporaries freed within the cycle (ints, floats) are not counted: tracemalloc
sees only what is still allocated. No timing is asserted: the reads wait up to 50 ms.
"""

from __future__ import annotations

import inspect
import random
import subprocess
import sys
import time
import tracemalloc
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware_protocol import DecodeError, SensorFrame, StatusSummary, StreamDecoder, encode_serial
from maglev_hil.link import serial_rx
from maglev_hil.link.serial_rx import SerialReader
from maglev_hil.transport import make_drive
from maglev_hil.transport.serial import SerialTransport
from maglev_hil.transport.wire import WireTransport

MS = 1_000_000
CYCLES = 1000
WARM_UP = 300
#: int objects (one and two 30-bit digits): values, left out (module docstring)
_INT_SIZES = {sys.getsizeof(1 << 10), sys.getsizeof(1 << 40), sys.getsizeof(1 << 70)}


def _lines(fn: object) -> tuple[str, range]:
    lines, first = inspect.getsourcelines(fn)  # type: ignore[arg-type]
    return inspect.getsourcefile(fn) or "", range(first, first + len(lines))  # type: ignore[arg-type]


#: where a refusal is counted and kept (left out: module docstring)
_REFUSAL = [_lines(f) for f in (StreamDecoder.refuse, WireTransport._count_errors,
                                DecodeError.__init__)]
_FAST_REFUSAL = next(i + 1 for i, ln in enumerate(inspect.getsource(serial_rx).splitlines())
                     if "dec.refuse(" in ln)
_REFUSAL.append((serial_rx.__file__, range(_FAST_REFUSAL, _FAST_REFUSAL + 1)))


#: The fake rig in a process: prints its pty, runs until its stdin closes.
_RIG = ("import sys; from fake_rig import FakeRig, Script\n"
        "with FakeRig('serial', Script()) as rig:\n"
        "    print(rig.path, flush=True); sys.stdin.read()\n")


@pytest.fixture(scope="module")
def armed() -> Iterator[SerialTransport]:
    rig = subprocess.Popen([sys.executable, "-c", _RIG], cwd=Path(__file__).parent,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert rig.stdout is not None
        t = SerialTransport(rig.stdout.readline().strip(), period_s=1e-3, watchdog_ms=250)
        t.open()
        t.arm()
        try:
            yield t
        finally:
            t.close()
    finally:
        rig.communicate(timeout=30)


def _cycles(t: SerialTransport, held: list, n: int) -> int:
    """n read+write cycles as the loop does them; every sample kept in `held`."""
    seq = got = 0
    for i in range(n):
        now = time.monotonic_ns()
        s = t.read(now + 50 * MS, now)
        held[i] = s
        if s is not None:
            seq = s.seq
            got += 1
        t.write(make_drive(seq, 0.25))
    return got


def _refusal(tb: tracemalloc.Traceback) -> bool:
    return any(f.filename == path and f.lineno in lines for f in tb for path, lines in _REFUSAL)


def _ours(snapshot: tracemalloc.Snapshot) -> Counter[tracemalloc.Traceback]:
    """Blocks by traceback, allocated in maglev_hil/ or firmware_protocol/ (innermost
    frame), not ints, not a refusal's."""
    snap = snapshot.filter_traces((
        tracemalloc.Filter(True, "*/maglev_hil/*"),
        tracemalloc.Filter(True, "*/firmware_protocol/*"),
    ))
    return Counter(t.traceback for t in snap.traces
                   if t.size not in _INT_SIZES and not _refusal(t.traceback))


def test_a_thousand_serial_cycles_allocate_nothing(armed: SerialTransport) -> None:
    held: list = [None] * CYCLES
    _cycles(armed, held, WARM_UP)
    tracemalloc.start(4)
    try:
        before = _ours(tracemalloc.take_snapshot())
        got = _cycles(armed, held, CYCLES)
        after = _ours(tracemalloc.take_snapshot())
    finally:
        tracemalloc.stop()
    grown = after.copy()
    grown.subtract(before)
    blocks = sum(grown.values())  # net: a block freed and one made elsewhere is 0
    where = "\n".join(f"{n:+d} at {tb.format()[-2:]}" for tb, n in grown.most_common(5) if n)
    assert got > CYCLES // 2, got  # a steady stream, not 1,000 empty reads
    assert blocks == 0, f"{blocks} blocks in {CYCLES} cycles, e.g.\n{where}"


def test_the_serial_reader_takes_what_the_stream_decoder_takes() -> None:
    """The reader's fast path against firmware_protocol's decoder on one noisy stream cut at
    random places: the same frames out (fields, in order), the same refusals by reason."""
    rng = random.Random(16)
    stream = bytearray()
    for k in range(3000):
        if k % 97 == 5:
            stream += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30)))
        if k % 50 == 7:
            stream += encode_serial(StatusSummary(k & 0xF, 1, 0, 3, 0))
        f = encode_serial(SensorFrame(k & 0xFF, (k * 1000) & 0x3FFF, rng.randrange(-16384, 16384),
                                      rng.randrange(-16384, 16384), rng.choice((0, 5, 6, 13))))
        if k % 61 == 3:  # a bit flipped: a CRC (or COBS) refusal
            f = bytearray(f)
            f[rng.randrange(1, 10)] ^= 1 << rng.randrange(8)
        if k % 89 == 11:  # a jump of the alive counter
            continue
        stream += f
    ref = StreamDecoder()
    expect = ref.feed(bytes(stream), 0)
    got: list = []
    reader = SerialReader(StreamDecoder(),
                          lambda *fields: got.append(SensorFrame(*fields[:5])),
                          lambda m, t: got.append(m))
    i = 0
    while i < len(stream):
        n = rng.randrange(1, 200)
        reader.scan(reader.put(bytes(stream[i:i + n])), 0)
        i += n
    assert got == expect and len(got) > 2500
    assert reader.decoder.errors == ref.errors and sum(ref.errors.values()) > 50
