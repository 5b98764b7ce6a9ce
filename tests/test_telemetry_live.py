"""Every output of a faulted run, read back: one real-time run of the main job driving the rig
process (`maglev-hil rig`) over a pty, whose sensor reads out of range from frame 1500 after
the Arm (the host's sensor-range fault, exit 3), with `--log`, `--record`, `--rerun
connect` to Rerun's own server saving what it receives (`rerun --save`, no window) and
`--rerun serve` with a Rerun client saving what it receives. What each output holds is what
reached it, read back with Rerun's own reader: the rows before the fault, the fault's
marker, the plots in engineering units, and how few chunks the live outputs took. One run
(a module fixture) for all of it.

Timing apart: the run uses a shared machine's timing (a 250 ms watchdog, the packaged
`shared-machine` safety file: a stall costs frames, never the link) and a disc too heavy to
lift, so the fault is the rig's drill whatever the machine does; every assertion is about
what the outputs hold, compared with the run's own `--log`."""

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
from rig_helpers import host_argv, rig_process

from maglev_hil import exitcodes, records
from maglev_hil.config import CONFIG_DIR
from maglev_hil.telemetry import layout, plots
from maglev_hil.telemetry.reader import stream_rows
from maglev_hil.telemetry.viewer import port_open, viewer_command

FAULT_AT = 1500  # the rig's drill: frames after the Arm, ~1.5 s of rows before the fault
LIVE = ("connect", "serve")
SHARED = ["--watchdog-ms", "250", "--safety", str(CONFIG_DIR / "safety" / "shared-machine.yaml")]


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
        with rig_process(["--pty", "--plant", str(resting_rig_plant),
                          "--out-of-range", str(FAULT_AT)]) as rig:
            started = time.monotonic()
            job = subprocess.Popen(
                [sys.executable, "-m", "maglev_hil", *host_argv("serial", rig.paths[0]),
                 "--duration", "10", *SHARED, "--log", str(log),
                 "--record", str(files["record"]), "--rerun", f"connect={cport}",
                 "--rerun", f"serve={sport}", "--json"],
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
            wall_s = time.monotonic() - started  # the senders' whole life, and more
        assert job.returncode == exitcodes.SAFETY_FAULT, "".join(seen) + stderr
        assert json.loads(stdout)["safety"]["faults"][0]["kind"] == "sensor_range"
        _until("the receivers did not save the whole run", lambda: all(
            f.exists() and _has_summary(f) for f in files.values()), 30)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    return {"out": json.loads(stdout), "log": records.load(log), "files": files,
            "wall_s": wall_s}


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
    assert fault >= 500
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


def test_live_outputs_send_one_chunk_per_plot_per_half_second(faulted):
    """At most 20 chunks a second however long the run: each send (one every
    `SEND_INTERVAL_S` of the sender's clock, the host's) is one chunk per plot, one of the
    record, and the events and markers when there are any; a faulted run's end adds the
    fault line to the events. The sends are counted against the job's wall time (rig time
    is shorter when the rig process stalls), plus the first and last."""
    from maglev_hil.telemetry.sink import SEND_INTERVAL_S

    sends = faulted["wall_s"] / SEND_INTERVAL_S + 2
    per_send = [p.entity for p in plots.PLOTS] + [layout.RECORD]
    assert (len(per_send) + 2) / SEND_INTERVAL_S <= 20.0  # with events and deadline marks
    for kind in LIVE:
        chunks = [c for c in _chunks(faulted["files"][kind]) if not c.is_static]
        count: dict[str, int] = {}
        for c in chunks:
            count[c.entity_path.lstrip("/")] = count.get(c.entity_path.lstrip("/"), 0) + 1
        for entity in per_send + [*layout.MARKERS.values()]:
            assert count.get(entity, 0) <= count[layout.RECORD] <= sends, (kind, entity, count,
                                                                            sends)
        assert count.get(layout.EVENTS, 0) <= count[layout.RECORD] + 1, (kind, count)
        assert set(count) <= {*per_send, layout.EVENTS, *layout.MARKERS.values(),
                              layout.SUMMARY, *(e for e, _, _ in layout.RIG_PLOTS.values()),
                              *(layout.extra_entity(x) for x in layout.EXTRA_PREFIXES)}, kind
