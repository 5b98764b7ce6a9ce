"""The web viewer in a real browser (tools/check_viewer.py's parts, a short version): Debian's
headless Chromium opens the page of `maglev-hil hub` before any run, and the viewer itself
(its Viewer Control state, `window._handle.viewer_state()`) must come to hold each run's last
row, with the default blueprint's views: a faulted main-job run streamed to the hub, then a
`simulate --rerun web` whose own page is opened after it has sent everything (a Wasm start
each: most of the cost). Timing-free: the hub and a served
simulation stay up until stopped, so the page may load as slowly as this shared machine
makes it; what is asserted is what the viewer ends up holding. The lag at 1 kHz is
check_viewer's figure (docs/telemetry.md).

Chromium and chromedriver come from the README's test command (tools/setup_test_packages.sh);
without them these tests fail, saying so."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from maglev_hil import exitcodes

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import check_viewer as cv  # noqa: E402

#: the viewer may need this long to start its Wasm app and take a run in on a loaded machine
WAIT_S = 180.0


def _wait_for(drv: Any, cond: Callable[[cv.ViewerState], bool], what: str) -> cv.ViewerState:
    end = time.monotonic() + WAIT_S
    st: Any = None
    while time.monotonic() < end:
        st = cv._state(drv)
        assert not (isinstance(st, str) and st.startswith("panic:")), st
        if isinstance(st, cv.ViewerState) and cond(st):
            return st
        time.sleep(0.2)
    raise AssertionError(f"the viewer did not {what} within {WAIT_S:g} s: {st}")


@pytest.fixture(scope="module")
def hub_page() -> Iterator[tuple[Any, cv.Proc, int]]:
    """A hub, and Chromium on its page (opened before any run): (driver, hub, relay port)."""
    missing = [exe for exe in (cv.CHROMIUM, cv.CHROMEDRIVER) if shutil.which(exe) is None]
    assert not missing, f"{missing}: run tools/setup_test_packages.sh (the README's test command)"
    port = cv.free_ports(2)
    hub = cv.Proc([*cv.PY, "hub", "--port", str(port), "--relay-port", str(port + 1)])
    drv = cv.browser(cv.CHROMIUM, cv.CHROMEDRIVER)
    try:
        drv.get(hub.wait_line(cv.URL_LINE, 60)[1])
        yield drv, hub, port + 1
    finally:
        drv.quit()
        hub.stop()
    assert hub.p.returncode == exitcodes.OK, "".join(hub.err)


def test_a_faulted_run_streamed_to_the_hub_is_shown_to_its_fault(hub_page, tmp_path):
    drv, hub, relay = hub_page
    run = subprocess.run([*cv.PY, "--transport", "virtual", "--free-run", "--duration", "0.6",
                          "--inject", "sensor-nan@300", "--rerun", f"connect={relay}",
                          "--json"], capture_output=True, text=True, timeout=120)
    assert run.returncode == exitcodes.SAFETY_FAULT, run.stderr
    summary = json.loads(run.stdout)
    assert summary["telemetry"]["outputs"][0]["status"] == "ok", summary["telemetry"]
    fault_ns = round(cv.run_end_s(summary) * 1e9)
    assert fault_ns == 300_000_000  # cycle 300 at 1 kHz
    st = _wait_for(drv, lambda s: s.rig_end_ns == [fault_ns], "hold the fault's row")
    assert "faults and events" in st.views and len(st.views) >= 8, st.views
    assert hub.poll() is None  # the hub outlives the run
    shot = Path(cv._shot(drv, tmp_path / "hub.png"))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000


def test_simulate_rerun_web_serves_a_page_that_shows_the_whole_run(hub_page):
    """Its own page, opened after the simulation has sent everything (the served recording
    stays up until Ctrl-C), shows every row: a page opened late gets the run from its start.
    The hub outlived the first test's run and this one."""
    drv, hub, _ = hub_page
    port = cv.free_ports(2)
    sim = cv.Proc([*cv.PY, "simulate", "--duration", "0.5", "--rerun", f"web={port}"])
    try:
        url = sim.wait_line(cv.URL_LINE, 120)[1]
        relay = f"rerun+http://127.0.0.1:{port + 1}/relay"
        assert url == f"http://127.0.0.1:{port}/?url=" + relay.replace(":", "%3A").replace(
            "/", "%2F").replace("+", "%2B")
        drv.get(url)
        st = _wait_for(drv, lambda s: len(s.rig_end_ns) == 1 and s.rig_end_ns[0]
                       >= 499_000_000, "hold the simulation's last row (rig time 0.5 s)")
        assert "faults and events" in st.views, st.views
        assert hub.poll() is None
    finally:
        sim.stop()
    assert sim.p.returncode == exitcodes.OK, "".join(sim.err)
    assert "Traceback" not in "".join(sim.err)


# -- the options, in process -----------------------------------------------------------------
def test_rerun_web_parses_to_a_page_and_a_relay_on_loopback():
    import argparse

    from maglev_hil.telemetry.options import parse_rerun

    o = parse_rerun("web")
    assert (o.kind, o.target, o.port, o.relay_port) == ("web", "127.0.0.1:9090", 9090, 9091)
    assert o.relay_url == "rerun+http://127.0.0.1:9091/relay"
    assert o.url == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9091%2Frelay"
    assert parse_rerun("web=8000").relay_port == 8001
    for bad, why in (("web=65535", "at most 65534"), ("web=x", "not a port number"),
                     ("web=0", "1..65535")):
        with pytest.raises(argparse.ArgumentTypeError, match=why):
            parse_rerun(bad)


def test_rerun_web_refuses_a_port_another_output_has():
    import argparse

    from maglev_hil.telemetry.options import TelemetryOptionError, outputs, parse_rerun

    for other in ("serve=9091", "spawn=9090", "web=9089"):
        args = argparse.Namespace(rerun=[parse_rerun("web=9090"), parse_rerun(other)],
                                  record=None)
        with pytest.raises(TelemetryOptionError, match="port 90(89|90|91) is also"):
            outputs(args)
    ok = argparse.Namespace(rerun=[parse_rerun("web=9090"), parse_rerun("serve=9092")],
                            record=None)
    assert [o.kind for o in outputs(ok)] == ["web", "serve"]


def test_the_viewer_state_is_read_from_its_protobuf():
    """check_viewer's reading of GetStateResponse, on a message built here field by field."""
    def msg(*fields: tuple[int, bytes | int]) -> bytes:
        out = b""
        for number, v in fields:
            if isinstance(v, int):
                out += _varint((number << 3) | 0) + _varint(v)
            else:
                out += _varint((number << 3) | 2) + _varint(len(v)) + v
        return out

    def timeline(name: bytes, end: int) -> bytes:
        return msg((1, msg((1, name))), (2, 2), (3, msg((2, end))))

    rec = msg((1, b"Recording:maglev-hil:x"), (2, timeline(b"cycle", 7)),
              (2, timeline(b"rig_time", 44_452_116)))
    raw = msg((1, b"about:recording"), (3, rec), (5, msg((1, b"id"), (3, b"faults and events"))),
              (6, b"0.47.0"))
    st = cv.viewer_state(raw)
    assert st.rig_end_ns == [44_452_116] and st.views == ["faults and events"]
    assert cv.viewer_state(msg((6, b"0.47.0"))).rig_end_ns == []


def _varint(x: int) -> bytes:
    out = b""
    while True:
        b, x = x & 0x7F, x >> 7
        out += bytes([b | (0x80 if x else 0)])
        if not x:
            return out
