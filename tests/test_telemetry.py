"""Telemetry pieces without a run: the option syntax, the derived series and events, the
sink's drop accounting, the blueprint."""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np
import pytest

from maglev_hil import records
from maglev_hil.records import FLAG_FINAL, FLAG_FRAME
from maglev_hil.telemetry import TelemetryOptionError, layout, outputs, plots
from maglev_hil.telemetry import sink as sink_mod
from maglev_hil.telemetry.options import parse_record, parse_rerun


# -- option syntax ---------------------------------------------------------------------------
def test_rerun_modes_default_to_loopback_and_rerun_s_port():
    spawn, connect, serve = (parse_rerun(m) for m in ("spawn", "connect", "serve"))
    assert (spawn.kind, spawn.host, spawn.port) == ("spawn", "127.0.0.1", 9876)
    assert connect.target == "rerun+http://127.0.0.1:9876/relay"
    assert (serve.kind, serve.host, serve.port) == ("serve", "127.0.0.1", 9876)
    assert serve.url == "rerun+http://127.0.0.1:9876/relay"


@pytest.mark.parametrize("text, host, port", [
    ("serve=9000", "127.0.0.1", 9000), ("serve=:9001", "127.0.0.1", 9001),
    ("serve=localhost:9002", "127.0.0.1", 9002), ("serve=[::1]:9003", "::1", 9003),
    ("serve=0.0.0.0:9004", "0.0.0.0", 9004),  # an address given: the user's choice
])
def test_serve_addresses(text, host, port):
    o = parse_rerun(text)
    assert (o.host, o.port) == (host, port)


@pytest.mark.parametrize("text, url", [
    ("connect=9", "rerun+http://127.0.0.1:9/relay"),
    ("connect=10.0.0.2:9876", "rerun+http://10.0.0.2:9876/relay"),
    ("connect=rerun+http://127.0.0.1:9877/relay", "rerun+http://127.0.0.1:9877/relay"),
    ("connect=rerun+http://127.0.0.1:9877/proxy", "rerun+http://127.0.0.1:9877/proxy"),
    ("connect=rerun+http://127.0.0.1:9877", "rerun+http://127.0.0.1:9877/relay"),
])
def test_connect_urls(text, url):
    assert parse_rerun(text).target == url


@pytest.mark.parametrize("text", ["show", "serve=99999", "serve=example.com:9000",
                                  "connect=http://127.0.0.1:9876/proxy",
                                  "connect=rerun+http://127.0.0.1:9876/other", "spawn=x",
                                  "serve=[::1"])
def test_bad_rerun_modes_are_usage_errors(text):
    with pytest.raises(argparse.ArgumentTypeError):
        parse_rerun(text)


def test_record_must_be_an_rrd():
    assert parse_record("a/b.rrd").target == "a/b.rrd"
    with pytest.raises(argparse.ArgumentTypeError):
        parse_record("run.npz")


def test_duplicate_outputs_and_shared_ports_are_refused():
    ns = argparse.Namespace(rerun=[parse_rerun("connect"), parse_rerun("connect")], record=None)
    with pytest.raises(TelemetryOptionError, match="given twice"):
        outputs(ns)
    ns = argparse.Namespace(rerun=[parse_rerun("spawn"), parse_rerun("serve")], record=None)
    with pytest.raises(TelemetryOptionError, match="port 9876"):
        outputs(ns)
    ns = argparse.Namespace(rerun=[parse_rerun("spawn"), parse_rerun("serve=9877"),
                                   parse_rerun("connect=9999")],
                            record=parse_record("x.rrd"))
    assert [o.kind for o in outputs(ns)] == ["spawn", "serve", "connect", "record"]


# -- derived series and events ---------------------------------------------------------------
def _block() -> np.ndarray:
    """8 cycles and the final row: coils on at 0, slot 3 skipped before cycle 3, no sample
    in cycle 5, a fault at cycle 6, coils off at 7, then the final row."""
    n = 9
    cyc = np.arange(n)
    slot = np.array([0, 1, 2, 4, 5, 6, 7, 8, 8])
    lat = np.array([10, 20, 30, 40, 50, 60, 70, 80, 0]) * 1000
    enable = np.array([1, 1, 1, 1, 1, 1, 1, 0, 0], bool)
    fault = np.array([0, 0, 0, 0, 0, 0, 4, 4, 4])
    flags = np.full(n, FLAG_FRAME)
    flags[5] = 0
    flags[8] = FLAG_FINAL
    return records.build(n, cycle=cyc, slot=slot, t_s=slot * 1e-3, wake_latency_ns=lat,
                         enable=enable, fault=fault, flags=flags)


def _events(blocks: list[np.ndarray]) -> list[tuple[int, str]]:
    d = layout.Deriver(1_000_000, fault_names={4: "ENVELOPE"})
    out = []
    for b in blocks:
        out += [(e.cycle, e.level) for e in d.events(b)]
        d.advance(b)
    return out


def test_events_from_the_record():
    b = _block()
    d = layout.Deriver(1_000_000, fault_names={4: "ENVELOPE"})
    ev = d.events(b)
    texts = [(e.cycle, e.level, e.text) for e in ev]
    assert texts[0] == (0, "INFO", "coils enabled (cycle 0)")
    assert (3, "WARN", "deadline missed: 1 slot(s) skipped before cycle 3") in texts
    assert (5, "WARN", "no new sensor sample in cycle 5") in texts
    assert (6, "INFO", "sensor samples resumed at cycle 6") in texts
    assert any(c == 6 and lvl == "ERROR" and "ENVELOPE" in t for c, lvl, t in texts)
    assert (7, "INFO", "coils disabled (cycle 7)") in texts
    assert texts[-1][0] == 8 and "run ended after 8 cycles" in texts[-1][2]
    assert len(texts) == 7


@pytest.mark.parametrize("cut", [1, 3, 4, 5, 6, 8])
def test_events_do_not_depend_on_where_blocks_split(cut):
    b = _block()
    assert _events([b[:cut], b[cut:]]) == _events([b])


def test_period_error_follows_from_slots_and_latencies():
    b = _block()
    d = layout.Deriver(1_000_000)
    ok, err = d.period_error(b)
    # wake_k = t0 + slot_k T + lat_k: the interval minus T, for cycles 1..7 (not the final row)
    assert ok.tolist() == [False, True, True, True, True, True, True, True, False]
    assert err.tolist() == [10_000, 10_000, 1_010_000, 10_000, 10_000, 10_000, 10_000]
    free = layout.Deriver(1_000_000, free_run=True)
    assert not free.period_error(b)[0].any()


def test_every_late_wake_up_is_an_event_and_a_deadline_marker():
    b = _block()
    b["wake_latency_ns"][4] = 5_200_000  # 5.2 ms late, no slot skipped after it
    ev = layout.Deriver(1_000_000).events(b)
    late = [e for e in ev if e.text.startswith("late wake-up")]
    assert [(e.cycle, e.text, e.marker) for e in late] == [
        (4, "late wake-up: 5.200 ms after its deadline (cycle 4)", "deadline")]
    assert {e.marker for e in ev if "deadline missed" in e.text} == {"deadline"}
    assert [e.cycle for e in ev if e.marker == "fault"] == [6]
    assert [e.cycle for e in ev if e.marker == "disarm"] == [7, 8]  # coils off, the end
    assert not [e for e in layout.Deriver(1_000_000, free_run=True).events(b)
                if e.marker == "deadline"]  # free-run has no deadline


def test_every_record_field_is_in_the_recording_under_its_name():
    assert set(layout.RECORD_FIELDS) | {layout.CYCLE} == set(records.NAMES)


def test_each_plot_is_one_entity_of_its_series_in_engineering_units():
    b = _block()
    b["y_m"] = np.linspace(-5e-3, 0, b.size)
    b["u_cmd_v"] = 1.25
    ok, err = layout.Deriver(1_000_000).period_error(b)
    vals = plots.Plotter(plots.Limits(-10.0, 10.0, 0.01, 4e-6, 1_000_000)).values(b, ok, err)
    assert set(vals) == {p.entity for p in plots.PLOTS} - {plots.RESIDUAL.entity}
    for p in plots.PLOTS:
        if p.entity in vals:
            assert vals[p.entity][1].shape[1] == len(p.series), p
    mask, pos = vals[plots.POSITION.entity]
    assert mask is None and np.array_equal(pos[:, 0], b["y_m"] * 1e6)  # µm
    assert pos[:, 3].tolist() == [0.0] * b.size  # the set point on every row
    assert pos[:, 4].tolist() == [-10_000.0] * b.size and pos[0, 5] == 10_000.0
    volt = vals[plots.VOLTAGE.entity][1]
    assert volt[0, 1] == 1250.0 and (volt[0, 2], volt[0, 3]) == (-10_000.0, 10_000.0)  # mV
    tmask, timing = vals[plots.TIMING.entity]
    assert tmask.tolist() == [True] * 8 + [False]  # the final row is not a cycle
    assert timing[:, 0].tolist() == [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0]  # µs
    assert timing[:, 4].tolist() == [1000.0] * 8  # the deadline
    assert timing[3, 3] == 1010.0 and np.isnan(timing[0, 3])  # period error where it exists


def test_the_residual_starts_once_x1_has_settled_with_its_running_sigma():
    n = plots.SETTLE_ROWS + 50
    x1 = np.full(n, 20e-6)
    x1[:10] = -3e-3  # the transient
    x1[plots.SETTLE_ROWS + 10:] = [30e-6, 10e-6] * 20
    b = records.build(n, cycle=np.arange(n), slot=np.arange(n), t_s=np.arange(n) * 1e-3,
                      y_m=x1, flags=FLAG_FRAME)
    p = plots.Plotter(plots.Limits(noise_std_m=4e-6))
    got = {}
    for part in (b[:60], b[60:]):  # across blocks
        ok, err = layout.Deriver(1_000_000).period_error(part)
        got[part[0]["cycle"]] = p.values(part, ok, err).get(plots.RESIDUAL.entity)
    mask, res = got[60]
    settled = 10 + plots.SETTLE_ROWS  # the first row after SETTLE_ROWS inside the band
    assert np.flatnonzero(mask)[0] == settled - 60 and got[0] is None
    tail = x1[settled:] * 1e6
    assert np.allclose(res[:, 0], tail)
    assert np.isclose(res[-1, 2] - res[-1, 1], 2 * np.std(tail, ddof=1))  # mean ± σ
    assert res[0, 3:].tolist() == [-4.0, 4.0]  # the sensor's noise, µm


def test_the_live_envelope_keeps_every_extreme_at_a_fifth_of_the_points():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(95, 3))
    v[17, 1] = np.nan
    rows, env = plots.envelope(v, 10)
    assert rows.tolist() == sorted(rows.tolist()) and rows.size == 20  # 10 buckets, 2 each
    for k, start in enumerate(range(0, 95, 10)):
        part = v[start:start + 10]
        assert np.array_equal(env[2 * k], np.nanmin(part, axis=0))
        assert np.array_equal(env[2 * k + 1], np.nanmax(part, axis=0))
    one_row = plots.envelope(v[:21], 10)[0]
    assert one_row.tolist() == [0, 9, 10, 19, 20]  # a one-row bucket is one point


def test_rig_time_is_rounded_to_the_rigs_nanosecond_not_truncated():
    t_ns = np.arange(20_001, dtype=np.int64) * 1_000_000
    t_s = (t_ns // 1000) * 1e-6  # as the loop makes it from the frame's µs
    assert (np.floor(t_s * 1e9).astype(np.int64) != t_ns).mean() > 0.2  # what truncation did
    assert np.array_equal(layout.rig_time_ns(t_s), t_ns)
    assert layout.rig_time_ns(np.array([np.nan])).tolist() == [0]


def test_the_blueprints_build():
    from maglev_hil.telemetry.blueprint import default_blueprint

    assert default_blueprint(live=True) is not None
    assert default_blueprint(live=False) is not None


# -- the sink's accounting -------------------------------------------------------------------
class _StuckSink(sink_mod.RerunSink):
    """A sink whose viewer never answers: its thread waits in 'connecting'."""

    release = threading.Event()

    def _open(self):  # noqa: ANN202
        self._phase = "connecting"
        self.release.wait(30)
        raise RuntimeError("released")


def test_a_stuck_output_drops_and_counts_every_block_and_closes_at_once(capsys):
    s = _StuckSink(parse_rerun("connect=9"), {"run": {"period_s": 1e-3}})
    block = records.empty(20)
    for _ in range(sink_mod.LIVE_QUEUE_BLOCKS + 30):
        s.write(block)  # never blocks: the queue is bounded
    s.close({})
    r = s.report()
    assert r["blocks"] == sink_mod.LIVE_QUEUE_BLOCKS + 30
    assert r["dropped_blocks"] == r["blocks"] and r["dropped_rows"] == 20 * r["blocks"]
    assert r["status"] == "unreachable" and "connecting" in r["error"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("maglev-hil: warning: telemetry: --rerun "
                                               "connect=")
    _StuckSink.release.set()


def test_a_record_output_that_cannot_finish_is_a_sink_error():
    class Broken(sink_mod.RerunSink):
        def _open(self):  # noqa: ANN202
            raise OSError("disk full")

    s = Broken(parse_record("x.rrd"), {"run": {}})
    s.write(records.empty(5))
    with pytest.raises(RuntimeError, match="1 of 1 blocks not written"):
        s.close({})


class _ViewerStream:
    """What the sink drives of a Rerun stream (send, flush, end, disconnect), to a viewer
    that takes nothing while `slow` is set: the sink's own pacing and accounting, which a
    real viewer cannot be made slow on cue for (tests/test_telemetry_live.py reads back
    what real viewers received)."""

    def __init__(self) -> None:
        self.slow = threading.Event()
        self.sends: list[np.ndarray] = []
        self.sends_while_slow = 0
        self.chunks = 0

    def send(self, block: np.ndarray) -> None:
        self.sends.append(block["cycle"].copy())
        self.sends_while_slow += self.slow.is_set()
        self.chunks += 1

    def flush(self, timeout_s: float) -> None:
        if self.slow.is_set():
            time.sleep(min(timeout_s, 0.01))
            raise RuntimeError("flush timed out")

    def end(self, extra: dict) -> None:
        pass

    def disconnect(self) -> None:
        pass


def _blocks(start: int, n: int, rows: int = 20) -> list[np.ndarray]:
    return [records.build(rows, cycle=np.arange(rows) + start + k * rows) for k in range(n)]


@pytest.fixture
def fast_sink(monkeypatch):
    """A live sink on a `_ViewerStream`, with its intervals and give-up scaled down."""
    for name, value in (("SEND_INTERVAL_S", 0.01), ("PROBE_INTERVAL_S", 0.01),
                        ("PROBE_TIMEOUT_S", 0.01), ("GIVE_UP_S", 0.1)):
        monkeypatch.setattr(sink_mod, name, value)
    stream = _ViewerStream()

    class Sink(sink_mod.RerunSink):
        def _open(self):  # noqa: ANN202
            return stream

    return Sink(parse_rerun("connect=9"), {"run": {}}), stream


def _wait(cond, timeout_s: float = 10.0) -> None:  # noqa: ANN001
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end
        time.sleep(0.005)


def test_a_slow_viewer_is_throttled_not_given_up_and_gets_every_row(fast_sink):
    s, stream = fast_sink
    for b in _blocks(0, 5):
        s.write(b)
    _wait(lambda: sum(x.size for x in stream.sends) == 100)  # delivered while it keeps up
    stream.slow.set()
    for b in _blocks(100, 50):
        s.write(b)
        time.sleep(0.005)  # 0.25 s of blocks: beyond the (scaled) give-up
    time.sleep(0.3)
    assert stream.sends_while_slow <= 2  # behind: held back, not piled into the SDK
    stream.slow.clear()
    _wait(lambda: sum(x.size for x in stream.sends) == 1100)
    s.close({})
    r = s.report()
    assert (r["status"], r["dropped_blocks"], r["blocks"]) == ("ok", 0, 55), r
    assert np.array_equal(np.concatenate(stream.sends), np.arange(1100))  # in order, all
    assert len(stream.sends) < 55  # what waited went in larger sends


def test_a_viewer_behind_past_its_backlog_loses_the_oldest_rows_not_the_end(
        fast_sink, monkeypatch):
    monkeypatch.setattr(sink_mod, "LIVE_BACKLOG_ROWS", 200)
    s, stream = fast_sink
    s.write(_blocks(0, 1)[0])
    _wait(lambda: len(stream.sends) == 1)
    stream.slow.set()
    for b in _blocks(20, 30):
        s.write(b)
        time.sleep(0.003)
    time.sleep(0.1)
    stream.slow.clear()
    s.close({})
    r = s.report()
    got = np.concatenate(stream.sends)
    assert r["status"] == "ok" and r["dropped_rows"] == 620 - got.size > 0, r
    assert np.array_equal(got[-200:], np.arange(420, 620))  # the run's last rows, all there
