"""The logging process never outlives the control process (issue 14, item 7).

The real main job is started, the test waits until its logging process has drained rows
(its progress lines on stderr say so), SIGKILLs the control process and asserts that the
logging process is gone within 2 s, leaving a readable `--log` (and `--record`) file with
the rows it had drained: more than none, cycles consecutive from 0.

The run is a free-running one (the plant steps one period per cycle, as fast as the CPU
goes): what the logging process does when its parent dies does not depend on real time,
and a stall of this shared machine cannot end such a run before the kill.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest

from maglev_hil import records

PY = sys.executable
#: The logging process must be gone this long after the control process's SIGKILL.
EXIT_WITHIN_S = 2.0
#: Generous deadlines for start-up on a shared machine (readiness, not timing).
START_DEADLINE_S = 60.0
PROGRESS = re.compile(r"cycles\s+(\d+)")


class StderrWatch:
    """Reads a process's stderr in a thread (so no writer ever blocks on a full pipe) and
    keeps the largest cycle count its progress lines reported."""

    def __init__(self, stream) -> None:  # noqa: ANN001 - a text pipe
        self.cycles = 0
        self.text: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:  # noqa: ANN001
        for line in stream:
            self.text.append(line)
            if (m := PROGRESS.search(line)) is not None:
                self.cycles = max(self.cycles, int(m.group(1)))


def _logging_process(host: psutil.Process) -> psutil.Process | None:
    """The host's forked child (the same command line; the other child is multiprocessing's
    resource tracker)."""
    try:
        return next((c for c in host.children() if c.cmdline() == host.cmdline()), None)
    except psutil.NoSuchProcess:
        return None


def _gone(proc: psutil.Process) -> bool:
    """Exited (a zombie holds no memory and writes nothing: its new parent reaps it)."""
    try:
        return proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _wait_for(cond, deadline_s: float, what: str) -> None:  # noqa: ANN001
    end = time.monotonic() + deadline_s
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"not within {deadline_s:g} s: {what}")
        time.sleep(0.01)


def _kill_host_mid_run(extra: list[str]) -> tuple[float, StderrWatch]:
    """Start a long free-running main job, wait until its logging process has drained 1000
    rows, SIGKILL the control process; how long the logging process took to exit after it."""
    host = subprocess.Popen([PY, "-m", "maglev_hil", "--transport", "virtual", "--free-run",
                             "--duration", "600", "--progress", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        watch = StderrWatch(host.stderr)
        parent = psutil.Process(host.pid)
        _wait_for(lambda: _logging_process(parent) or host.poll() is not None,
                  START_DEADLINE_S, "the logging process started")
        assert host.poll() is None, "".join(watch.text)
        child = _logging_process(parent)
        assert child is not None
        # every helper of the run (multiprocessing's resource tracker too) must go with it
        helpers = parent.children()
        _wait_for(lambda: watch.cycles >= 1000 or host.poll() is not None, START_DEADLINE_S,
                  "the logging process drained 1000 rows")
        assert host.poll() is None, "".join(watch.text)  # still mid-run at the kill
        host.send_signal(signal.SIGKILL)
        host.wait(10)
        t_kill = time.monotonic()
        end = t_kill + EXIT_WITHIN_S
        while not _gone(child) and time.monotonic() < end:
            time.sleep(0.005)
        took = time.monotonic() - t_kill
        if not _gone(child):
            rss = child.memory_info().rss
            child.kill()
            pytest.fail(f"the logging process outlived the control process by "
                        f"{EXIT_WITHIN_S:g} s (rss {rss / 1e6:.0f} MB)")
        _wait_for(lambda: all(_gone(p) for p in helpers), EXIT_WITHIN_S,
                  f"every helper process of the run exited: {helpers}")
        return took, watch
    finally:
        if host.poll() is None:
            host.kill()
            host.wait()


def _consecutive_from_0(rows: np.ndarray, at_least: int) -> None:
    assert rows.size >= at_least
    assert np.array_equal(rows["cycle"], np.arange(rows.size))


def test_the_logging_process_exits_after_a_sigkill_of_the_control_process_leaving_its_log(
        tmp_path):
    log = tmp_path / "run.npz"
    took, watch = _kill_host_mid_run(["--log", str(log)])
    assert took < EXIT_WITHIN_S
    # every row the progress line had shown was drained, so it is in the file
    _consecutive_from_0(records.load(log), watch.cycles)


def test_the_same_with_a_recording_both_files_closed_and_readable(tmp_path):
    from maglev_hil.telemetry import reader

    log, rrd = tmp_path / "run.npz", tmp_path / "run.rrd"
    took, watch = _kill_host_mid_run(["--log", str(log), "--record", str(rrd)])
    assert took < EXIT_WITHIN_S
    rows = records.load(log)
    _consecutive_from_0(rows, watch.cycles)
    recorded = reader.read(rrd).rows
    _consecutive_from_0(recorded, watch.cycles)
    assert np.array_equal(recorded, rows[:recorded.size])
