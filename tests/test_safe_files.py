"""Output files are written safely (`maglev_hil.files`): a private temporary beside the target,
renamed into place only when complete. A planted link is never written through, an existing
file is kept until its replacement is whole (a failed connect, a full disk, a killed logging
process), and the rows-lost figure counts the rows the --log file really holds. Real runs of
the main job, real files; the full disk is a 64 KiB tmpfs in a private mount namespace."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from fs_helpers import run_on_small_disk

from maglev_hil import exitcodes, records
from maglev_hil.files import Staged, staged

PY = [sys.executable, "-m", "maglev_hil"]
FREE_RUN = ["--transport", "virtual", "--free-run", "--duration", "0.5"]
ROWS_FREE_RUN = 501  # 500 cycles and the final safe command


def run(args: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*PY, *args], capture_output=True, text=True, timeout=180, cwd=cwd)


def summary(p: subprocess.CompletedProcess) -> dict:
    return json.loads(p.stdout)


def leftovers(d: Path) -> list[str]:
    """Temporaries left in `d` (hidden `.NAME.*.tmp` files)."""
    return sorted(n for n in os.listdir(d) if n.startswith(".") and n.endswith(".tmp"))


# -- the helper -----------------------------------------------------------------------------------
def test_a_staged_file_is_private_unpredictable_and_in_place_only_on_commit(tmp_path):
    target = tmp_path / "out.npz"
    target.write_bytes(b"old")
    a, b = Staged(target), Staged(target)
    assert a.temp != b.temp and a.temp.parent == b.temp.parent == tmp_path
    assert a.temp.stat().st_mode & 0o777 == 0o600
    a.temp.write_bytes(b"new")
    assert target.read_bytes() == b"old"  # untouched until the commit
    a.commit()
    b.discard()
    assert target.read_bytes() == b"new" and leftovers(tmp_path) == []
    assert target.stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def test_a_failed_write_leaves_the_existing_file_and_no_temporary(tmp_path):
    target = tmp_path / "study.md"
    target.write_text("old")
    with pytest.raises(ZeroDivisionError), staged(target) as fh:
        fh.write("half")
        1 / 0  # noqa: B018
    assert target.read_text() == "old" and leftovers(tmp_path) == []


# -- --log ----------------------------------------------------------------------------------------
def test_a_planted_part_link_is_not_written_through(tmp_path):
    victim = tmp_path / "victim"
    victim.write_bytes(b"precious")
    log = tmp_path / "run.npz"
    (tmp_path / "run.npz.part").symlink_to(victim)  # the old fixed temporary name
    p = run([*FREE_RUN, "--log", str(log), "--json"])
    assert p.returncode == exitcodes.OK, p.stderr
    assert victim.read_bytes() == b"precious"
    assert os.readlink(tmp_path / "run.npz.part") == str(victim)  # the plant is left alone
    assert records.load(log).size == ROWS_FREE_RUN == summary(p)["log"]["rows_written"]
    assert leftovers(tmp_path) == []


def test_an_existing_log_is_kept_byte_identical_after_a_run_that_fails_at_connect(tmp_path):
    log, rec = tmp_path / "run.npz", tmp_path / "run.rrd"
    log.write_bytes(b"an earlier run's log")
    rec.write_bytes(b"an earlier run's recording")
    p = run(["--transport", "serial", "--port", "/nonexistent", "--no-rt", "--log", str(log),
             "--record", str(rec)])
    assert p.returncode == exitcodes.TRANSPORT_ERROR, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "/nonexistent" in p.stderr
    assert log.read_bytes() == b"an earlier run's log"
    assert rec.read_bytes() == b"an earlier run's recording"
    assert sorted(os.listdir(tmp_path)) == ["run.npz", "run.rrd"]  # no temporary left


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_a_symlinked_log_is_replaced_by_the_file_its_target_untouched(tmp_path, suffix):
    victim = tmp_path / "victim"
    victim.write_bytes(b"precious")
    log = tmp_path / f"link{suffix}"
    log.symlink_to(victim)
    p = run([*FREE_RUN, "--log", str(log), "--json"])
    assert p.returncode == exitcodes.OK, p.stderr
    assert victim.read_bytes() == b"precious"
    assert not log.is_symlink() and log.is_file()
    assert records.load(log).size == ROWS_FREE_RUN == summary(p)["log"]["rows_written"]


def test_a_full_disk_leaves_the_old_file_no_empty_one_and_counts_every_row_lost(tmp_path):
    """ENOSPC for real: the --log directory is a 64 KiB tmpfs (the run's .npz is ~110 KiB)
    in a mount namespace of the run's own (tests/fs_helpers.py)."""
    d = tmp_path / "small"
    r = run_on_small_disk([*PY, "--transport", "virtual", "--free-run", "--duration", "1",
                           "--log", str(d / "run.npz"), "--json"], d, "run.npz",
                          existing="an earlier run")
    assert r.returncode == exitcodes.LOG_INCOMPLETE, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "No space left on device" in lines[0] and lines[0].startswith("maglev-hil: error:")
    log = json.loads(r.stdout)["log"]
    assert log["rows"] == 1001 and log["rows_written"] == 0
    assert log["rows_lost"] == log["rows"] + log["ring_full_drops"], log
    assert f"{log['rows_lost']} of {log['rows']} rows missing" in lines[0]
    assert r.listing == ["run.npz"]  # no 0-byte file, no temporary
    assert r.kept == b"an earlier run"


def _logging_process(proc: subprocess.Popen, timeout_s: float = 60) -> psutil.Process:
    """The main job's logging process: its forked child (same command line)."""
    me = psutil.Process(proc.pid)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        kids = [k for k in me.children() if k.cmdline() == me.cmdline()]
        if kids:
            return kids[0]
        time.sleep(0.02)
    raise AssertionError("no logging process")


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_a_killed_logging_process_leaves_the_old_file_and_says_every_row_is_lost(
        tmp_path, resting_rig_plant, suffix):
    log = tmp_path / f"run{suffix}"
    log.write_bytes(b"an earlier run")
    proc = subprocess.Popen([*PY, "--transport", "virtual", "--no-rt", "--duration", "3",
                             "--rig-plant", str(resting_rig_plant), "--log", str(log),
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        child = _logging_process(proc)
        time.sleep(1.0)  # mid-run, most likely; the figures hold whenever it dies
        child.send_signal(signal.SIGKILL)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == exitcodes.LOG_INCOMPLETE, err
    s = json.loads(out)["log"]
    assert "the logging process died (signal 9)" in s["error"]
    assert s["rows_written"] == 0 and s["rows"] > 0
    assert s["rows_lost"] == s["rows"] + s["ring_full_drops"], s
    assert log.read_bytes() == b"an earlier run"
    assert leftovers(tmp_path) == []  # the control process removed the dead one's temporary
    line = [ln for ln in err.splitlines() if "rows missing" in ln]
    assert line == [f"maglev-hil: error: --log: the logging process died (signal 9); "
                    f"{s['rows_lost']} of {s['rows'] + s['ring_full_drops']} rows missing "
                    f"from the record"], err


# -- report --out -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> tuple[Path, Path]:
    """A main-job recording (with the loop's timing) and a simulated one (without)."""
    d = tmp_path_factory.mktemp("recs")
    timed, sim = d / "timed.rrd", d / "sim.rrd"
    assert run([*FREE_RUN, "--record", str(timed)]).returncode == 0
    assert run(["simulate", "--duration", "0.5", "--record", str(sim)]).returncode == 0
    return timed, sim


def test_report_replaces_only_its_own_files_and_removes_its_stale_ones(tmp_path, recordings):
    timed, sim = recordings
    out = tmp_path / "rep"
    assert run(["report", str(timed), "--out", str(out)]).returncode == 0
    assert (out / "timing.png").is_file()
    (out / "notes.txt").write_text("mine")
    p = run(["report", str(sim), "--out", str(out)])  # no timing: timing.png is stale
    assert p.returncode == exitcodes.OK, p.stderr
    assert sorted(os.listdir(out)) == ["input.png", "notes.txt", "position.png",
                                       "report.md", "residual.png", "xy.png"]
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "report.md").read_text().splitlines()[-1] == (
        "<!-- maglev-hil report files: report.md position.png input.png residual.png xy.png -->")


def test_report_refuses_a_directory_that_is_not_a_report(tmp_path, recordings):
    out = tmp_path / "rep"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    p = run(["report", str(recordings[1]), "--out", str(out)])
    assert p.returncode == exitcodes.BAD_INPUT
    assert len(p.stderr.strip().splitlines()) == 1 and "not a maglev-hil report" in p.stderr
    assert os.listdir(out) == ["thesis.tex"]


def test_report_refuses_a_symlinked_report_md_its_target_untouched(tmp_path, recordings):
    out = tmp_path / "rep"
    assert run(["report", str(recordings[1]), "--out", str(out)]).returncode == 0
    victim = tmp_path / "victim.md"
    victim.write_text("# maglev-hil report\nprecious\n")  # even one that looks like ours
    (out / "report.md").unlink()
    (out / "report.md").symlink_to(victim)
    p = run(["report", str(recordings[1]), "--out", str(out)])
    assert p.returncode == exitcodes.BAD_INPUT
    assert len(p.stderr.strip().splitlines()) == 1 and "not a maglev-hil report" in p.stderr
    assert victim.read_text() == "# maglev-hil report\nprecious\n"
    assert (out / "report.md").is_symlink()


def test_report_never_removes_a_file_its_manifest_does_not_own(tmp_path, recordings):
    """A crafted report.md listing other names removes nothing but the report's own."""
    out = tmp_path / "rep"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    (out / "report.md").write_text("# maglev-hil report\n\n<!-- maglev-hil report files: "
                                   "report.md keep.txt ../x timing.png -->\n")
    outside = tmp_path / "x"
    outside.write_text("mine too")
    assert run(["report", str(recordings[1]), "--out", str(out)]).returncode == 0
    assert (out / "keep.txt").read_text() == "mine" and outside.read_text() == "mine too"


# -- the other outputs --------------------------------------------------------------------------
def test_simulate_out_keeps_the_old_file_when_the_run_is_refused(tmp_path):
    out = tmp_path / "sim.npz"
    out.write_bytes(b"old")
    p = run(["simulate", "--duration", "0.001", "--period-s", "0.01", "--out", str(out)])
    assert p.returncode == exitcodes.BAD_INPUT, p.stderr
    assert out.read_bytes() == b"old" and leftovers(tmp_path) == []
    p = run(["simulate", "--duration", "0.2", "--out", str(out)])
    assert p.returncode == exitcodes.OK, p.stderr
    assert np.load(out)["t_s"].size > 0


def test_identify_out_writes_nothing_when_the_fit_fails(tmp_path):
    """Before, its three files were created empty before the fit."""
    log = tmp_path / "flat.npz"
    assert run([*FREE_RUN, "--log", str(log)]).returncode == 0
    out = tmp_path / "id.yaml"
    (tmp_path / "id.rig.yaml").write_text("old: 1\n")
    p = run(["identify", str(log), "--out", str(out), "--quiet"])
    assert p.returncode == exitcodes.BAD_INPUT, p.stderr
    assert not out.exists() and not (tmp_path / "id.uncertainty.yaml").exists()
    assert (tmp_path / "id.rig.yaml").read_text() == "old: 1\n"
    assert leftovers(tmp_path) == []
