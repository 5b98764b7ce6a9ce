"""The rig's memory stays bounded however long it runs (issue 14, item 7): its records are
fixed-size rings that never grow or copy inside the loop, commands ignored while idle are
counted and not stored, and a `--log` writer still keeps every row of the run.

In process and fast: the rig model and its link logic driven cycle by cycle as the rig
process drives them (`rig.process.RigLoop` adds only the clock and the port). The long,
real-time figures come from `tools/bench_rig_memory.py`.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time
import tracemalloc
from collections import Counter

import numpy as np
import pytest

from maglev_hil.config import DEFAULT_PLANT, load_plant
from maglev_hil.link.codec import ControlReply, HostCodec, RigCodec, SensorFrame
from maglev_hil.rig import Rig
from maglev_hil.rig.endpoint import RigEndpoint
from maglev_hil.rig.logwriter import LogWriter
from maglev_hil.rig.rowring import RowRing

MS = 1_000_000
ROW = struct.Struct("<qq")
DTYPE = np.dtype([("k", "<i8"), ("v", "<i8")])


class Bench:
    """A rig and its endpoint, with a host that arms it and answers every frame."""

    def __init__(self, capacity: int, armed: bool = True) -> None:
        self.rig = Rig(load_plant(DEFAULT_PLANT), period_s=1e-3, seed=0, watchdog_ms=250,
                       capacity=capacity)
        self.ep = RigEndpoint(self.rig, RigCodec(), errors=Counter(), capacity=capacity)
        self.host = HostCodec(tag=7)
        self.k = 0
        self._control(self.host.version_request())
        if armed:
            self.host.accept_arm(self._control(self.host.arm_request()))

    def _control(self, req: object) -> ControlReply:
        t = self.k * MS
        (reply,) = [m for m in self.ep.on_message(req, t, t) if isinstance(m, ControlReply)]
        return reply

    def cycles(self, n: int) -> None:
        ep, host = self.ep, self.host
        for _ in range(n):
            t = self.k * MS
            frame = next(m for m in ep.tick(t) if isinstance(m, SensorFrame))
            ep.sent(frame.seq, t + 1)  # (a send time of 0 means "not sent")
            ep.on_message(host.coil_command(frame.seq, 0.01, 0.0, True), t + MS // 4, t)
            self.k += 1


def _buffers(b: Bench) -> list[tuple[int, int]]:
    rings = [b.rig.record, b.ep.record.tx, b.ep.record.rx]
    return [(id(r.buf), len(r.buf)) for r in rings]


def test_a_long_armed_run_keeps_the_same_fixed_buffers_and_counts_what_they_dropped():
    b = Bench(capacity=512)
    before = _buffers(b)
    b.cycles(3000)
    assert _buffers(b) == before  # never grown, never replaced
    rec, tx, rx = b.rig.record, b.ep.record.tx, b.ep.record.rx
    assert b.rig.sm.armed and b.ep.commands_obeyed == 3000
    assert (rec.n, tx.n, rx.n) == (3000, 3000, 3000)
    for ring in (rec, tx, rx):
        assert len(ring) == 512 and ring.dropped == 3000 - 512
    assert rec["t_ns"].tolist() == [k * MS for k in range(3000 - 512, 3000)]  # the newest
    assert b.ep.summary()["rtt_us"]["n"] == 3000


def test_a_long_armed_run_allocates_nothing_that_stays():
    """Past the rings' first fill, cycles leave no memory behind (the round trips go to a
    preallocated histogram, not a list). What the rig does hold changes by at most a block
    of sensor noise (16 kB, drawn ahead); anything kept per cycle, even 5 bytes, is more
    over 5000 cycles (the growing records before the rings: 500 kB)."""
    b = Bench(capacity=256)
    tracemalloc.start()
    try:
        b.cycles(1000)  # every object the cycles replace is now a traced one
        start = tracemalloc.get_traced_memory()[0]
        b.cycles(5000)
        grown = tracemalloc.get_traced_memory()[0] - start
    finally:
        tracemalloc.stop()
    assert grown < 24_000, f"{grown} bytes kept over 5000 cycles"


def test_commands_ignored_while_idle_are_counted_not_stored():
    b = Bench(capacity=64, armed=False)
    b.cycles(500)
    assert not b.rig.sm.armed
    assert b.ep.commands == b.ep.commands_ignored == 500 and b.ep.commands_obeyed == 0
    assert b.ep.record.rx.n == 0 and b.ep.summary()["commands_ignored"] == 500


def test_the_log_writer_keeps_every_row_of_a_run_longer_than_its_rings(tmp_path):
    b = Bench(capacity=2048)
    log = tmp_path / "rig.npz"
    writer = LogWriter(log, {"rig": b.rig.record, **b.ep.record.rings()},
                       interval_s=0.001).start()
    for _ in range(12):
        b.cycles(500)
        time.sleep(0.002)  # the loop's waits (select), where the writer runs
    writer.stop()
    report = writer.report()
    writer.finish({"extra": np.arange(3)})
    assert report["lost"] == {"rig": 0, "tx": 0, "rx": 0}
    assert report["rows"] == {"rig": 6000, "tx": 6000, "rx": 6000}
    with np.load(log) as d:
        assert d["rig_t_ns"].tolist() == [k * MS for k in range(6000)]
        assert d["tx_seq"].tolist() == list(range(6000))
        assert np.all(d["rx_obeyed"] == 1) and d["rx_t_ns"].size == 6000
        assert d["extra"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.npz"]  # no spill left


def test_rows_a_ring_overwrote_before_the_writer_took_them_are_counted(tmp_path):
    ring = RowRing(ROW, DTYPE, 16)
    writer = LogWriter(tmp_path / "x.npz", {"x": ring})  # not started: stop() drains once
    for k in range(40):
        ring.append(k, -k)
    writer.stop()
    assert writer.report()["lost"] == {"x": 24} and writer.report()["rows"] == {"x": 16}
    writer.finish()
    with np.load(tmp_path / "x.npz") as d:
        assert d["x_k"].tolist() == list(range(24, 40)) and d["x_v"].tolist()[0] == -24


@pytest.mark.parametrize("capacity", [1, 5, 8])
def test_the_ring_keeps_the_newest_rows_in_order_across_its_end(capacity):
    ring = RowRing(ROW, DTYPE, capacity)
    taken: list[int] = []
    start = 0
    for k in range(23):
        ring.append(k, 2 * k)
        if k % 3 == 0:  # a writer taking now and then
            first, data = ring.since(start)
            got = np.frombuffer(data, DTYPE)
            assert got["k"].tolist() == list(range(first, k + 1))
            taken += got["k"].tolist()
            start = first + got.size
    w = ring.window()
    assert w["k"].tolist() == list(range(23 - min(23, capacity), 23))
    assert w["v"].tolist() == [2 * k for k in w["k"]]
    assert ring.dropped == 23 - len(ring) and taken == sorted(set(taken))


def _rig_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "maglev_hil", "rig", "--pty", "--no-rt",
                           "--json", *args], capture_output=True, text=True, timeout=120)


def test_the_rig_process_log_holds_every_row_it_counted_and_nothing_is_left_beside_it(
        tmp_path):
    log = tmp_path / "rig.npz"
    proc = _rig_cli("--duration", "1.5", "--log", str(log))
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout.splitlines()[-1])["record"]
    assert record["log"] == str(log) and record["dropped"] == {"rig": 0, "tx": 0, "rx": 0}
    with np.load(log) as d:
        assert d["rig_t_ns"].size == record["rows"]["rig"] >= 1500
        assert np.all(np.diff(d["rig_t_ns"]) == MS)  # every cycle, in order
        assert d["tx_seq"].tolist() == list(range(record["rows"]["tx"]))
        assert json.loads(str(d["summary_json"]))["record"] == record
    assert [p.name for p in tmp_path.iterdir()] == ["rig.npz"]


def test_without_a_log_the_rig_reports_what_its_window_holds():
    proc = _rig_cli("--duration", "0.5")
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout.splitlines()[-1])["record"]
    assert record["log"] is None and record["held"]["rig"] == record["rows"]["rig"] >= 500
    assert record["dropped"] == {"rig": 0, "tx": 0, "rx": 0}


def test_a_log_that_cannot_be_created_fails_before_the_run(tmp_path):
    proc = _rig_cli("--log", str(tmp_path / "no" / "such" / "rig.npz"))
    assert proc.returncode == 2 and proc.stdout == ""  # no pty offered: the rig never ran
    assert proc.stderr.count("\n") == 1 and "--log:" in proc.stderr
