"""Every output of a faulted run, read back: one real-time run of the main job on the virtual
rig, its sensor stuck from frame 1500 (a fault ~1.55 s in, exit 3), with `--log`,
`--record`, `--rerun connect` to Rerun's own server saving what it receives (`rerun
--save`, no window) and `--rerun serve` with a Rerun client saving what it receives. What
each output holds is what reached it, read back with Rerun's own reader: the rows before
the fault, the fault's marker, the plots in engineering units, and how few chunks the live
outputs took. One run (a module fixture) for all of it.

Timing apart: every assertion is about what the outputs hold, compared with the run's own
`--log`, never about how fast the machine was; the fault is the injected one (the virtual
rig's disc is too heavy to lift, so a stall cannot throw it out of the envelope)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from maglev_hil import exitcodes, records
from maglev_hil.telemetry import layout, plots
from maglev_hil.telemetry.reader import stream_rows
from maglev_hil.telemetry.viewer import port_open, viewer_command

STUCK_AT = 1500  # the injected fault's frame: ~1.5 s of rows before it
LIVE = ("connect", "serve")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rerun(*args: str) -> subprocess.Popen:
    cmd = viewer_command()
    assert cmd is not None
    return subprocess.Popen([*cmd, *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, "RUST_LOG": "off"})


def _until(what: str, ok: Any, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while not ok():
        assert time.monotonic() < end, what
        time.sleep(0.05)


@pytest.fixture(scope="module")
def faulted(tmp_path_factory, resting_rig_plant) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("faulted")
    files = {"record": d / "run.rrd", "connect": d / "connect.rrd", "serve": d / "serve.rrd"}
    log = d / "run.npz"
    cport, sport = _free_port(), _free_port()
    receiver = _rerun("--bind", "127.0.0.1", "--port", str(cport), "--save",
                      str(files["connect"]))
    procs = [receiver]
    try:
        _until("rerun --save did not listen", lambda: port_open("127.0.0.1", cport))
        job = subprocess.Popen(
            [sys.executable, "-m", "maglev_hil", "--transport", "virtual", "--duration", "10",
             "--rig-plant", str(resting_rig_plant), "--inject", f"stuck@{STUCK_AT}",
             "--log", str(log), "--record", str(files["record"]),
             "--rerun", f"connect={cport}", "--rerun", f"serve={sport}", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(job)
        assert job.stderr is not None
        seen = []
        while "serving on" not in (line := job.stderr.readline()):
            assert line, "".join(seen)
            seen.append(line)
        # a client of the served recording (its own relay on a free port, not 9876)
        procs.append(_rerun(f"rerun+http://127.0.0.1:{sport}/relay", "--port",
                            str(_free_port()), "--save", str(files["serve"])))
        stdout, stderr = job.communicate(timeout=120)
        assert job.returncode == exitcodes.SAFETY_FAULT, "".join(seen) + stderr
        _until("the receivers did not save the whole run", lambda: all(
            f.exists() and _has_summary(f) for f in files.values()), 30)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    return {"out": json.loads(stdout), "log": records.load(log), "files": files}


def _chunks(path: Path) -> list[Any]:
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a saved live stream has no footer
        r = RrdReader(str(path))
        return r.stream(store=r.recordings()[0]).to_chunks()


def _has_summary(path: Path) -> bool:
    """The run's summary document is the last thing a stream gets."""
    try:
        return any(c.entity_path == f"/{layout.SUMMARY}" for c in _chunks(path))
    except Exception:  # noqa: BLE001 - a file still being written
        return False


def _column(chunks: list[Any], entity: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(cycle, values) of an entity's component, in cycle order (values rows x series)."""
    cyc, vals = [], []
    for c in chunks:
        if c.entity_path == f"/{entity}" and not c.is_static:
            rb = c.to_record_batch()
            cyc.append(rb.column(rb.schema.get_field_index(layout.CYCLE)).to_numpy())
            vals += rb.column(rb.schema.get_field_index(name)).to_pylist()
    order = np.argsort(np.concatenate(cyc), kind="stable")
    return np.concatenate(cyc)[order], np.array(vals, dtype=np.float64)[order]


def test_the_last_500_rows_before_the_fault_are_in_every_output(faulted):
    log = faulted["log"]
    fault = int(np.flatnonzero(log["fault"] != 0)[0])
    assert fault >= STUCK_AT and fault >= 500
    before = log[fault - 500:fault]
    for kind, path in faulted["files"].items():
        rows = stream_rows(path)
        at = np.flatnonzero(rows["cycle"] == before["cycle"][0])
        assert at.size == 1, kind
        got = rows[int(at[0]):int(at[0]) + 500]
        for name in records.NAMES:  # bit for bit, NaN where NaN
            assert np.array_equal(got[name], before[name], equal_nan=got.dtype[name].kind == "f"), \
                (kind, name)
        assert rows.size == log.size, kind  # and nothing after it lost either: the end too
    outs = {o["output"]: o for o in faulted["out"]["telemetry"]["outputs"]}
    for kind in ("record", *LIVE):
        o = outs[kind]
        assert (o["status"], o["dropped_blocks"]) == ("ok", 0), o
        assert 0 <= o["close_wait_s"] < 10.0, o  # the final flush's wait, reported


def test_the_fault_is_a_marker_and_an_event_in_every_output(faulted):
    log = faulted["log"]
    fault_cycle = int(log["cycle"][np.flatnonzero(log["fault"] != 0)[0]])
    for kind, path in faulted["files"].items():
        chunks = _chunks(path)
        cyc, _ = _column(chunks, layout.MARKERS["fault"], "Scalars:scalars")
        assert cyc.tolist() == [fault_cycle], kind
        disarm, _ = _column(chunks, layout.MARKERS["disarm"], "Scalars:scalars")
        assert disarm[-1] == log["cycle"][-1], kind  # the final safe command
        texts = [t[0] for c in chunks if c.entity_path == f"/{layout.EVENTS}"
                 for t in c.to_record_batch().column(
                     c.to_record_batch().schema.get_field_index("TextLog:text")).to_pylist()]
        assert any(t.startswith("fault ") and f"cycle {fault_cycle}" in t for t in texts)


def test_live_plots_are_a_min_max_envelope_in_um_and_the_file_has_every_row(faulted):
    log = faulted["log"]
    y_um = log["y_m"] * 1e6
    rec_cyc, rec = _column(_chunks(faulted["files"]["record"]), plots.POSITION.entity,
                           "Scalars:scalars")
    assert rec_cyc.tolist() == log["cycle"].tolist()  # every row, the set point too
    assert np.array_equal(rec[:, 0], y_um, equal_nan=True) and not rec[:, 3].any()
    for kind in LIVE:
        cyc, live = _column(_chunks(faulted["files"][kind]), plots.POSITION.entity,
                            "Scalars:scalars")
        assert cyc.size <= 2 * log.size / plots.LIVE_BUCKET_ROWS + 50, kind  # decimated
        assert np.nanmin(live[:, 0]) == np.nanmin(y_um) and np.nanmax(live[:, 0]) == \
            np.nanmax(y_um), kind  # every extreme kept
        assert cyc[-1] == log["cycle"][-1], kind  # to the end


def test_live_outputs_take_at_most_20_chunks_a_second(faulted):
    log = faulted["log"]
    run_s = float(log["t_s"][-1] - log["t_s"][0])
    for kind in LIVE:
        chunks = [c for c in _chunks(faulted["files"][kind]) if not c.is_static]
        assert len(chunks) / run_s <= 20.0, (kind, len(chunks), run_s)
