"""What the main job's summary says in words: the residual's window (never a bare n/a), the
measured energy's caveat, the host stalls, the rig's faults by name, the progress line of a
cycle without a reading."""

from __future__ import annotations

import io

import numpy as np
import pytest
from loop_helpers import run_job, run_json

from firmware_protocol import Fault
from maglev_hil import records, rig_faults
from maglev_hil.commands import summary
from maglev_hil.logging.progress import ProgressLine
from maglev_hil.metrics import compute_metrics, residual_window


def test_a_10_s_run_uses_the_papers_window_and_a_3_s_run_its_last_2_s():
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "10"])
    assert rc == 0, err
    w = out["metrics"]["residual_window_s"]
    assert w[0] == 8.0 and 9.99 < w[1] <= 10.0
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "3"])
    assert rc == 0, err
    m = out["metrics"]
    assert m["residual_window_s"] == [pytest.approx(1.0, abs=2e-3), pytest.approx(2.999)]
    assert m["std_residual_m"] is not None and 3e-6 < m["std_residual_m"] < 7e-6
    rc, text, err = run_job(["--transport", "virtual", "--free-run", "--duration", "3"])
    assert "(measured, 0.999..2.999 s)" in text or "(measured, 1..2.999 s)" in text, text


def test_a_run_that_settles_late_or_never_says_why_it_has_no_residual():
    assert residual_window(3.0, None) is None
    assert residual_window(3.0, 2.95) is None  # settled 50 ms before the end: too little
    assert residual_window(3.0, 2.5) == (2.5, 3.0)  # settled later than end - 2 s
    assert residual_window(30.0, 0.04) == (28.0, 30.0)
    t = np.arange(0, 0.5, 1e-3)
    never = compute_metrics(t, -5e-3 * np.ones_like(t), window=None)
    assert never.residual_window_s is None and np.isnan(never.std_residual_m)
    line = summary._residual_line(never.to_dict())
    assert line.strip() == "mean residual     n/a (never settled)"


def test_energy_from_the_measured_position_carries_its_caveat():
    m = {"energy_j": -1.2e-5, "trajectory_source": "measured"}
    assert "sensor noise can make it negative" in summary._energy_line(m)
    assert "noise" not in summary._energy_line({**m, "trajectory_source": "true"})


def test_every_rig_fault_bit_has_words_and_the_watchdog_the_hosts_silence():
    for bit in Fault:
        text = rig_faults.describe(int(bit))
        assert text.endswith(f"(fault code 0x{int(bit):02x})") and "0x" not in text[:-18]
        assert len(text) > 40
    line = rig_faults.describe(0x01, silence_s=6.23e-3, watchdog_s=5e-3)
    assert line == ("rig watchdog tripped: the host was silent for 6.2 ms (> 5 ms); see "
                    "docs/realtime.md (fault code 0x01)")
    kept_writing = rig_faults.describe(0x01, silence_s=1.2e-3, watchdog_s=0.25)
    assert kept_writing.startswith("rig watchdog tripped although the host was silent for no "
                                   "more than 1.2 ms of its 250 ms: its commands did not reach")
    both = rig_faults.describe(0x18)
    assert "overvoltage" in both and "bad stream" in both and both.endswith("(fault code 0x18)")
    assert rig_faults.describe(0).startswith("rig reports FAULTED with no fault bit set")


def test_the_human_summary_states_host_stalls_and_the_worst_wake_up():
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "0.5"])
    assert rc == 0, err
    s = dict(out)
    s["timing"] = {**out["timing"], "wake_latency_us": {"p50": 0.1, "p99": 80.0, "p999": 900.0,
                                                        "max": 9800.0}}
    s["rig"] = {**out["rig"], "host_stalls": {
        "count": 3, "longest_ms": 9.8, "first": [],
        "message": "3 host stalls longer than the rig's 5 ms watchdog (longest 9.8 ms): a "
                   "physical rig would have cut the coils"}}
    text = summary.human(s)
    assert "  wake-up [us]      p50 0.1  p99 80  max 9800" in text
    assert ("  host stalls       3 host stalls longer than the rig's 5 ms watchdog (longest "
            "9.8 ms): a physical rig would have cut the coils") in text
    quiet = summary.human(out)
    assert "  host stalls       none longer than the rig's 5 ms watchdog" in quiet


def test_progress_shows_n_a_for_a_cycle_without_a_reading(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr("sys.stderr", err)
    p = ProgressLine(10.0, tty=False)
    row = records.empty(1)[0]
    row["cycle"], row["slot"], row["t_s"], row["y_m"], row["u_cmd_v"] = 5, 5, 0.005, np.nan, 0
    p.update(row)
    line = err.getvalue()
    assert " x1      n/a     u +0.0000 V" in line and "nan" not in line
    row["y_m"] = -1.5e-3
    p._next = 0.0
    row["cycle"], row["slot"] = 6, 6
    p.update(row)
    assert len(err.getvalue().splitlines()) == 2
    assert len(err.getvalue().splitlines()[1]) == len(line.splitlines()[0])  # same columns
