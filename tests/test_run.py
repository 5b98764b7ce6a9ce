"""The main job end to end: `maglev-hil --transport virtual` and its errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fs_helpers import run_on_small_disk
from loop_helpers import (
    load_log,
    load_rows,
    rig_replay_error,
    run_job,
    run_json,
    run_realtime,
)

from maglev_hil import exitcodes
from maglev_hil.config import CONFIG_DIR, load_controller
from maglev_hil.metrics import compute_metrics
from maglev_hil.records import FLAG_FINAL
from maglev_hil.sim import RunSpec, simulate

EXPERIMENT = CONFIG_DIR / "controllers" / "ft_ppi_experiment.yaml"
TIMING_KEYS = {"cycles", "deadline_misses", "skipped_cycles", "period_error_us", "compute_us"}


@pytest.mark.parametrize("name", ["ppi", "ft_ppi_experiment"])
def test_free_run_json_matches_the_simulator(plant_cfg, name):
    """10,000 cycles, exit 0, one JSON object with the documented keys; the metrics are the
    simulator's (the same discrete maths and noise stream: only the window's last sample,
    t = 10 s, which the loop's 10,000 cycles do not reach, differs)."""
    f = CONFIG_DIR / "controllers" / f"{name}.yaml"
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--controller", str(f)])
    assert rc == exitcodes.OK, err
    assert {"diverged", "metrics", "timing", "safety"} <= set(out)
    assert out["diverged"] is False and out["safety"]["faults"] == []
    assert set(out["timing"]) >= TIMING_KEYS
    assert set(out["timing"]["compute_us"]) == {"p50", "p99", "max"}
    assert out["timing"]["cycles"] == 10_000
    rec = simulate(plant_cfg, load_controller(f), RunSpec(duration_s=10.0))
    ref = compute_metrics(rec.t, rec.x1, rec.y, rec.f_u).to_dict()
    m = out["metrics"]
    for key in ("settling_time_s", "energy_j", "overshoot_m", "rise_time_s"):
        assert m[key] == pytest.approx(ref[key], rel=1e-12), key
    for key in ("std_residual_m", "std_residual_true_m", "iae_m_s"):
        assert m[key] == pytest.approx(ref[key], rel=1e-3), key
    assert abs(m["mean_residual_m"] - ref["mean_residual_m"]) < 1e-8


def test_a_real_time_run_covers_every_slot_and_its_plant_obeys_the_commands(tmp_path: Path):
    """The real main job (real time, default controller, 2 s, the levitating disc): every
    slot is run or skipped, and the virtual rig's plant moved exactly as (10) under the
    voltages it recorded, between every two of its rows, stalls included. It exits 0 (a stall
    past the rig's watchdog is counted, not acted on), unless a stall the rig counted held a
    transient's voltage long enough to throw the disc: physics, the one outcome the machine
    may choose. How close a real-time run comes to `simulate` is timing, measured by
    tools/bench_first_command.py, not asserted here."""
    log_path = tmp_path / "rt.npz"
    proc, out = run_realtime(["--transport", "virtual", "--duration", "2", "--log",
                              str(log_path)])
    faults = out["safety"]["faults"]
    # a stall of the machine during the transient can throw the disc (the held voltage; the
    # virtual rig counts the stall): the one fault that is not this test's subject
    thrown = proc.returncode == exitcodes.SAFETY_FAULT and faults[0]["kind"] in (
        "envelope", "sensor_range") and out["rig"]["host_stalls"]["count"] > 0
    assert proc.returncode == exitcodes.OK or thrown, proc.stderr
    t = out["timing"]
    assert t["cycles"] + t["skipped_cycles"] == out["run"]["slots"]
    assert out["run"]["slots"] == 2000 or thrown
    assert t["period_error_us"]["p50"] is not None
    log = load_log(log_path)
    cyc = log["flags"] != FLAG_FINAL
    assert log["slot"][cyc].size == t["cycles"] == log["timing_skipped"].size
    assert rig_replay_error(log) < 1e-12  # (thrown or not: the physics held)
    assert out["rig"]["state"] == "idle" and out["rig"]["watchdog_trips"] == 0


def _one_line_error(rc: int, err: str) -> str:
    assert rc == exitcodes.BAD_INPUT
    assert "Traceback" not in err
    errors = [ln for ln in err.strip().splitlines() if "error:" in ln]
    assert len(errors) == 1
    return errors[0]


@pytest.mark.parametrize("argv, words", [
    (["--transport", "nope"], "invalid choice: 'nope'"),
    ([], "the following arguments are required: --transport"),
    (["--transport", "virtual", "--controller", "/no/such.yaml"], "no such config file"),
    (["--transport", "virtual", "--duration", "-1"], "--duration"),
    (["--transport", "virtual", "--inject", "melt@3"], "bad injection"),
    (["--transport", "virtual", "--log", "/tmp/x.txt"], ".npz or .csv"),
    (["--transport", "virtual", "--spin-us", "inf"], "--spin-us"),
    (["--transport", "virtual", "--spin-us", "nan"], "--spin-us"),
    (["--transport", "virtual", "--duration", "1e300"], "--duration"),
    (["--transport", "virtual", "--rate-hz", "1e12"], "--rate-hz"),
    (["--transport", "virtual", "--cpu", "99"], "--cpu: CPU 99 is not in"),
    (["--transport", "virtual", "--cpu", "-1"], "--cpu: CPU -1 is not in"),
    (["--transport", "virtual", "--seed", "-1"], "--seed"),
])
def test_usage_errors_are_one_line(argv, words):
    rc, out, err = run_job(argv)
    assert words in _one_line_error(rc, err) and out == ""


def test_bad_config_names_file_and_key(tmp_path: Path):
    bad = tmp_path / "c.yaml"
    bad.write_text("name: x\nlaw: ppi\ngains: {k1: 1.0, k2: -2.0, k3: 3.0}\n")
    rc, _, err = run_job(["--transport", "virtual", "--controller", str(bad)])
    line = _one_line_error(rc, err)
    assert str(bad) in line and "gains.k2" in line


@pytest.mark.parametrize("entry", [[sys.executable, "-m", "maglev_hil"], ["maglev-hil"]])
@pytest.mark.parametrize("argv", [["--transport", "virtual", "--duration"],
                                  ["--transport", "bogus"],
                                  ["--transport", "virtual", "--safety", "/nope.yaml"]])
def test_entry_points_fail_without_traceback(entry, argv):
    proc = subprocess.run([*entry, *argv], capture_output=True, text=True, timeout=60)
    _one_line_error(proc.returncode, proc.stderr)
    assert proc.stdout == ""


def test_human_summary_and_csv_log(tmp_path: Path):
    log = tmp_path / "run.csv"
    rc, out, _ = run_job(["--transport", "virtual", "--free-run", "--duration", "0.5",
                          "--log", str(log), "--no-progress"])
    assert rc == exitcodes.OK
    assert "settling time" in out and "compute [us]" in out and "no fault" in out
    lines = log.read_text().splitlines()
    assert lines[0].startswith("cycle,slot,t_s") and len(lines) == 1 + 500 + 1


def test_a_fault_outranks_a_log_that_cannot_be_written(tmp_path: Path):
    """The run faults and then its log cannot be written: exit 3 (the fault), and both are
    reported, one line each."""
    d = tmp_path / "small"  # a 16 KiB tmpfs: the log cannot be written at the end
    log = d / "run.npz"
    r = run_on_small_disk([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                           "--free-run", "--duration", "1", "--inject", "knock@100", "--log",
                           str(log), "--json"], d, "run.npz", size="16k")
    rc, out, err = r.returncode, r.stdout, r.stderr
    assert rc == exitcodes.SAFETY_FAULT
    lines = err.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in err
    assert "safety fault at cycle 100 " in lines[0] and lines[1].startswith(
        f"maglev-hil: error: --log: {log}: No space left on device")
    assert r.listing == []  # nothing half-written left
    assert json.loads(out)["safety"]["faults"][0]["kind"] == "envelope"


def test_progress_line_is_throttled_and_ends_cleanly(resting_rig_plant):
    """--progress on a pipe: lines at most 5 Hz from the progress thread (a 1 s run: a few,
    not one per 200 cycles of a fast free-run), each a full line; nothing on stdout. (A
    resting disc: a stall of the machine cannot throw it.)"""
    proc = subprocess.run([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                           "--duration", "1", "--progress", "--rig-plant",
                           str(resting_rig_plant)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == exitcodes.OK, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "cycles" in ln]
    assert 1 <= len(lines) <= 6  # 1 s of run time at <= 5 Hz (+ thread start-up slack)
    assert all(ln.startswith("t ") and ln.endswith(" V") for ln in lines)
    assert proc.stderr.endswith("\n") and "settling time" in proc.stdout
    assert "rt: SCHED_FIFO" in proc.stderr  # the progress lines and the rt: lines coexist


def test_a_real_time_run_has_one_thread_and_logs_every_cycle(tmp_path: Path,
                                                             resting_rig_plant):
    """While the loop runs in real time, the control process has exactly one thread (the
    logging process is a separate process); afterwards the log holds every cycle. (A
    resting disc: a stall of the machine cannot throw it and end the run early.)"""
    log_path = tmp_path / "run.npz"
    proc = subprocess.Popen([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                             "--duration", "3", "--json", "--log", str(log_path),
                             "--rig-plant", str(resting_rig_plant)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = []
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline:  # sample the thread list through the run
            time.sleep(0.1)
            try:
                seen.append(len(os.listdir(f"/proc/{proc.pid}/task")))
            except FileNotFoundError:
                break
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    summary = json.loads(out)
    assert proc.returncode == exitcodes.OK, err
    assert len(seen) >= 3 and set(seen) == {1}, seen
    rows = load_rows(log_path)
    cycles = rows[rows["flags"] != FLAG_FINAL]
    assert summary["log"]["rows_lost"] == 0 and summary["log"]["error"] is None
    assert cycles.size == summary["timing"]["cycles"] > 100
    assert np.array_equal(cycles["cycle"], np.arange(cycles.size))
    assert rows[-1]["flags"] == FLAG_FINAL
    pre = summary["preflight"]  # measured before arming, on the loop's own wait
    assert pre is not None and 0.0 < pre["max_wake_latency_us"] < 1e6
    assert (pre["warning"] is None) == (pre["max_wake_latency_us"] <= 2500.0)


def test_the_logging_ring_needs_no_file_a_run_under_a_small_file_size_limit_completes():
    """The ring is anonymous shared memory, not a /dev/shm file: under RLIMIT_FSIZE of 4 KiB
    (a quarter of a percent of the ring) the main job runs and exits 0. The named segment it
    replaced failed there with a traceback (ftruncate: File too large)."""
    import resource

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    p = subprocess.run([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                        "--free-run", "--duration", "0.2", "--json"], preexec_fn=small_files,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == exitcodes.OK and "Traceback" not in p.stderr, p.stderr
    out = json.loads(p.stdout)
    assert out["timing"]["cycles"] == 200, out["timing"]
