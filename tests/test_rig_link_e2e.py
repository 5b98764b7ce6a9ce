"""End to end without hardware: the main job drives the rig process (`maglev-hil rig`) over a
pty (serial mapping) and through python-can's slcan interface on an emulated adapter (CAN
mapping), each in its own process, as it would a rig (issue 9's must-shows).

Real time on a shared VM: a run the machine stalls is retried, and skipped if every try
stalled (a stall longer than the rig's watchdog is the designed fault, docs/realtime.md).
Runs whose subject is not the watchdog give the rig a 20 ms watchdog and the host a 15-cycle
sensor timeout, so a VM stall of a few ms costs superseded frames, not the run.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from loop_helpers import load_log
from rig_helpers import PY, error_lines, host_argv, rig_process, run_host

from firmware_protocol import POSITION_RESOLUTION_M, Fault, RigState
from maglev_hil import exitcodes, records
from maglev_hil.config import DEFAULT_PLANT, load_plant
from maglev_hil.metrics import record_metrics

TOLERANT = ["--watchdog-ms", "20"]
METRICS = ("settling_time_s", "rise_time_s", "overshoot_m", "iae_m_s", "energy_j",
           "mean_residual_m", "std_residual_m")


@pytest.fixture
def tolerant_safety(tmp_path: Path) -> Path:
    p = tmp_path / "tolerant.yaml"
    p.write_text("sensor:\n  timeout_frames: 15\n")
    return p


def _stalled(out: dict, rig: dict) -> bool:
    """The machine, not the link, ended the run: a host stall past the rig's watchdog, or
    a rig stall past the host's sensor timeout."""
    faults = out.get("safety", {}).get("faults", [])
    if not faults:
        return False
    stall_us = out["timing"]["period_error_us"]["max"] or 0.0
    # the rig process stalled, or the pty stopped delivering its frames for a while (the
    # host's commands, answering old frames, went stale at the rig)
    rig_stall = (rig.get("loop", {}).get("stalls", 0) > 0
                 or rig.get("link", {}).get("stale_commands", 0) > 0)
    kind = faults[0]["kind"]
    # a rig fault (its watchdog), a sensor timeout, or the disc thrown by a command held
    # through the stall
    return (kind in ("rig_fault", "sensor_timeout", "envelope")
            and (stall_us >= 4000.0 or rig_stall))


def _arming_stalled(proc: subprocess.CompletedProcess) -> bool:
    """Exit 4 while arming because the machine stalled the host or the rig past the
    watchdog before the run began (the rig latched WATCHDOG, or fell silent)."""
    return proc.returncode == exitcodes.TRANSPORT_ERROR and any(
        s in proc.stderr for s in ("faulted (code 0x01)", "faulted right after Arm",
                                   "went silent right after Arm", "no armed frame"))


def _pty_stalled(proc: subprocess.CompletedProcess, rig: dict) -> bool:
    """Exit 4 because a write found the pty full: the rig process had stalled and stopped
    draining it (its own record counts the stall)."""
    return (proc.returncode == exitcodes.TRANSPORT_ERROR and "Could not write" in proc.stderr
            and rig.get("loop", {}).get("stalls", 0) > 0)


def _armed_run_s(hlog: Path) -> float:
    """Rig time from the host's first frame to its last [s] (the wire has no other clock)."""
    h = load_log(hlog)
    used = np.flatnonzero(h["flags"] & records.FLAG_FRAME)
    return float(h["t_s"][used[-1]] - h["t_s"][used[0]]) if used.size else 0.0


def _run_pair(rig_args: list[str], host_args: list[str], kind: str, tmp: Path,
              tries: int = 3, drill_at_s: float | None = None,
              ) -> tuple[subprocess.CompletedProcess, dict, dict, Path, Path]:
    """drill_at_s: when the rig's drill comes, in rig time after the Arm; a run that a fault
    ended well before it was ended by the machine's stall, not by the drill: tried again."""
    for i in range(tries):
        rlog, hlog = tmp / f"rig{i}.npz", tmp / f"host{i}.npz"
        with rig_process([*rig_args], log=rlog) as rp:
            proc, out = run_host([*host_argv(kind, rp.paths[0]), *host_args, "--log",
                                  str(hlog)])
            rig = rp.stop()
        early = (drill_at_s is not None and proc.returncode == exitcodes.SAFETY_FAULT
                 and _armed_run_s(hlog) < drill_at_s - 0.1)
        if not ((proc.returncode == exitcodes.SAFETY_FAULT and _stalled(out, rig))
                or _arming_stalled(proc) or early):
            return proc, out, rig, hlog, rlog
    why = out["safety"]["faults"][0] if out else error_lines(proc.stderr)
    pytest.skip(f"every try: the machine stalled the run ({why}, as designed)")


def _armed_at_ms(rlog: Path) -> float:
    """Rig time of the first armed cycle in a rig's record [ms]."""
    r = load_log(rlog)
    armed = np.flatnonzero(r["rig_state"] == int(RigState.ARMED))
    return float(r["rig_t_ns"][armed[0]]) / 1e6 if armed.size else 0.0


def _measured(path: Path) -> dict:
    """The paper's metrics from a log's measured positions (the wire has no truth)."""
    pc = load_plant(DEFAULT_PLANT)
    rows = records.load(path).copy()
    rows["x1_true_m"] = np.nan
    return record_metrics(rows, pc.params, pc.x0[0], 1e-3)


@pytest.fixture(scope="module")
def virtual_spread(tmp_path_factory) -> dict[str, tuple[float, float]]:
    """Each metric's (min, max) over the virtual transport's runs of the same controller and
    noise, one per sensor seed (free-run: the sampled-data loop, no host clock)."""
    tmp = tmp_path_factory.mktemp("virtual")
    vals: dict[str, list[float]] = {k: [] for k in METRICS}
    for seed in range(6):
        log = tmp / f"virtual{seed}.npz"
        proc = subprocess.run([PY, "-m", "maglev_hil", "--transport", "virtual", "--free-run",
                               "--seed", str(seed), "--duration", "10", "--log", str(log)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        m = _measured(log)
        for k in METRICS:
            vals[k].append(m[k])
    return {k: (min(v), max(v)) for k, v in vals.items()}


def _within(m: dict, spread: dict, period_s: float) -> list[str]:
    """The metrics outside the virtual spread (free-run, six seeds), with the allowances
    README "Rig links" measures. The virtual transport in real time with --model-latency (a
    command acting when written, as on a rig; five 10 s runs) already spreads wider than its
    free-run seeds: settling 0.040-0.042 s against 0.043, overshoot 20-85 um against 15-20.
    The wire carries 2 um positions and 1 mV commands, which alone (the same loop simulated
    with them) raise the residual's std from 4.5-4.8 um to 6.6-8.0 um. So: the time metrics
    within three periods, the overshoot up to 5x, the std up to 1.8x, the mean residual
    within 2 um, iae and energy within 0.5x-2x."""
    out = []
    for k, (lo, hi) in spread.items():
        v = m[k]
        if k in ("settling_time_s", "rise_time_s"):
            lo, hi = lo - 3 * period_s, hi + 3 * period_s
        elif k == "std_residual_m":
            hi = 1.8 * hi
        elif k == "overshoot_m":
            lo, hi = 0.5 * lo, 5.0 * hi
        elif k == "mean_residual_m":
            lo, hi = -2e-6, 2e-6
        elif k in ("iae_m_s", "energy_j"):
            lo, hi = 0.5 * lo, 2.0 * hi
        if v is None or not lo <= v <= hi:
            out.append(f"{k}={v!r} not in [{lo:.4g}, {hi:.4g}]")
    return out


def _clean_link(out: dict, rig: dict) -> None:
    link = out["link"]
    assert link["bad_frames"] == {}, link
    assert link["link_lost_frames"] == 0, link  # every frame the rig sent arrived intact
    assert link["duplicated_frames"] == 0 and link["stale_frames"] == 0
    # the rig refused nothing (the C rig lists every reason, with its count)
    assert not any(rig["link"]["bad_frames"].values())
    if "commands_obeyed" in rig["link"]:  # the Python rig obeyed every command
        assert rig["link"]["commands_obeyed"] >= out["link"]["frames_out"] - 2


# -- the must-shows -------------------------------------------------------------------------


@pytest.mark.parametrize("firmware", [
    "python",
    pytest.param("c", marks=pytest.mark.skipif(shutil.which("gcc") is None,
                                                reason="the C rig needs gcc")),
])
def test_host_and_rig_over_a_pty_at_1_khz_for_10_s(tmp_path, tolerant_safety, virtual_spread,
                                                   firmware):
    """The Python rig model, and the C state machine a firmware author flashes. (10.2 s: the
    rig process's own stalls pause its clock, and the metrics want rig time up to 10 s.) The
    40 ms transient is sensitive to one late command, so the metrics get two runs (the
    link's figures must hold in every one)."""
    bad: list[str] = ["not run"]
    disturbed = True
    for _ in range(2):
        proc, out, rig, hlog, rlog = _run_pair(
            ["--pty", "--firmware", firmware],
            ["--duration", "10.2", "--safety", str(tolerant_safety), *TOLERANT], "serial",
            tmp_path, tries=2)
        assert proc.returncode == 0, proc.stderr
        assert out["timing"]["cycles"] + out["timing"]["skipped_cycles"] == 10_200
        _clean_link(out, rig)
        assert rig["rig"]["watchdog_trips"] == 0 and rig["rig"]["state"] == "idle"
        armed_ms = _armed_at_ms(rlog)
        if any(armed_ms <= t <= armed_ms + 200 for t in rig["loop"]["stall_at_ms"]):
            continue  # the rig process stalled inside the transient: the metrics are moot
        bad = _within(_measured(hlog), virtual_spread, 1e-3)
        if not bad:
            break
        disturbed = (rig["loop"].get("stalls", 0) > 0 or bool(rig["loop"]["stall_at_ms"])
                     or out["timing"]["skipped_cycles"] > 0)
        if not disturbed:  # an undisturbed run outside the spread is a failure at once
            break
    if bad and disturbed:  # every try was knocked by the machine: the link held, as asserted
        pytest.skip(f"the machine stalled every try; metrics moot ({bad[0]})")
    assert not bad, bad


def test_host_and_rig_over_slcan_across_processes(tmp_path, tolerant_safety):
    """python-can's real slcan interface on the rig's emulated adapter, at 1 kHz (the rate
    the README states it sustains) for 10 s."""
    proc, out, rig, hlog, _ = _run_pair(
        ["--slcan-pty"], ["--duration", "10", "--safety", str(tolerant_safety), *TOLERANT],
        "can", tmp_path, tries=2)
    assert proc.returncode == 0, proc.stderr
    _clean_link(out, rig)
    assert out["run"]["transport"] == "can" and out["rig"]["protocol"] == "2.0"
    m = _measured(hlog)
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 0.06


def _aligned(hlog: Path, rlog: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(what the controller saw, what the rig sent for it, matched) per used sample: host
    rows and rig frames aligned by rig timestamp (the host's rig time starts at its first
    sample; the offset is the one under which the first 200 samples agree best)."""
    h, r = load_log(hlog), load_log(rlog)
    used = (h["flags"] & records.FLAG_FRAME) != 0
    t_host = np.round(h["t_s"][used] * 1e6).astype(np.int64)
    y = h["y_m"][used]
    sent = r["tx_status"] >= 0
    tx_t = ((r["tx_t_ns"] + 500) // 1000)[sent]
    tx_y = r["tx_pos"][sent] * POSITION_RESOLUTION_M
    where = {int(t): i for i, t in enumerate(tx_t)}
    head = list(zip(t_host[:200].tolist(), y[:200].tolist(), strict=True))

    def agree(off: int) -> int:
        return sum(1 for t, v in head if (i := where.get(t + off)) is not None and tx_y[i] == v)

    off = max((int(t) - int(t_host[0]) for t in tx_t), key=agree)
    j = np.array([where.get(int(t) + off, -1) for t in t_host])
    return y, np.where(j >= 0, tx_y[np.maximum(j, 0)], np.nan), j >= 0


def test_dropped_and_corrupted_frames_are_counted_and_never_reach_the_controller(
        tmp_path, tolerant_safety):
    proc, out, rig, hlog, rlog = _run_pair(
        ["--pty", "--drop", "0.05", "--corrupt", "0.01", "--fault-seed", "7"],
        ["--duration", "4", "--safety", str(tolerant_safety), *TOLERANT], "serial", tmp_path)
    assert proc.returncode == 0, proc.stderr  # the run completes
    link, faults = out["link"], rig["link"]["faults"]
    assert faults["dropped"] > 100 and faults["corrupted_units"] > 200
    bad = link["bad_frames"]
    assert set(bad) <= {"bad_crc", "bad_length", "unknown_type", "bad_field",
                        "counter_repeat", "counter_jump"} and bad.get("bad_crc", 0) > 50
    # every frame that did not arrive intact is either lost on the link or refused by reason
    assert link["link_lost_frames"] > 100
    saw, sent, matched = _aligned(hlog, rlog)
    assert matched.all() and np.array_equal(saw, sent)  # no corrupted value got through


def test_a_host_killed_mid_run_gets_both_coils_cut_within_the_rigs_watchdog(tmp_path):
    """Retried when the host was no longer running at the kill (the machine stalled it into
    the rig's watchdog, or its arming, first)."""
    for i in range(3):
        rlog = tmp_path / f"rig{i}.npz"
        with rig_process(["--pty"], log=rlog) as rp:
            host = subprocess.Popen([PY, "-m", "maglev_hil",
                                     *host_argv("serial", rp.paths[0]), "--duration", "10"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            time.sleep(2.5)
            ended_early = host.poll() is not None
            host.send_signal(signal.SIGKILL)
            host.wait(10)
            time.sleep(0.3)
            out = rp.stop()
            r = rp.record()
        armed = bool(np.any(r["rig_state"] == int(RigState.ARMED)))
        if not ended_early and armed:
            break
    else:  # (not armed within 2.5 s: a start-up slowed by the machine)
        pytest.skip("every try: the machine stalled the host's run, or its start, before the kill")
    assert out["rig"]["watchdog_trips"] == 1 and out["rig"]["state"] == "faulted"
    trip_ns = round(out["rig"]["watchdog_trip_s"] * 1e9)
    last_cmd_ns = int(r["rx_t_ns"][r["rx_obeyed"] == 1][-1])
    assert 0 < trip_ns - last_cmd_ns <= out["rig"]["watchdog_ms"] * 1_000_000
    t, v, state = r["rig_t_ns"], r["rig_upper_v"], r["rig_state"]
    after = t >= trip_ns
    assert after.sum() > 100 and np.all(v[after] == 0.0)  # the rig's own record
    assert np.all(state[after] == int(RigState.FAULTED))
    assert np.all(r["rig_faults"][after] & int(Fault.WATCHDOG))


def test_a_rig_killed_mid_run_is_seen_at_once_and_the_host_exits_4(tmp_path, tolerant_safety):
    """The port hangs up: the host sees it at its next read, well inside even the default
    4-cycle sensor timeout, writes the safe command and exits 4. (The tolerant settings keep
    a VM stall from ending the run before the kill; a run whose rig process stalled just
    before dying, so that frames stopped before the kill, is tried again.)"""
    for i in range(3):
        hlog = tmp_path / f"host{i}.npz"
        with rig_process(["--pty", "--kill-at", "3500"]) as rp:
            proc, out = run_host([*host_argv("serial", rp.paths[0]), "--duration", "10",
                                  "--safety", str(tolerant_safety), *TOLERANT,
                                  "--log", str(hlog)])
            rp.proc.wait(10)
        if proc.returncode == exitcodes.SAFETY_FAULT or _arming_stalled(proc):
            continue  # a fault before the kill, or at arming: the machine's stall
        h = load_log(hlog)
        used = np.flatnonzero(h["flags"] & records.FLAG_FRAME)
        final = np.flatnonzero(h["flags"] & records.FLAG_FINAL)
        if len(final) == 1 and final[0] - used[-1] <= 4:
            break
    else:
        pytest.skip("every try: the machine stalled the run, or the rig just before its kill")
    assert rp.proc.returncode == -signal.SIGKILL
    assert proc.returncode == exitcodes.TRANSPORT_ERROR, proc.stderr
    lines = error_lines(proc.stderr)
    assert len(lines) == 1 and "hung up" in lines[0], proc.stderr
    assert lines[0].count("serial") == 1 and lines[0].count(rp.paths[0]) == 1  # named once
    # the kill came at frame 3500 after the Arm: 3.5 s of rig time into the armed run (the
    # host's first frame follows the Arm by the phase lock's 16 frames and a few)
    ran_s = h["t_s"][used[-1]] - h["t_s"][used[0]]
    assert 3.40 <= ran_s < 3.50, ran_s
    assert out["run"]["stopped_by"] == "link"
    assert not h["enable"][final[0]] and h["u_cmd_v"][final[0]] == 0.0  # the safe command


def test_the_rigs_drills_count_from_the_arm_not_from_its_start():
    """A host that takes its time (1.5 s, 1500 frames of an idle rig) to connect and arm:
    `--kill-at 200` kills the rig 200 frames after the Arm, not 200 ms after its start."""
    from maglev_hil.transport import TransportError
    from maglev_hil.transport.serial import SerialTransport

    with rig_process(["--pty", "--kill-at", "200"]) as rp:
        host = SerialTransport(rp.paths[0], period_s=1e-3, watchdog_ms=250)
        try:
            time.sleep(1.0)  # (a host's start-up; the rig's own real-time set-up, too)
            host.open()
            time.sleep(0.5)
            assert rp.proc.poll() is None  # alive 1.5 s after its start: not armed yet
            host.arm()
            armed = time.monotonic()
            rp.proc.wait(10)
            died_after_s = time.monotonic() - armed
        finally:
            with contextlib.suppress(TransportError):  # the rig is gone: no Disarm reply
                host.close()
    assert rp.proc.returncode == -signal.SIGKILL
    assert died_after_s < 2.0  # 200 frames after the Arm, less the ones arm() took


def test_a_silent_rig_is_a_sensor_timeout_within_4_cycles(tmp_path):
    """The rig alive, its link silent (a cable cut on the rig's side): exit 3."""
    proc, out, rig, hlog, _ = _run_pair(["--pty", "--silent", "100@3000"],
                                        ["--duration", "10"], "serial", tmp_path,
                                        drill_at_s=3.0)
    assert proc.returncode == exitcodes.SAFETY_FAULT, proc.stderr
    fault = out["safety"]["faults"][0]
    assert fault["kind"] == "sensor_timeout", fault
    h = load_log(hlog)
    used = np.flatnonzero(h["flags"] & records.FLAG_FRAME)
    assert h["cycle"][-2] - h["cycle"][used[-1]] <= 4  # the last row is the final command
    # silent from frame 3000 after the Arm: 3 s of rig time into the armed run
    assert 2.90 <= _armed_run_s(hlog) < 3.00


@pytest.mark.parametrize("rig_args, kind", [
    (["--out-of-range", "3000"], "sensor_range"),
    (["--inject", "stuck@3000"], "sensor_stuck"),
])
def test_a_sensor_fault_at_the_rig_is_the_hosts_fault(tmp_path, rig_args, kind, tolerant_safety):
    proc, out, _, hlog, _ = _run_pair(["--pty", *rig_args],
                                      ["--duration", "10", "--safety", str(tolerant_safety),
                                       *TOLERANT], "serial", tmp_path,
                                      drill_at_s=3.0 if kind == "sensor_range" else None)
    assert proc.returncode == exitcodes.SAFETY_FAULT, proc.stderr
    assert out["safety"]["faults"][0]["kind"] == kind
    assert out["diverged"] is (kind == "sensor_range")
    if kind == "sensor_range":  # --out-of-range counts from the Arm: 3 s into the armed run
        h = load_log(hlog)
        used = np.flatnonzero(h["flags"] & records.FLAG_FRAME)
        at = np.flatnonzero(h["fault"])[0]
        assert 2.90 <= h["t_s"][at] - h["t_s"][used[0]] <= 3.00


@pytest.mark.parametrize("version", ["1.0", "3.0"])
def test_a_rig_of_another_major_is_refused_in_one_line(version):
    with rig_process(["--pty", "--protocol-version", version]) as rp:
        proc, _ = run_host([*host_argv("serial", rp.paths[0]), "--duration", "1"])
        rig = rp.stop()
    assert proc.returncode == exitcodes.TRANSPORT_ERROR
    lines = error_lines(proc.stderr)
    assert lines == [f"maglev-hil: error: serial {rp.paths[0]}: protocol version mismatch: "
                     f"host speaks 2.0, rig speaks {version} (major versions must match)"]
    assert rig["link"]["controls"].get("arm", 0) == 0


def _first_and_second(kind: str, rig_args: list[str], safety: Path, n_paths: int
                      ) -> tuple[subprocess.CompletedProcess, dict, subprocess.CompletedProcess,
                                 dict]:
    """A first host runs 4 s; 2 s in, a second host tries the same rig (on the second pty if
    there are two). Retried while the machine stalls the first run."""
    for _ in range(3):
        with rig_process(rig_args, n_paths=n_paths) as rp:
            argv = [PY, "-m", "maglev_hil", *host_argv(kind, rp.paths[0]), "--duration", "4",
                    "--safety", str(safety), *TOLERANT, "--json"]
            first = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
            time.sleep(2.0)
            second, _ = run_host([*host_argv(kind, rp.paths[-1]), "--duration", "1"])
            out, err = first.communicate(timeout=60)
            rig = rp.stop()
        done = subprocess.CompletedProcess(argv, first.returncode, out, err)
        first_out = json.loads(out) if out.strip().startswith("{") else {}
        stalled = ((done.returncode == exitcodes.SAFETY_FAULT and _stalled(first_out, rig))
                   or _arming_stalled(done) or _pty_stalled(done, rig))
        if not stalled:  # (a stall while arming: the rig's watchdog, before the run)
            return done, rig, second, first_out
    pytest.skip("every try: the machine stalled the first host's run")


def test_a_second_host_is_refused_arm_on_a_shared_bus_and_the_first_run_goes_on(
        tolerant_safety):
    """Two hosts on one emulated CAN bus (two slcan adapters): the second is refused at Arm
    by the rig (another session runs); the first completes without a fault."""
    first, rig, second, out = _first_and_second("can", ["--slcan-pty", "--hosts", "2"],
                                                tolerant_safety, 2)
    assert first.returncode == 0, first.stderr
    assert second.returncode == exitcodes.TRANSPORT_ERROR, second.stderr
    assert len(error_lines(second.stderr)) == 1
    assert "refuses Arm: REFUSED, the rig is armed by another host" in second.stderr
    assert out["safety"]["faults"] == [] and out["link"]["bad_frames"] == {}
    assert rig["link"]["controls"]["arm"] == 2 and rig["link"]["controls"]["disarm"] == 1
    assert rig["rig"]["watchdog_trips"] == 0


def test_a_second_host_on_a_serial_port_is_refused_at_open(tolerant_safety):
    first, rig, second, out = _first_and_second("serial", ["--pty"], tolerant_safety, 1)
    assert first.returncode == 0, first.stderr
    lines = error_lines(second.stderr)
    assert second.returncode == exitcodes.TRANSPORT_ERROR and len(lines) == 1
    assert "cannot open" in lines[0] and "lock" in lines[0]
    assert out["safety"]["faults"] == [] and rig["rig"]["watchdog_trips"] == 0
