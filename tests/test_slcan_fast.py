"""`transport.slcan_fast.FastSlcanBus` against python-can's own `slcanBus` on real framing:
each on a pty pair, the same bytes written in the same chunks, the same messages out (data,
remote, extended frames, OK and BEL answers between them), lines cut across reads kept, bad
lines raising what python-can raises. And the CAN transport opens it for slcan.

Deterministic on a loaded machine: after each chunk the test waits (select, generous bound)
until the bus's port holds every byte of it before reading, so what a read finds never
depends on when the kernel moved the bytes.
"""

from __future__ import annotations

import os
import pty
import random
import time
import tty
from collections.abc import Iterator

import can
import pytest
from can.interfaces.slcan import slcanBus

from maglev_hil.transport.can import _open_bus
from maglev_hil.transport.slcan_fast import FastSlcanBus

LINES = [b"t1230\r", b"t0C18DEADBEEF00112233\r", b"T1ABCDEF08" + b"0102030405060708\r",
         b"r7FF3\r", b"R000001002\r", b"\r", b"\a", b"t4561AA\r", b"z\r", b"V1013\r",
         b"t0001FF\r", b"N" + b"MGLV\r", b"t7FF800FF00FF00FF00FF\r"]


@pytest.fixture
def pair() -> Iterator[tuple[int, str]]:
    """(master fd, slave path) of a raw pty pair."""
    master, slave = pty.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def _open(kind: type, path: str) -> can.BusABC:
    return kind(path, sleep_after_open=0)


def _settle(bus: can.BusABC, n: int) -> None:
    """Until the bus's port holds `n` bytes (what was just written): 10 s at most."""
    end = time.monotonic() + 10.0
    while bus.serialPortOrig.in_waiting < n:  # type: ignore[attr-defined]
        assert time.monotonic() < end, "the pty did not deliver the bytes written"
        time.sleep(0.001)


def _frame(m: can.Message | None) -> tuple | None:
    if m is None:
        return None
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data))


def _drain(bus: can.BusABC) -> list[tuple | None]:
    """Every message readable now: recv(0) until None, and (python-can's, which returns
    None at a line that is no frame) until its port holds nothing more."""
    out = []
    while True:
        m = bus.recv(0.0)
        if m is not None:
            out.append(_frame(m))
        elif type(bus) is FastSlcanBus or not bus.serialPortOrig.in_waiting:  # type: ignore[attr-defined]
            return out


def _run(kind: type, master: int, path: str, chunks: list[bytes]) -> list:
    bus = _open(kind, path)
    try:
        os.read(master, 4096)  # the bus's own open command
        seen = []
        for c in chunks:
            os.write(master, c)
            _settle(bus, len(c))
            seen.append(_drain(bus))
        return seen
    finally:
        bus.shutdown()


def _chunks(data: bytes, rng: random.Random) -> list[bytes]:
    cuts = sorted(rng.sample(range(1, len(data)), 12))
    return [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True)]


@pytest.mark.parametrize("seed", range(4))
def test_the_same_messages_as_python_cans_slcan_for_any_cut_of_the_stream(seed):
    """Lines cut anywhere and joined several to a read: after each chunk both buses have
    given exactly the same messages; the fast one with recv(0) until its first None
    (python-can's stops at each line that is no frame, its port still readable)."""
    lines = random.Random(seed).choices(LINES, k=40)
    data = b"".join(lines)
    chunks = _chunks(data, random.Random(seed + 100))
    results = []
    for kind in (slcanBus, FastSlcanBus):
        master, slave = pty.openpty()
        tty.setraw(slave)
        try:
            results.append(_run(kind, master, os.ttyname(slave), chunks))
        finally:
            os.close(master)
            os.close(slave)
    stock, fast = results
    assert fast == stock
    frames = [f for step in fast for f in step]  # every frame, once, in order
    assert len(frames) == sum(1 for x in lines if x[:1] in (b"t", b"T", b"r", b"R"))


def test_a_line_cut_across_reads_is_kept_until_its_end(pair):
    master, path = pair
    bus = _open(FastSlcanBus, path)
    try:
        os.read(master, 4096)
        os.write(master, b"t0C18DEADBE")
        _settle(bus, 11)
        assert bus.recv(0.0) is None
        os.write(master, b"EF00112233\rt123")
        _settle(bus, 15)
        assert _drain(bus) == [(0x0C1, False, False, 8, bytes.fromhex("DEADBEEF00112233"))]
        os.write(master, b"0\r")
        _settle(bus, 2)
        assert _drain(bus) == [(0x123, False, False, 0, b"")]
    finally:
        bus.shutdown()


@pytest.mark.parametrize("line, error", [(b"tXYZ0\r", ValueError), (b"t12\r", IndexError),
                                         (b"t1\xff\xfe0\r", can.CanOperationError)])
def test_a_bad_line_raises_what_python_cans_slcan_raises(line, error):
    """A malformed line is python-can's ValueError or IndexError (its parser; the transport
    counts either as ``interface``), bytes that are no text its
    CanOperationError (from error_check). After it, the next line is read (python-can keeps
    undecodable bytes and fails every later line; this class drops the one line)."""
    raised = {}
    for kind in (slcanBus, FastSlcanBus):
        master, slave = pty.openpty()
        tty.setraw(slave)
        bus = _open(kind, os.ttyname(slave))
        try:
            os.read(master, 4096)
            os.write(master, line + b"t1230\r")
            _settle(bus, len(line) + 6)
            with pytest.raises(error) as exc:
                bus.recv(0.0)
            raised[kind] = type(exc.value)
            if kind is FastSlcanBus:
                assert _drain(bus) == [(0x123, False, False, 0, b"")]
        finally:
            bus.shutdown()
            os.close(master)
            os.close(slave)
    assert raised[slcanBus] is raised[FastSlcanBus]


def test_a_read_with_a_timeout_waits_for_the_line(pair):
    """recv(timeout) waits up to the timeout for a line, as python-can's does."""
    master, path = pair
    bus = _open(FastSlcanBus, path)
    try:
        os.read(master, 4096)
        t0 = time.monotonic()
        assert bus.recv(0.05) is None
        assert time.monotonic() - t0 >= 0.05
        os.write(master, b"t1230\r")
        assert _frame(bus.recv(10.0)) == (0x123, False, False, 0, b"")
    finally:
        bus.shutdown()


def test_the_can_transport_opens_slcan_through_the_fast_bus(pair):
    master, path = pair
    bus = _open_bus({"interface": "slcan", "channel": path, "sleep_after_open": 0,
                     "can_filters": [{"can_id": 0x123, "can_mask": 0x7FF}]})
    try:
        assert type(bus) is FastSlcanBus
        os.read(master, 4096)
        os.write(master, b"t4560\rt1230\r")  # the filter python-can applies still holds
        assert _frame(bus.recv(10.0)) == (0x123, False, False, 0, b"")
    finally:
        bus.shutdown()
