"""Telemetry pieces without a run: the option syntax, the derived series and events, the
sink's drop accounting, the blueprint."""

from __future__ import annotations

import argparse
import threading

import numpy as np
import pytest

from maglev_hil import records
from maglev_hil.records import FLAG_FINAL, FLAG_FRAME
from maglev_hil.telemetry import TelemetryOptionError, layout, outputs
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


def test_every_record_field_is_in_the_recording_under_its_name():
    assert set(layout.RECORD_FIELDS) | {layout.CYCLE} == set(records.NAMES)
    plotted = {p.rsplit("/", 1)[1] for p in layout.plotted_entities()}
    assert plotted <= set(records.NAMES) | {"setpoint_m", "period_error_ns", "frame",
                                            "slots_skipped"}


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
