"""The safety supervisor, driving the real loop on the virtual transport with injected faults.

Each fault must: command the safe value (0 V, disabled) on the very cycle it is detected,
never let a command exceed the configured limits, stop the run with exit status 3 and one line
naming the fault.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from loop_helpers import load_log, run_json

from firmware_protocol import CoilCommand, FieldRangeError
from maglev_hil import exitcodes
from maglev_hil.config import CONFIG_DIR, DEFAULT_PLANT, ConfigError, load_controller, load_plant
from maglev_hil.link.status import STATUS_ARMED, STATUS_FAULTED, STATUS_UPPER_VALID
from maglev_hil.records import FLAG_FINAL, FLAG_FRAME
from maglev_hil.safety import (
    DEFAULT_SAFETY,
    WIRE_MAX_V,
    WIRE_MIN_V,
    FaultKind,
    SafetyConfig,
    State,
    Supervisor,
    check_controller_fits,
    check_safety_fits,
    load_safety,
)
from maglev_hil.transport.base import SensorSample

LIMIT_V = 10.0
SLEW_V_PER_CYCLE = 20.0  # configs/safety/default.yaml: 20000 V/s at 1 ms

# injection -> (cycles the fault may be detected on, kind, words of the one-line message)
CASES = {
    "sensor-nan@300": (range(300, 301), FaultKind.SENSOR_NAN, "NaN"),
    # the reading frozen from frame 300 while the drive drifts: not before stuck_s (50 ms),
    # within 200 ms (where, depends on the drift the noise of frame 300 leaves)
    "stuck@300": (range(350, 500), FaultKind.SENSOR_STUCK, "stuck"),
    "knock@300": (range(300, 301), FaultKind.ENVELOPE, "envelope"),
    "silence@300": (range(303, 304), FaultKind.SENSOR_TIMEOUT, "timeout"),  # 4 cycles: 300..303
    "rig-fault@300": (range(300, 301), FaultKind.RIG_FAULT,
                      "rig latched a bad stream: it refused frames many times in a row while "
                      "armed (noise on the cable, a wrong baud rate or bitrate, another host on "
                      "the link) (fault code 0x10)"),
    "controller-nan@300": (range(300, 301), FaultKind.CONTROLLER_NAN,
                           "controller output is NaN"),
    "controller-blowup@300": (range(300, 301), FaultKind.CONTROLLER_BOUNDS,
                              "outside [-10, 10] V"),
}


def _check_commands(log: dict[str, np.ndarray]) -> None:
    """No command beyond the voltage bounds or the slew limit, on any cycle."""
    u, en = log["u_cmd_v"], log["enable"]
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= LIMIT_V)
    assert np.all(u[en == 0] == 0.0)
    steps = np.abs(np.diff(np.concatenate(([0.0], u))))
    assert np.all(steps <= SLEW_V_PER_CYCLE + 1e-12)


@pytest.mark.parametrize("inject", list(CASES))
def test_injected_fault_is_safe_on_the_cycle_it_is_detected(tmp_path: Path, inject: str):
    cycles, kind, words = CASES[inject]
    log_path = tmp_path / "run.npz"
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "2",
                             "--controller", str(CONFIG_DIR / "controllers" / "ppi.yaml"),
                             "--inject", inject, "--log", str(log_path)])
    assert rc == exitcodes.SAFETY_FAULT
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    [fault] = out["safety"]["faults"]
    cycle = fault["cycle"]
    assert fault["kind"] == kind.key and cycle in cycles
    assert f"safety fault at cycle {cycle} " in lines[0] and words in lines[0]
    assert out["timing"]["cycles"] == cycle + 1  # the run stopped after the fault's cycle
    log = load_log(log_path)
    k = np.flatnonzero(log["cycle"] == cycle)[0]
    assert log["fault"][k] == kind and log["u_cmd_v"][k] == 0.0 and log["enable"][k] == 0
    assert np.all(log["enable"][:k] == 1) and np.all(log["fault"][:k] == 0)  # not earlier
    assert log["flags"][-1] == FLAG_FINAL and log["u_cmd_v"][-1] == 0.0
    _check_commands(log)


def test_a_controller_clamp_beyond_the_safety_bounds_is_a_config_error(tmp_path: Path):
    """Safety bounds of +-0.1 V inside the controller's clamp (the plant's +-10 V): the
    controller may give what the supervisor faults on (it did, at cycle 0, exit 3), so the
    pre-run check refuses it: one line, exit 2, nothing run (issue 16)."""
    safety = tmp_path / "tight.yaml"
    safety.write_text("voltage: {min_v: -0.1, max_v: 0.1}\n")
    r = subprocess.run([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                        "--free-run", "--duration", "1", "--json", "--controller",
                        str(CONFIG_DIR / "controllers" / "ft_ppi_sim.yaml"),
                        "--safety", str(safety)], capture_output=True, text=True, timeout=120)
    assert r.returncode == exitcodes.BAD_INPUT and r.stdout == ""
    err = r.stderr
    [line] = [ln for ln in err.splitlines() if ln.strip()]
    assert line.startswith(f"maglev-hil: error: {safety}: voltage.min_v: -0.1 V is inside "
                           "the controller's output clamp [-10, 10] V"), err


def test_a_controller_clamp_that_cannot_hold_the_disc_is_a_config_error(tmp_path: Path):
    """A clamp within the safety bounds but below twice the hold input u* = 0.01219 V."""
    d = yaml.safe_load((CONFIG_DIR / "controllers" / "ppi.yaml").read_text(encoding="utf-8"))
    d["output"] = {"u_min": -0.1, "u_max": 0.02}
    cfile = tmp_path / "weak.yaml"
    cfile.write_text(yaml.safe_dump(d), encoding="utf-8")
    cc = load_controller(cfile)
    with pytest.raises(ConfigError, match=r"output.u_max: the output clamp \[-0.1, 0.02\] V does "
                                          r"not admit 0.02439 V, the plant's hold input"):
        check_controller_fits(SafetyConfig(), cc, PLANT)
    check_controller_fits(SafetyConfig(min_v=-0.1, max_v=0.1),
                          replace(cc, u_max=0.05), PLANT)


def test_slew_limit_clamps_and_counts(tmp_path: Path):
    """A tight slew limit limits the command's steps on every cycle; the run goes on."""
    safety = tmp_path / "slew.yaml"
    safety.write_text("voltage: {slew_v_per_s: 20.0}\n")  # 0.02 V per 1 ms cycle
    log_path = tmp_path / "run.npz"
    rc, out, _ = run_json(["--transport", "virtual", "--free-run", "--duration", "1",
                           "--safety", str(safety), "--log", str(log_path)])
    assert rc == exitcodes.OK and out["safety"]["slew_limited_cycles"] > 0
    u = load_log(log_path)["u_cmd_v"]
    assert np.max(np.abs(np.diff(np.concatenate(([0.0], u))))) <= 0.02 + 1e-12


def _frame(y: float, rx_ns: int = 0, status: int = STATUS_UPPER_VALID | STATUS_ARMED,
           t_us: int = 0) -> SensorSample:
    return SensorSample(0, t_us, y, math.nan, status, 0, rx_ns)


def test_supervisor_units_stale_frame_range_and_latch():
    sup = Supervisor(SafetyConfig())
    sup.activate()
    assert sup.check_frame(_frame(0.001, rx_ns=0), 1_000_000, 0, 0.0)
    assert sup.limit(1.0, 1e-3, 0, 0.0) == 1.0
    # a stale frame is not used and counts toward the timeout, but alone is no fault
    assert not sup.check_frame(_frame(0.001, rx_ns=0), 10_000_000, 1, 0.001)
    assert sup.fault is None and sup.stale_frames == 1
    assert sup.check_frame(_frame(0.0011, rx_ns=0), 1_000_000, 2, 0.002)  # resets the count
    n = round(SafetyConfig().timeout_s / 1e-3)  # periods of 1 ms
    for k in range(3, 3 + n):
        sup.check_frame(_frame(0.001, rx_ns=0), 10_000_000, k, k * 1e-3)
    assert sup.fault.kind is FaultKind.SENSOR_TIMEOUT and sup.fault.cycle == 3 + n - 1
    assert sup.state is State.FAULT
    assert sup.limit(1.0, 1e-3, 2, 0.002) == 0.0  # latched
    sup.activate()
    assert sup.faulted  # a latched fault cannot be re-armed
    sup2 = Supervisor(SafetyConfig())
    assert not sup2.check_frame(_frame(0.03), 0, 0, 0.0)
    assert sup2.fault.kind is FaultKind.SENSOR_RANGE


def test_inactive_supervisor_never_drives():
    sup = Supervisor(SafetyConfig())
    assert sup.limit(3.0, 1e-3, 0, 0.0) == 0.0 and not sup.faulted


def test_dry_run_reads_sensors_and_never_enables_the_coils(tmp_path: Path):
    log_path = tmp_path / "dry.npz"
    rc, out, _ = run_json(["--transport", "virtual", "--free-run", "--duration", "0.5",
                           "--dry-run", "--log", str(log_path)])
    assert rc == exitcodes.OK and out["timing"]["cycles"] == 500
    log = load_log(log_path)
    assert np.all(log["enable"] == 0) and np.all(log["u_cmd_v"] == 0.0)
    used = log["flags"] == FLAG_FRAME
    assert np.all(np.isfinite(log["y_m"][used]))
    assert np.all(log["x1_true_m"] == -5e-3)  # the disc stays on its support


# -- fault kinds --------------------------------------------------------------------------------
def test_fault_kind_values_are_appended_never_renumbered():
    """The value is logged every cycle: old logs must keep their meaning."""
    assert {k.name: k.value for k in FaultKind} == {
        "NONE": 0, "RIG_FAULT": 1, "SENSOR_NAN": 2, "SENSOR_INVALID": 3, "SENSOR_RANGE": 4,
        "SENSOR_STUCK": 5, "SENSOR_TIMEOUT": 6, "ENVELOPE": 7, "CONTROLLER_NAN": 8,
        "CONTROLLER_BOUNDS": 9, "LOOP_ERROR": 10, "RIG_DISARMED": 11,
    }


def test_the_faults_that_left_the_safe_region_are_envelope_and_sensor_range():
    assert {k for k in FaultKind if k.left_safe_region} == {FaultKind.ENVELOPE,
                                                            FaultKind.SENSOR_RANGE}


# -- the rig's status bits ---------------------------------------------------------------------
def test_an_active_run_faults_on_the_frame_the_rig_reports_not_armed():
    sup = Supervisor(SafetyConfig())
    sup.activate()
    assert sup.check_frame(_frame(0.0), 0, 0, 0.0)
    assert sup.limit(1.0, 1e-3, 0, 0.0) == 1.0
    assert not sup.check_frame(_frame(0.0, status=STATUS_UPPER_VALID), 0, 1, 0.001)
    assert sup.fault.kind is FaultKind.RIG_DISARMED and sup.fault.cycle == 1
    assert sup.fault.message.startswith("rig reports not armed")
    assert sup.limit(1.0, 1e-3, 1, 0.001) == 0.0 and not sup.active


def test_a_dry_run_reads_a_rig_that_is_not_armed_without_fault():
    sup = Supervisor(SafetyConfig())  # INACTIVE: the coils are never driven
    for k in range(200):
        assert sup.check_frame(_frame(0.0, status=STATUS_UPPER_VALID, t_us=k * 1000), 0, k,
                               k * 1e-3)
    assert sup.fault is None


def test_a_faulted_rig_is_reported_as_its_fault_not_as_disarmed():
    sup = Supervisor(SafetyConfig())
    sup.activate()
    assert not sup.check_frame(_frame(0.0, status=STATUS_UPPER_VALID | STATUS_FAULTED), 0, 0,
                               0.0)
    assert sup.fault.kind is FaultKind.RIG_FAULT


# -- the stuck check (the Supervisor driven as the loop drives it) -----------------------------
REST_V = 0.0122  # about the paper's hold voltage


LEAD = 10  # frames of a moving reading before each sequence, as a run starts (the disc lifts)


def _drive(ys: list[float], us: list[float], cfg: SafetyConfig | None = None,
           lead_us: list[float] | None = None) -> Supervisor:
    """LEAD frames whose reading moves (under `lead_us`, default the first command), then
    frame k of `ys` with command k of `us`; frame n at n ms of rig time, each followed by its
    command, as the loop calls them. Stops at a fault."""
    ys = [ys[0] + 1e-5 * (LEAD - k) for k in range(LEAD)] + list(ys)
    us = (lead_us or [us[0]] * LEAD) + list(us)
    sup = Supervisor(cfg or SafetyConfig())
    sup.check_frame_age = False
    sup.activate()
    for k, (y, u) in enumerate(zip(ys, us, strict=True)):
        if not sup.check_frame(_frame(y, t_us=k * 1000), 0, k, k * 1e-3):
            break
        sup.limit(u, 1e-3, k, k * 1e-3)
    return sup


def test_a_frozen_reading_under_a_steady_drive_never_trips():
    sup = _drive([3e-6] * 10_000, [REST_V] * 10_000)
    assert sup.fault is None


def test_a_frozen_reading_under_a_drifting_drive_trips_no_earlier_than_stuck_s():
    """A 10 mV/s drift (250 uV between the two blocks of 25 ms) and a 10 V/s one both trip
    on the frame that ends the second block: stuck_s = 50 ms after the reading froze."""
    for rate in (10e-3, 10.0):
        sup = _drive([3e-6] * 1000, [REST_V + rate * k * 1e-3 for k in range(1000)])
        assert sup.fault is not None and sup.fault.kind is FaultKind.SENSOR_STUCK
        assert sup.fault.cycle == LEAD + 50 and "stuck at 3e-06 m" in sup.fault.message


def test_a_drift_below_stuck_drive_v_does_not_trip():
    # 20 uV between the first block and any later one: under the 50 uV of the default
    us = [REST_V] * 25 + [REST_V + 20e-6] * 9975
    assert _drive([3e-6] * 10_000, us).fault is None
    us = [REST_V] * 25 + [REST_V + 80e-6] * 9975  # the same shape above it: trips
    assert _drive([3e-6] * 10_000, us).fault.kind is FaultKind.SENSOR_STUCK


def test_chatter_at_half_the_loop_rate_is_not_drive():
    """The finite-time laws chatter by +-5 mV from cycle to cycle around a quantised reading
    at rest, dying out over a few hundred ms; the (1, 2, 1)/4 smoothing cancels it, so
    blocks of an odd number of cycles do not see a drift that is not there (unsmoothed, the
    first block's mean is 0.2 mV off)."""
    def chatter(k: int) -> float:
        return REST_V + 5e-3 * 0.995 ** k * (1 if k % 2 else -1)

    us = [chatter(k) for k in range(10_000)]
    sup = _drive([0.0] * 10_000, us, lead_us=[chatter(k) for k in range(-LEAD, 0)])
    assert sup.fault is None


def test_a_reading_that_moves_restarts_the_window():
    # the drive drifts fast, but the reading steps by one 1 um quantum every 40 ms (> the
    # 0.5 um tolerance): no window reaches stuck_s
    ys = [1e-6 * ((k // 40) % 2) for k in range(5000)]
    assert _drive(ys, [REST_V + 1.0 * k * 1e-3 for k in range(5000)]).fault is None


def test_stuck_s_zero_turns_the_check_off():
    sup = _drive([3e-6] * 1000, [REST_V + 1.0 * k * 1e-3 for k in range(1000)],
                 SafetyConfig(stuck_s=0.0))
    assert sup.fault is None


def _quantised_plant(tmp_path: Path) -> Path:
    """The paper's plant with a noise-free sensor of 1 um steps."""
    d = yaml.safe_load(DEFAULT_PLANT.read_text(encoding="utf-8"))
    d["sensor"].update(noise_std_m=0.0, quantization_m=1.0e-6)
    path = tmp_path / "quantised.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False), encoding="utf-8")
    return path


def _longest_repeat(y: np.ndarray) -> int:
    """The longest run of identical consecutive values."""
    change = np.flatnonzero(np.diff(y) != 0.0)
    edges = np.concatenate(([-1], change, [y.size - 1]))
    return int(np.max(np.diff(edges)))


@pytest.mark.parametrize("controller", ["ft_ppi_experiment", "ppi", "ft_ppi_sim"])
def test_a_quantised_noise_free_sensor_at_rest_does_not_trip(tmp_path: Path, controller: str):
    """The disc settles and the reading repeats for seconds (the exact-equality check of 50
    frames tripped at 207 ms); the drive is steady, so the sensor is not stuck."""
    log_path = tmp_path / "run.npz"
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "3",
                             "--plant", str(_quantised_plant(tmp_path)),
                             "--controller", str(CONFIG_DIR / "controllers" / f"{controller}.yaml"),
                             "--log", str(log_path)])
    assert rc == exitcodes.OK, err
    assert out["safety"]["faults"] == [] and out["timing"]["cycles"] == 3000
    log = load_log(log_path)
    y = log["y_m"][log["flags"] == FLAG_FRAME]
    assert y.size == 3000 and _longest_repeat(y) >= 2000  # at rest: one reading for 2 s


def test_a_dry_run_with_a_quantised_noise_free_sensor_does_not_trip(tmp_path: Path):
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "3",
                             "--dry-run", "--plant", str(_quantised_plant(tmp_path))])
    assert rc == exitcodes.OK, err
    assert out["safety"]["faults"] == [] and out["timing"]["cycles"] == 3000


def test_the_stuck_drill_with_the_default_controller_trips(tmp_path: Path):
    """`--inject stuck@500` (the reading of frame 500 from then on, default noise): the drive
    drifts, so SENSOR_STUCK, no earlier than stuck_s after the freeze."""
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "2",
                             "--inject", "stuck@500"])
    assert rc == exitcodes.SAFETY_FAULT
    [fault] = out["safety"]["faults"]
    assert fault["kind"] == "sensor_stuck" and 550 <= fault["cycle"] < 700
    assert err.strip().splitlines() == [err.strip()] and "stuck" in err


# -- the safety config against the plant, the wire and the rig's watchdog -------------------
PLANT = load_plant(DEFAULT_PLANT)


def _safety(tmp_path: Path, text: str) -> SafetyConfig:
    path = tmp_path / "safety.yaml"
    path.write_text(text, encoding="utf-8")
    return load_safety(path)


def test_the_shipped_safety_config_fits_the_shipped_plant_at_1_khz():
    sc = load_safety(DEFAULT_SAFETY)
    check_safety_fits(sc, PLANT, 1e-3, 5e-3)
    check_safety_fits(sc, PLANT, 1e-3)  # the rig's default watchdog is 5 ms
    assert sc == SafetyConfig(source=str(DEFAULT_SAFETY))  # the file and the defaults agree


@pytest.mark.parametrize("text, key, words", [
    ("voltage: {max_v: 100.0}\n", "voltage.max_v", "input.u_max"),
    ("voltage: {min_v: -12.0}\n", "voltage.min_v", "input.u_min"),
    ("position: {x1_max_m: 0.02}\n", "position.x1_max_m", "envelope.x1_m"),
    ("sensor: {timeout_s: 1000.0}\n", "sensor.timeout_s", "watchdog of 5 ms"),
    ("sensor: {timeout_s: 0.006}\n", "sensor.timeout_s", "at most 0.005"),
], ids=["max_v-100", "min_v-below-plant", "envelope-wider", "timeout-1e6", "timeout-6"])
def test_a_safety_config_wider_than_what_lies_below_is_one_line(tmp_path: Path, text: str,
                                                                key: str, words: str):
    sc = _safety(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        check_safety_fits(sc, PLANT, 1e-3, 5e-3)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{sc.source}: {key}: ") and words in msg


def test_a_safety_config_beyond_the_wire_is_refused_inside_a_wider_plant(tmp_path: Path):
    d = yaml.safe_load(DEFAULT_PLANT.read_text(encoding="utf-8"))
    d["input"] = {"u_min": -50.0, "u_max": 50.0}
    path = tmp_path / "strong.yaml"
    path.write_text(yaml.safe_dump(d), encoding="utf-8")
    strong = load_plant(path)
    for text, key in (("voltage: {min_v: -40.0, max_v: 30.0}\n", "voltage.min_v"),
                      ("voltage: {min_v: -30.0, max_v: 40.0}\n", "voltage.max_v")):
        with pytest.raises(ConfigError, match=f"{key}: .* beyond what the wire carries"):
            check_safety_fits(_safety(tmp_path, text), strong, 1e-3, 5e-3)
    check_safety_fits(SafetyConfig(min_v=WIRE_MIN_V, max_v=WIRE_MAX_V), strong, 1e-3, 5e-3)


def test_the_wire_voltage_range_is_the_codecs():
    CoilCommand.from_volts(0, 0, WIRE_MAX_V, WIRE_MIN_V).pack_body()
    for upper, lower in ((WIRE_MAX_V + 1e-3, 0.0), (0.0, WIRE_MIN_V - 1e-3)):
        with pytest.raises(FieldRangeError):
            CoilCommand.from_volts(0, 0, upper, lower).pack_body()


def test_a_sensor_timeout_equal_to_the_watchdog_fits_and_a_slow_loop_is_named():
    check_safety_fits(SafetyConfig(timeout_s=0.005), PLANT, 1e-3, 5e-3)
    check_safety_fits(SafetyConfig(timeout_s=0.005), PLANT, 2.5e-3, 5e-3)  # 2 periods
    with pytest.raises(ConfigError, match="sensor.timeout_s: 0.004 s .8 ms in periods"):
        check_safety_fits(SafetyConfig(timeout_s=0.004), PLANT, 8e-3, 5e-3)  # 1 period: 8 ms
    with pytest.raises(ConfigError, match="loop period itself is longer than the watchdog"):
        check_safety_fits(SafetyConfig(timeout_s=0.001), PLANT, 10e-3, 5e-3)


@pytest.mark.parametrize("text, key", [
    ("voltage: {max_v: -1.0}\n", "voltage.max_v"),
    ("sensor: {stuck_frames: 50}\n", "sensor.stuck_frames"),  # the old key: refused, not ignored
    ("sensor: {stuck_s: -0.05}\n", "sensor.stuck_s"),
    ("sensor: {stuck_drive_v: 0.0}\n", "sensor.stuck_drive_v"),
    ("sensor: {stuck_tolerance_m: -1.0e-6}\n", "sensor.stuck_tolerance_m"),
    ("sensor: {timeout_s: 0}\n", "sensor.timeout_s"),
    ("sensor: {timeout_frames: 4}\n", "sensor.timeout_frames"),  # the old key: named
    ("position: {x1_max_m: 0.5}\n", "position.x1_max_m"),
    ("voltage: {slew: 3}\n", "voltage.slew"),
])
def test_bad_safety_config_names_the_key(tmp_path: Path, text: str, key: str):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_safety(f)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_mid_run_stops_cleanly(tmp_path: Path, sig: signal.Signals, resting_rig_plant):
    """The real CLI in a subprocess: safe command, log written and closed, exit 0. (The
    disc rests on its support: a stall of the machine cannot throw it before the signal.)"""
    log_path = tmp_path / "run.npz"
    proc = subprocess.Popen(
        [sys.executable, "-m", "maglev_hil", "--transport", "virtual", "--duration", "20",
         "--rig-plant", str(resting_rig_plant), "--json", "--progress", "--log",
         str(log_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stderr is not None
    line = proc.stderr.readline()  # the first progress line: the loop is running
    while line and "cycles" not in line:  # (after the real-time set-up's report)
        line = proc.stderr.readline()
    assert "cycles" in line
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == exitcodes.OK, err
    summary = json.loads(out)
    assert summary["run"]["stopped_by"] == sig.name
    assert 0 < summary["timing"]["cycles"] < 20_000
    assert summary["safety"]["faults"] == []
    log = load_log(log_path)
    assert log["flags"][-1] == FLAG_FINAL
    assert log["u_cmd_v"][-1] == 0.0 and log["enable"][-1] == 0
    assert log["cycle"].size == summary["timing"]["cycles"] + 1


def test_a_sensor_range_beyond_the_wires_valid_readings_is_refused(tmp_path: Path):
    from firmware_protocol import POSITION_RANGE_M

    wide = POSITION_RANGE_M[1] * 1.01
    sc = _safety(tmp_path, f"sensor: {{range_m: {wide!r}}}\n")
    with pytest.raises(ConfigError, match="sensor.range_m: .* wider than the wire"):
        check_safety_fits(sc, PLANT, 1e-3, 5e-3)
