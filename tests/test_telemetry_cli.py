"""Telemetry end to end: recordings written by the main job and simulate to temporary files
(no viewer), read back and checked; the metrics and report commands; the live outputs when
nothing listens, no viewer can start, or a server runs (loopback only); Rerun never in the
control process."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from loop_helpers import run_realtime

from maglev_hil import exitcodes, records
from maglev_hil.config import DEFAULT_CONTROLLER, DEFAULT_PLANT, load_controller
from maglev_hil.safety import DEFAULT_SAFETY
from maglev_hil.telemetry import layout
from maglev_hil.telemetry.reader import RecordingError, read

PY = [sys.executable, "-m", "maglev_hil"]
DEFAULT_NAME = load_controller(DEFAULT_CONTROLLER).name  # the main job's default controller


def run(args: list[str], env: dict | None = None, timeout: float = 120
        ) -> subprocess.CompletedProcess:
    return subprocess.run([*PY, *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def run_json(args: list[str], **kw) -> tuple[subprocess.CompletedProcess, dict]:
    p = run([*args, "--json"], **kw)
    return p, (json.loads(p.stdout) if p.stdout.strip() else {})


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def same_rows(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit for bit, NaN where NaN."""
    return a.dtype == b.dtype and a.size == b.size and all(
        np.array_equal(a[n], b[n], equal_nan=a.dtype[n].kind == "f") for n in records.NAMES)


def one_line_error(p: subprocess.CompletedProcess) -> str:
    assert p.returncode == exitcodes.BAD_INPUT, p.stderr
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("maglev-hil: error: ")
    return lines[0]


@pytest.fixture(scope="module")
def free_run_60s(tmp_path_factory) -> tuple[dict, Path, Path]:
    """A 60 s run at 1 kHz, free-running (60,000 cycles), with --record and --log."""
    d = tmp_path_factory.mktemp("rec60")
    rrd, npz = d / "run.rrd", d / "run.npz"
    p, out = run_json(["--transport", "virtual", "--free-run", "--duration", "60",
                       "--record", str(rrd), "--log", str(npz)])
    assert p.returncode == exitcodes.OK, p.stderr
    return out, rrd, npz


def test_a_60000_cycle_recording_holds_every_cycle_as_the_log_does(free_run_60s):
    out, rrd, npz = free_run_60s
    rec = read(rrd)
    cycles = rec.rows[(rec.rows["flags"] & records.FLAG_FINAL) == 0]
    assert cycles.size == 60_000 == out["timing"]["cycles"]
    assert np.array_equal(cycles["cycle"], np.arange(60_000))
    assert same_rows(rec.rows, records.load(npz))  # the same record, bit for bit
    tel = out["telemetry"]
    assert tel["dropped_blocks"] == 0 and tel["rows"] == 60_001
    assert [o["status"] for o in tel["outputs"]] == ["ok"]
    with np.load(npz) as log:  # the timing record too
        for k, v in rec.timing.items():
            assert np.array_equal(v, log[k]), k


def test_metrics_of_the_recording_are_the_run_s_digit_for_digit(free_run_60s):
    out, rrd, _ = free_run_60s
    p = run(["metrics", str(rrd), "--json"])
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)["runs"][0]
    assert got["metrics"] == out["metrics"]
    assert got["timing"] == out["timing"]
    assert got["cycles"] == 60_000 and got["kind"] == "run"


def test_the_recording_carries_its_configuration(free_run_60s):
    _, rrd, _ = free_run_60s
    meta = read(rrd).meta
    assert meta["kind"] == "run" and meta["version"]
    assert meta["schema"] == list(records.NAMES)
    for name, path in (("plant", DEFAULT_PLANT), ("controller", DEFAULT_CONTROLLER),
                       ("safety", DEFAULT_SAFETY)):
        assert meta["configs"][name]["text"] == Path(path).read_text(encoding="utf-8")
    run_ = meta["run"]
    assert run_["transport"] == "virtual" and run_["seed"] == 0
    assert run_["duration_s"] == 60.0 and run_["period_s"] == 1e-3
    assert meta["command"][:1] == ["maglev-hil"] and "--record" in meta["command"]


def test_the_recording_holds_the_plots_timelines_and_events(free_run_60s):
    from rerun.chunk import RrdReader

    from maglev_hil.telemetry import plots

    _, rrd, _ = free_run_60s
    rows = read(rrd).rows
    chunks = RrdReader(str(rrd)).stream().to_chunks()
    by = {}
    for c in chunks:
        if not c.is_static:  # the static ones name and style the series
            by.setdefault(c.entity_path.lstrip("/"), []).append(c)
    for p in plots.PLOTS:
        assert p.entity in by, p
    assert "plots/rig_voltage" in by and "plots/rig_position" in by
    pos, cyc = [], []
    for c in by[plots.POSITION.entity]:
        assert set(c.timeline_names) == {layout.CYCLE, layout.RIG_TIME}  # free-run: no wall
        rb = c.to_record_batch()
        pos += rb.column(rb.schema.get_field_index("Scalars:scalars")).to_pylist()
        cyc.append(rb.column(rb.schema.get_field_index(layout.CYCLE)).to_numpy())
    order = np.argsort(np.concatenate(cyc))
    pos_um = np.array(pos)[order]
    assert pos_um.shape == (rows.size, len(plots.POSITION.series))  # a file: every row
    assert np.array_equal(pos_um[:, 0], rows["y_m"] * 1e6, equal_nan=True)
    assert len(by[plots.POSITION.entity]) <= 61  # few, large chunks: one a second
    texts = []
    for c in by[layout.EVENTS]:
        rb = c.to_record_batch()
        texts += [v[0] for v in rb.column(rb.schema.get_field_index("TextLog:text")).to_pylist()]
    assert texts[0] == "coils enabled (cycle 0)"
    assert texts[-1].startswith("run ended after 60000 cycles")


def test_the_record_and_the_rigs_record_join_on_rig_time_on_every_row(free_run_60s):
    """Rig time rounded to the nanosecond: each of the 60,001 rows of the record (the final
    row at the last cycle's time) finds the virtual rig's own row of that instant in the
    rig's record the recording carries (`rig_record`, on the rig's integer ns)."""
    from rerun.chunk import RrdReader

    _, rrd, npz = free_run_60s
    times: dict[str, list[np.ndarray]] = {}
    for c in RrdReader(str(rrd)).stream().to_chunks():
        name = c.entity_path.lstrip("/")
        if name in (layout.RECORD, layout.extra_entity("rig")):
            rb = c.to_record_batch()
            col = rb.column(rb.schema.get_field_index(layout.RIG_TIME))
            times.setdefault(name, []).append(col.cast("int64").to_numpy())
    rec = np.concatenate(times[layout.RECORD])
    rig = np.concatenate(times[layout.extra_entity("rig")])
    assert rec.size == 60_001 and np.array_equal(rig, np.load(npz)["rig_t_ns"])
    joined = np.searchsorted(rig, rec)  # an inner join on rig_time (both sorted, rig unique)
    assert np.unique(rig).size == rig.size
    assert int(np.sum(rig[np.minimum(joined, rig.size - 1)] == rec)) == 60_001


def test_a_fault_is_in_the_recording_s_event_log_and_summary(tmp_path: Path):
    rrd = tmp_path / "fault.rrd"
    p, out = run_json(["--transport", "virtual", "--free-run", "--duration", "2",
                       "--inject", "controller-nan@300", "--record", str(rrd)])
    assert p.returncode == exitcodes.SAFETY_FAULT, p.stderr
    rec = read(rrd)
    assert rec.summary["fault_line"] and "cycle 300" in rec.summary["fault_line"]
    assert int(rec.rows["fault"][-1]) != 0
    m = run(["metrics", str(rrd), "--json"])
    assert json.loads(m.stdout)["runs"][0]["metrics"] == out["metrics"]


def test_rerun_is_never_imported_in_the_control_process(tmp_path: Path):
    """In the process that runs the loop: not without telemetry, and not with it either
    (the logging process writes the recording)."""
    probe = ("import json, sys\nfrom maglev_hil import cli\n"
             "rc = cli.main(sys.argv[1:])\n"
             "mods = [m for m in sys.modules if m.split('.')[0] in "
             "('rerun', 'rerun_bindings', 'pyarrow')]\n"
             "print(json.dumps({'rc': rc, 'mods': mods}), file=sys.stderr)\n")
    base = ["--transport", "virtual", "--free-run", "--duration", "1", "--json"]
    for extra in ([], ["--record", str(tmp_path / "x.rrd"), "--rerun", "connect=9"]):
        p = subprocess.run([sys.executable, "-c", probe, *base, *extra], capture_output=True,
                           text=True, timeout=60)
        got = json.loads(p.stderr.strip().splitlines()[-1])
        assert got == {"rc": 0, "mods": []}, (extra, got)
    assert read(tmp_path / "x.rrd").rows.size == 1001


# -- simulate --------------------------------------------------------------------------------
def test_simulate_records_and_reruns_from_the_file_alone(tmp_path: Path):
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    p, out = run_json(["simulate", "--duration", "3", "--seed", "7", "--noise-std", "1e-5",
                       "--record", str(a)])
    assert p.returncode == 0, p.stderr
    assert out["telemetry"]["dropped_blocks"] == 0
    m = run(["metrics", str(a), "--json"])
    assert json.loads(m.stdout)["runs"][0]["metrics"] == out["metrics"]
    p2, again = run_json(["simulate", "--from", str(a), "--record", str(b)])
    assert p2.returncode == 0, p2.stderr
    assert again["metrics"] == out["metrics"] and again["run"] == out["run"]
    assert same_rows(read(a).rows, read(b).rows)
    p3, other = run_json(["simulate", "--from", str(a), "--seed", "8"])
    assert other["run"]["seed"] == 8 and other["run"]["noise_std_m"] == 1e-5
    assert other["metrics"] != out["metrics"]


def test_a_rig_plant_simulation_rescores_and_reruns_with_the_rigs_energy_and_noise(
        tmp_path: Path):
    """--rig-plant: `metrics` scores the recording with the rig's own coil force (as the run
    did), and `--from` gives the rig's sensor the rig file's noise again, not the model's."""
    import yaml

    from maglev_hil.config import CONFIG_DIR

    d = yaml.safe_load((CONFIG_DIR / "rigs" / "mismatched.yaml").read_text())
    d["sensor"]["noise_std_m"] = 2e-5  # not the model's 4.32e-6
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(d))
    a = tmp_path / "a.rrd"
    p, out = run_json(["simulate", "--duration", "0.5", "--seed", "3", "--rig-plant", str(rig),
                       "--record", str(a)])
    assert p.returncode == 0, p.stderr
    assert out["run"]["sensor_noise_std_m"] == 2e-5 and out["metrics"]["energy_j"] > 5e-3
    m = run(["metrics", str(a), "--json"])
    assert json.loads(m.stdout)["runs"][0]["metrics"] == out["metrics"]
    p2, again = run_json(["simulate", "--from", str(a)])
    assert p2.returncode == 0, p2.stderr
    assert again["metrics"] == out["metrics"] and again["run"] == out["run"]


def test_simulate_reruns_a_main_job_recording(free_run_60s):
    _, rrd, _ = free_run_60s
    p, out = run_json(["simulate", "--from", str(rrd), "--duration", "2"])
    assert p.returncode == 0, p.stderr
    assert out["run"]["mode"] == "sampled" and out["run"]["period_s"] == 1e-3
    assert out["run"]["controller"] == DEFAULT_NAME


def test_simulate_serves_its_recording_until_interrupted():
    port = free_port()
    proc = subprocess.Popen([*PY, "simulate", "--duration", "1", "--rerun", f"serve={port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        end = time.monotonic() + 60
        while "until Ctrl-C" not in line and time.monotonic() < end:
            line = proc.stderr.readline()
            assert line or proc.poll() is None
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            pass
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
        proc.wait()
    with pytest.raises(OSError):  # the server went with it
        socket.create_connection(("127.0.0.1", port), timeout=1).close()


# -- live outputs ----------------------------------------------------------------------------
def test_connect_to_nothing_drops_counts_and_exits_promptly(resting_rig_plant):
    """Real time, nothing listening on the port: the run completes, every block is counted
    dropped, one warning line, and the logging process finishes within a bound far below
    the SDK's own shutdown waits (5 s per attempt)."""
    t0 = time.monotonic()
    p, out = run_realtime(["--transport", "virtual", "--duration", "2",
                           "--rig-plant", str(resting_rig_plant),  # (no stall can throw it)
                           "--rerun", f"connect={free_port()}"])
    wall = time.monotonic() - t0
    assert p.returncode == exitcodes.OK, p.stderr
    assert out["timing"]["cycles"] + out["timing"]["skipped_cycles"] == 2000
    tel = out["telemetry"]
    assert tel["blocks"] > 0 and tel["dropped_blocks"] == tel["blocks"]
    assert tel["outputs"][0]["status"] == "unreachable"
    assert tel["close_s"] < 5.0
    assert wall < 30.0  # a run of 2 s and its start-up
    warnings = [ln for ln in p.stderr.splitlines() if "warning: telemetry" in ln]
    assert len(warnings) == 1 and "blocks dropped" in warnings[0]


def _rerun_server(port: int, *mode: str) -> subprocess.Popen:
    """Rerun's own gRPC server (the SDK's bundled binary, no window) on 127.0.0.1:port: what
    a viewer is to --rerun connect (`mode`: a relay, or ``--save FILE`` to keep the stream)."""
    from maglev_hil.telemetry.viewer import port_open, viewer_command

    cmd = viewer_command()
    assert cmd is not None
    srv = subprocess.Popen([*cmd, *(mode or ["--serve-relay"]), "--bind", "127.0.0.1",
                            "--port", str(port)],
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, env={**os.environ, "RUST_LOG": "off"})
    end = time.monotonic() + 30
    while not port_open("127.0.0.1", port):
        assert srv.poll() is None and time.monotonic() < end, "the Rerun server did not start"
        time.sleep(0.1)
    return srv


def test_a_viewer_that_listens_gets_every_block_and_one_that_goes_away_is_counted(
        resting_rig_plant):
    port = free_port()
    srv = _rerun_server(port)
    try:
        p, out = run_json(["--transport", "virtual", "--free-run", "--duration", "5",
                           "--rerun", f"connect={port}"])
        assert p.returncode == exitcodes.OK, p.stderr
        o = out["telemetry"]["outputs"][0]
        assert (o["status"], o["dropped_blocks"], o["rows"]) == ("ok", 0, 5001), (o, p.stderr)
        # the same viewer goes away 5 s into a real-time run (its first blocks delivered)
        job = subprocess.Popen([*PY, "--transport", "virtual", "--duration", "12",
                                "--rig-plant", str(resting_rig_plant),  # (a stall can't
                                "--rerun", f"connect={port}", "--json"],  # throw the disc)
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        with contextlib.suppress(subprocess.TimeoutExpired):
            job.wait(timeout=5.0)
        assert job.poll() is None, job.communicate()  # still running at 5 s
        srv.kill()
        srv.wait()
        stdout, stderr = job.communicate(timeout=120)
    finally:
        srv.kill()
        srv.wait()
    out = json.loads(stdout)
    o = out["telemetry"]["outputs"][0]
    assert o["status"] == "unreachable", (o, stderr)
    assert 0 < o["dropped_blocks"] < o["blocks"], o  # what was delivered is not counted
    assert out["telemetry"]["close_s"] < 5.0, out["telemetry"]
    assert len([ln for ln in stderr.splitlines() if "warning: telemetry" in ln]) == 1, stderr


def _received(saved: Path, wait_s: float = 60.0):
    """The run a Rerun client saved of a stream (`rerun --save`), read as it is, once the
    file holds all of it. Such a file has no Rerun footer, so the reader reads it as a
    stream (its note says so) when its configuration, summary and every row are in."""
    end = time.monotonic() + wait_s
    last = "no file"
    while True:
        if saved.exists():
            try:
                rec = read(saved)
            except RecordingError as exc:  # the stream still arriving
                last = str(exc)
            else:
                assert rec.note is not None and "no Rerun footer" in rec.note, rec.note
                return rec
        assert time.monotonic() < end, f"{saved}: no whole run within {wait_s:g} s: {last}"
        time.sleep(0.5)


@pytest.mark.parametrize("lost", ["middle", "end"])
def test_a_saved_stream_that_lacks_a_block_is_refused_not_measured(tmp_path: Path, lost: str):
    """A live stream that dropped blocks, saved by Rerun's own server: its summary is in,
    but a third of its rows are not (in the middle, or the last third: no gap to see); the
    reader refuses it in one line, naming the count the summary gives."""
    from maglev_hil.telemetry.options import Output
    from maglev_hil.telemetry.stream import Stream

    rrd, saved = tmp_path / "sim.rrd", tmp_path / "saved.rrd"
    p = subprocess.run([*PY, "simulate", "--duration", "0.3", "--record", str(rrd)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == exitcodes.OK, p.stderr
    whole = read(rrd)
    n = whole.rows.size
    port = free_port()
    srv = _rerun_server(port, "--save", str(saved))
    try:
        s = Stream(Output("connect", f"rerun+http://127.0.0.1:{port}/relay"), whole.meta,
                   "a-gap")
        s.send(whole.rows[: n // 3])
        if lost == "middle":
            s.send(whole.rows[2 * n // 3:])
        else:
            s.send(whole.rows[n // 3: 2 * n // 3])
        s.end({"record_rows": n})  # as the sink ends a stream: the rows the run gave it
        s.flush(30.0)
        s.disconnect()
        end, last = time.monotonic() + 60, ""
        while "incomplete" not in last:
            assert time.monotonic() < end, last
            time.sleep(0.5)
            with contextlib.suppress(FileNotFoundError):
                try:
                    read(saved)
                except RecordingError as exc:
                    last = str(exc)
                else:
                    pytest.fail(f"{saved}: read whole with a third of its rows missing")
    finally:
        srv.kill()
        srv.wait()
    missing = n - (2 * n // 3) if lost == "end" else 2 * n // 3 - n // 3
    assert f"incomplete: holds {n - missing} of the run's {n} rows" in last, last
    assert "\n" not in last


def test_a_viewer_connected_to_receives_every_row_the_recording_holds(tmp_path: Path):
    """What reaches the viewer, not only what the SDK accepted: Rerun's own server saves
    the stream it is sent, and it holds the run's rows bit for bit, as --record does."""
    port, saved, rrd = free_port(), tmp_path / "received.rrd", tmp_path / "run.rrd"
    srv = _rerun_server(port, "--save", str(saved))
    try:
        p, out = run_json(["--transport", "virtual", "--free-run", "--duration", "2",
                           "--rerun", f"connect={port}", "--record", str(rrd)])
        assert p.returncode == exitcodes.OK, p.stderr
        o = next(o for o in out["telemetry"]["outputs"] if o["output"] == "connect")
        assert (o["status"], o["dropped_blocks"], o["rows"]) == ("ok", 0, 2001), o
        got = _received(saved)
    finally:
        srv.kill()
        srv.wait()
    want = read(rrd)
    assert got.rows.size == 2001 and same_rows(got.rows, want.rows)
    assert got.summary == want.summary and got.meta == want.meta


def test_a_client_of_serve_receives_the_whole_recording(tmp_path: Path):
    """`--rerun serve` end to end: a Rerun client (`rerun URL --save`, no window) connected
    to the served recording gets what --record wrote of the same run, row for row."""
    port, saved, rrd = free_port(), tmp_path / "received.rrd", tmp_path / "sim.rrd"
    from maglev_hil.telemetry.viewer import viewer_command

    cmd = viewer_command()
    assert cmd is not None
    sim = subprocess.Popen([*PY, "simulate", "--duration", "0.5", "--record", str(rrd),
                            "--rerun", f"serve={port}"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    client = None
    try:
        line, end = "", time.monotonic() + 60
        while "until Ctrl-C" not in line:
            line = sim.stderr.readline()
            assert (line or sim.poll() is None) and time.monotonic() < end, line
        env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
        client = subprocess.Popen([*cmd, f"rerun+http://127.0.0.1:{port}/relay", "--save",
                                   str(saved)], stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env={**env, "RUST_LOG": "off"})
        got = _received(saved)
        sim.send_signal(signal.SIGINT)
        assert sim.wait(timeout=30) == 0
    finally:
        for proc in (sim, client):
            if proc is not None:
                proc.kill()
                proc.wait()
        assert sim.stderr is not None
        sim.stderr.close()
    want = read(rrd)
    assert got.rows.size == 501 and same_rows(got.rows, want.rows)
    assert got.summary == want.summary and got.meta == want.meta


def test_spawn_without_a_display_is_one_warning_and_the_run_goes_on():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run([*PY, "--transport", "virtual", "--free-run", "--duration", "2",
                        "--rerun", f"spawn={free_port()}", "--json"], capture_output=True,
                       text=True, timeout=60, env=env)
    assert p.returncode == exitcodes.OK, p.stderr
    out = json.loads(p.stdout)
    o = out["telemetry"]["outputs"][0]
    assert o["status"] == "unavailable" and "no display" in o["error"]
    assert o["dropped_blocks"] == o["blocks"] > 0
    warnings = [ln for ln in p.stderr.splitlines() if "telemetry" in ln]
    assert len(warnings) == 1 and "no display" in warnings[0]


@pytest.mark.parametrize("viewer, reason", [("/bin/false", "exited at start"),
                                            ("/nonexistent/rerun", "No such file")])
def test_a_viewer_that_cannot_start_is_one_warning(viewer, reason):
    p, out = run_json(["--transport", "virtual", "--free-run", "--duration", "2", "--rerun",
                       f"spawn={free_port()}"], env={"MAGLEV_HIL_VIEWER": viewer})
    assert p.returncode == exitcodes.OK, p.stderr
    o = out["telemetry"]["outputs"][0]
    assert o["status"] == "unavailable" and reason in o["error"]
    assert len([ln for ln in p.stderr.splitlines() if "telemetry" in ln]) == 1


def _tree(pid: int) -> list[int]:
    """pid and its descendants."""
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
                ppid = int(stat.rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += kids.get(p, [])
    return out


def listening_sockets(pids: list[int]) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state that one of `pids` holds, from
    /proc/net/tcp{,6} matched against the processes' socket inodes."""
    inodes = set()
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                t = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if t.startswith("socket:["):
                inodes.add(t[8:-1])
    found = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        with open(table) as fh:
            for line in fh.read().splitlines()[1:]:
                f = line.split()
                if f[3] != "0A" or f[9] not in inodes:
                    continue
                addr_hex, port_hex = f[1].split(":")
                raw = bytes.fromhex(addr_hex)
                if v6:  # four little-endian 32-bit words
                    raw = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                    addr = socket.inet_ntop(socket.AF_INET6, raw)
                else:
                    addr = socket.inet_ntop(socket.AF_INET, raw[::-1])
                found.append((addr, int(port_hex, 16)))
    return found


def test_serve_listens_on_loopback_only(resting_rig_plant):
    port = free_port()
    proc = subprocess.Popen([*PY, "--transport", "virtual", "--duration", "4",
                             "--rig-plant", str(resting_rig_plant), "--rerun", f"serve={port}",
                             "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen: list[tuple[str, int]] = []
        end = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < end:
            seen = listening_sockets(_tree(proc.pid))
            if seen:
                break
            time.sleep(0.1)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    assert (("127.0.0.1", port) in seen), (seen, err)
    assert all(a == "127.0.0.1" or a == "::1" for a, _ in seen), seen
    summary = json.loads(out)
    assert summary["telemetry"]["outputs"][0]["status"] == "ok"
    assert summary["telemetry"]["dropped_blocks"] == 0


def test_serve_on_a_taken_port_is_a_usage_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        line = one_line_error(run(["--transport", "virtual", "--free-run", "--rerun",
                                   f"serve={port}"]))
    assert f"cannot listen on 127.0.0.1:{port}" in line


@pytest.mark.parametrize("args, says", [
    (["--rerun", "show"], "--rerun"),
    (["--record", "x.npz"], "--record"),
    (["--record", "/nonexistent/dir/x.rrd"], "--record: /nonexistent/dir/x.rrd"),
    (["--rerun", "serve", "--rerun", "spawn"], "port 9876"),
])
def test_telemetry_option_errors_are_one_line(args, says):
    p = run(["--transport", "virtual", "--free-run", *args])
    assert p.returncode == exitcodes.BAD_INPUT and "Traceback" not in p.stderr
    assert says in p.stderr.strip().splitlines()[-1]


# -- metrics and report ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def foreign_rrd(tmp_path_factory) -> Path:
    """An .rrd that maglev-hil did not write."""
    import rerun as rr

    p = tmp_path_factory.mktemp("foreign") / "other.rrd"
    rec = rr.RecordingStream("someone-else")
    rec.set_sinks(rr.FileSink(str(p)))
    rec.log("x", rr.Scalars(1.0))
    rec.flush(timeout_sec=10)
    rec.disconnect()
    return p


@pytest.mark.parametrize("command", ["metrics", "report", "simulate --from"])
def test_user_errors_of_the_readers_are_one_line(command, tmp_path: Path, foreign_rrd,
                                                 free_run_60s):
    text = tmp_path / "notes.rrd"
    text.write_text("not a recording\n")
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(free_run_60s[1].read_bytes()[:200_000])
    for f, says in ((tmp_path / "missing.rrd", "no such file"), (tmp_path, "directory"),
                    (text, "not a Rerun recording"), (foreign_rrd, "not one maglev-hil wrote"),
                    (cut, "not a readable Rerun recording")):
        cmd = [*command.split(), str(f)]
        if command == "report":
            cmd += ["--out", str(tmp_path / "rep")]
        assert says in one_line_error(run(cmd)), f


def test_metrics_of_several_recordings_and_their_csv(tmp_path: Path):
    files = []
    for seed in (1, 2, 3):
        f = tmp_path / f"s{seed}.rrd"
        p = run(["simulate", "--duration", "10", "--seed", str(seed), "--record", str(f)])
        assert p.returncode == 0, p.stderr
        files.append(str(f))
    out_csv = tmp_path / "all.csv"
    p = run(["metrics", *files, "--json", "--csv", str(out_csv)])
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert [r["run"]["seed"] for r in got["runs"]] == [1, 2, 3]
    means = [r["metrics"]["std_residual_m"] for r in got["runs"]]
    agg = got["aggregate"]["std_residual_m"]
    assert agg["n"] == 3 and agg["mean"] == pytest.approx(np.mean(means), rel=1e-12)
    assert agg["std"] == pytest.approx(np.std(means, ddof=1), rel=1e-9)
    lines = out_csv.read_text().splitlines()
    assert lines[0] == "file," + ",".join(records.NAMES)
    assert len(lines) == 1 + 3 * 10_001
    human = run(["metrics", *files])
    assert "over 3 recordings: mean +- std" in human.stdout


def test_report_writes_figures_and_a_markdown_summary(tmp_path: Path, free_run_60s):
    sim = tmp_path / "sim.rrd"
    assert run(["simulate", "--duration", "10", "--record", str(sim)]).returncode == 0
    out = tmp_path / "report"
    p = run(["report", str(free_run_60s[1]), str(sim), "--out", str(out)])
    assert p.returncode == 0, p.stderr
    pngs = sorted(x.name for x in out.glob("*.png"))
    assert pngs == ["input.png", "position.png", "residual.png", "timing.png", "xy.png"]
    for x in out.glob("*.png"):
        assert x.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "report.md").read_text()
    assert f"| run | run | {DEFAULT_NAME} | 60000 | complete |" in md
    assert "## Differences: sim against run" in md
    assert "| sim | simulate |" in md and "mean ± std" in md and "](timing.png)" in md
    again = tmp_path / "again"
    run(["report", str(free_run_60s[1]), str(sim), "--out", str(again)])
    assert (again / "report.md").read_text() == md  # the same recordings, the same report


def test_report_without_matplotlib_says_how_to_install_it(tmp_path: Path, free_run_60s):
    probe = ("import sys\nsys.modules['matplotlib'] = None\nfrom maglev_hil import cli\n"
             "sys.exit(cli.main(sys.argv[1:]))\n")
    p = subprocess.run([sys.executable, "-c", probe, "report", str(free_run_60s[1]), "--out",
                        str(tmp_path / "r")], capture_output=True, text=True, timeout=60)
    line = one_line_error(p)
    assert "matplotlib cannot be imported" in line and "pip install 'matplotlib" in line
