"""The rig's own faults through the main job: a host stall trips the rig's watchdog, a rig
that drops ARMED stops the run (issue 7, must-show)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from loop_helpers import load_log, run_json

from firmware_protocol import Fault, RigState
from maglev_hil import exitcodes


def test_a_host_stall_trips_the_rigs_watchdog_within_5_ms(tmp_path: Path):
    """`--inject host-stall@500` drills the firmware's watchdog: the virtual rig acts on it
    from frame 500 (before it, a stall of the machine is only counted), so the run ends in
    the watchdog's fault every time, with the host's silence in words."""
    log_path = tmp_path / "stall.npz"
    proc = subprocess.run([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                           "--duration", "1.5", "--inject", "host-stall@500", "--json",
                           "--log", str(log_path)], capture_output=True, text=True, timeout=120)
    out = json.loads(proc.stdout)
    assert proc.returncode == exitcodes.SAFETY_FAULT, proc.stderr
    fault = out["safety"]["faults"][0]
    assert fault["kind"] == "rig_fault" and "(fault code 0x01)" in fault["message"]
    m = re.search(r"rig watchdog tripped: the host was silent for ([0-9.]+) ms \(> 5 ms\); "
                  r"see docs/realtime.md", fault["message"])
    assert m is not None and float(m[1]) >= 20.0, fault["message"]  # the 20 ms stall
    assert fault["cycle"] in (500, 501)  # the first sample after the stall carries it
    rig = out["rig"]
    assert rig["watchdog_trips"] == 1 and rig["state"] == "faulted"
    assert rig["watchdog"] == "enforce"
    log = load_log(log_path)
    # the rig's own record: the last command before the stall is cycle 499's, written after
    # its sample and before cycle 500's; the watchdog latched 5 ms of rig time after it
    # (cycle 500's sample may come late: the host can wake late for it), and the coil has
    # had 0 V from then on
    t_ns, upper_v = log["rig_t_ns"], log["rig_upper_v"]
    state, faults = log["rig_state"], log["rig_faults"]
    trip_ns = int(round(rig["watchdog_trip_s"] * 1e9))
    cyc = log["flags"] != 2
    t499_ns, t500_ns = (int(round(log["t_s"][cyc][k] * 1e9)) for k in (499, 500))
    assert t499_ns + 5_000_000 - 1_000 <= trip_ns <= t500_ns + 5_000_000
    after = t_ns >= trip_ns
    assert after.any() and np.all(upper_v[after] == 0.0)
    assert np.all(state[after] == int(RigState.FAULTED))
    assert np.all(faults[after] & int(Fault.WATCHDOG))
    before = (t_ns < trip_ns) & (t_ns >= t500_ns)
    assert before.any() and np.all(upper_v[before] != 0.0)  # the voltage held until then
    assert np.all(state[t_ns < trip_ns] != int(RigState.FAULTED))


def test_a_rig_that_drops_armed_stops_the_run_on_that_frame():
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "2",
                             "--inject", "rig-disarm@500"])
    assert rc == exitcodes.SAFETY_FAULT, err
    fault = out["safety"]["faults"][0]
    assert fault["kind"] == "rig_disarmed" and fault["cycle"] == 500
    assert out["timing"]["cycles"] == 501 and out["rig"]["state"] == "idle"
    assert "rig reports not armed" in err and err.count("error:") == 1
