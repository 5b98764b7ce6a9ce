"""End to end without hardware: the main job drives the rig process (`maglev-hil rig`) over a
pty (serial mapping) and through python-can's slcan interface on an emulated adapter (CAN
mapping), each in its own process, as it would a rig (issue 9's must-shows).

Function apart from timing: these tests are about what the link does, not how fast, so every
run uses the timing a shared machine needs: the host asks the rig for a 250 ms watchdog and
uses the packaged `shared-machine` safety file (a 200-cycle sensor timeout inside it, frames
up to 100 ms old still used). A stall of the machine then costs frames, never the link. The
rig's disc rests on its support (`resting_rig_plant`: too heavy to lift), so a stall cannot
throw it out of the envelope either, and each test asserts what the link does every time.
How well the loop regulates a levitating disc over the wire, and how fast the link is, are
figures of tools/bench_link.py.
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
from maglev_hil.config import CONFIG_DIR

#: The shared machine's timing (module docstring): the rig's watchdog, the host's safety.
SHARED = ["--watchdog-ms", "250", "--safety", str(CONFIG_DIR / "safety" / "shared-machine.yaml")]
WATCHDOG_MS = 250
#: After the Arm the host waits for the rig's next Status round (every 100 ms) before its
#: loop starts (docs/rig.md, "What the host checks"): rig time the armed run's record lacks
ARM_WAIT_S = 0.1


def _run_pair(rig_args: list[str], host_args: list[str], kind: str, tmp: Path
              ) -> tuple[subprocess.CompletedProcess, dict, dict, Path, Path]:
    """A rig process and one host run against it: (host process, host JSON, rig JSON,
    host log, rig log)."""
    rlog, hlog = tmp / "rig.npz", tmp / "host.npz"
    with rig_process([*rig_args], log=rlog) as rp:
        proc, out = run_host([*host_argv(kind, rp.paths[0]), *host_args, "--log", str(hlog)])
        rig = rp.stop()
    return proc, out, rig, hlog, rlog


def _wait_for_progress(proc: subprocess.Popen) -> None:
    """Until the host's first progress line (`--progress`): its loop runs, armed."""
    assert proc.stderr is not None
    seen = []
    while "cycles" not in (line := proc.stderr.readline()):
        assert line, f"the host ended before its loop ran: {''.join(seen)}"
        seen.append(line)


def _armed_run_s(hlog: Path) -> float:
    """Rig time from the host's first frame to its last [s] (the wire has no other clock)."""
    h = load_log(hlog)
    used = np.flatnonzero(h["flags"] & records.FLAG_FRAME)
    return float(h["t_s"][used[-1]] - h["t_s"][used[0]]) if used.size else 0.0


def _ran_to_the_end(out: dict, hlog: Path, slots: int) -> None:
    """Every slot of the run accounted for, and frames used to its last cycles (rig time is
    no measure of that: the emulated rig pauses while its process stalls)."""
    assert out["run"]["slots"] == slots
    assert out["timing"]["cycles"] + out["timing"]["skipped_cycles"] == slots
    used = np.flatnonzero(load_log(hlog)["flags"] & records.FLAG_FRAME)
    assert used.size and used[-1] >= 0.95 * out["timing"]["cycles"]


def _clean_link(out: dict, rig: dict) -> None:
    link = out["link"]
    assert link["bad_frames"] == {}, link
    assert link["link_lost_frames"] == 0, link  # every frame the rig sent arrived intact
    assert link["duplicated_frames"] == 0 and link["stale_frames"] == 0
    # the rig refused nothing (the C rig lists every reason, with its count)
    assert not any(rig["link"]["bad_frames"].values())
    if "commands_obeyed" in rig["link"]:  # every command arrived; each obeyed, or stale
        lk = rig["link"]  # (answering a frame the rig's own stall left behind)
        assert lk["commands"] >= out["link"]["frames_out"] - 2
        assert lk["commands_obeyed"] + lk["stale_commands"] == lk["commands"]


# -- the must-shows -------------------------------------------------------------------------


@pytest.mark.parametrize("firmware", [
    "python",
    pytest.param("c", marks=pytest.mark.skipif(shutil.which("gcc") is None,
                                                reason="the C rig needs gcc")),
])
def test_host_and_rig_over_a_pty_at_1_khz_for_10_s(tmp_path, firmware, resting_rig_plant):
    """The Python rig model, and the C state machine a firmware author flashes: 10 s at
    1 kHz, every frame intact, every command obeyed or counted, the rig idle at the end."""
    proc, out, rig, hlog, _ = _run_pair(["--pty", "--firmware", firmware, "--plant",
                                         str(resting_rig_plant)],
                                        ["--duration", "10", *SHARED], "serial", tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert out["timing"]["cycles"] + out["timing"]["skipped_cycles"] == 10_000
    _clean_link(out, rig)
    assert rig["rig"]["watchdog_trips"] == 0 and rig["rig"]["state"] == "idle"
    assert out["rig"]["watchdog_ms"] == WATCHDOG_MS and out["rig"]["watchdog"] == "enforce"
    _ran_to_the_end(out, hlog, 10_000)


def test_host_and_rig_over_slcan_across_processes(tmp_path, resting_rig_plant):
    """python-can's real slcan interface on the rig's emulated adapter for 10 s, at 500 Hz:
    python-can parses slcan byte by byte and the rig process relays every frame through a
    pty, and at 1 kHz a stall of this shared machine once queued the host's commands past
    even the 250 ms watchdog (CI, a fresh clone). What rate slcan sustains is timing:
    tools/bench_link.py measures it."""
    safety = tmp_path / "shared-500hz.yaml"  # the shared machine's, in 2 ms cycles
    safety.write_text("sensor:\n  max_frame_age_s: 0.1\n  timeout_s: 0.2\n")
    proc, out, rig, hlog, _ = _run_pair(
        ["--slcan-pty", "--plant", str(resting_rig_plant), "--rate-hz", "500"],
        ["--duration", "10", "--watchdog-ms", "250", "--safety", str(safety), "--rate-hz",
         "500"], "can", tmp_path)
    assert proc.returncode == 0, proc.stderr
    _clean_link(out, rig)
    assert out["run"]["transport"] == "can" and out["rig"]["protocol"] == "2.0"
    _ran_to_the_end(out, hlog, 5_000)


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
        tmp_path, resting_rig_plant):
    proc, out, rig, hlog, rlog = _run_pair(
        ["--pty", "--plant", str(resting_rig_plant), "--drop", "0.05", "--corrupt", "0.01",
         "--fault-seed", "7"],
        ["--duration", "4", *SHARED], "serial", tmp_path)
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


def test_a_host_killed_mid_run_gets_both_coils_cut_within_the_rigs_watchdog(
        tmp_path, resting_rig_plant):
    rlog = tmp_path / "rig.npz"
    with rig_process(["--pty", "--plant", str(resting_rig_plant)], log=rlog) as rp:
        host = subprocess.Popen([PY, "-m", "maglev_hil", *host_argv("serial", rp.paths[0]),
                                 "--duration", "30", "--progress", *SHARED],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        _wait_for_progress(host)
        host.send_signal(signal.SIGKILL)
        host.wait(10)
        time.sleep(2 * WATCHDOG_MS / 1e3)  # the watchdog's own time, twice over
        out = rp.stop()
        r = rp.record()
    assert out["rig"]["watchdog_trips"] == 1 and out["rig"]["state"] == "faulted"
    trip_ns = round(out["rig"]["watchdog_trip_s"] * 1e9)
    last_cmd_ns = int(r["rx_t_ns"][r["rx_obeyed"] == 1][-1])
    assert 0 < trip_ns - last_cmd_ns <= WATCHDOG_MS * 1_000_000
    t, v, state = r["rig_t_ns"], r["rig_upper_v"], r["rig_state"]
    after = t >= trip_ns
    assert after.sum() > 10 and np.all(v[after] == 0.0)  # the rig's own record
    assert np.all(state[after] == int(RigState.FAULTED))
    assert np.all(r["rig_faults"][after] & int(Fault.WATCHDOG))


def test_a_rig_killed_mid_run_is_seen_and_the_host_exits_4(tmp_path, resting_rig_plant):
    """The port hangs up: the host sees it at its next read, writes the safe command and
    exits 4 with one line."""
    hlog = tmp_path / "host.npz"
    with rig_process(["--pty", "--plant", str(resting_rig_plant), "--kill-at", "3500"]) as rp:
        proc, out = run_host([*host_argv("serial", rp.paths[0]), "--duration", "10",
                              *SHARED, "--log", str(hlog)])
        rp.proc.wait(10)
    assert rp.proc.returncode == -signal.SIGKILL
    assert proc.returncode == exitcodes.TRANSPORT_ERROR, proc.stderr
    lines = error_lines(proc.stderr)
    assert len(lines) == 1 and "hung up" in lines[0], proc.stderr
    assert lines[0].count("serial") == 1 and lines[0].count(rp.paths[0]) == 1  # named once
    assert out["run"]["stopped_by"] == "link"
    # the kill came at frame 3500 after the Arm: 3.5 s of rig time into the armed run (the
    # host's first frame follows the Arm by the phase lock's 16 frames and a few)
    assert 3.38 - ARM_WAIT_S <= _armed_run_s(hlog) < 3.50
    h = load_log(hlog)
    final = np.flatnonzero(h["flags"] & records.FLAG_FINAL)
    assert len(final) == 1 and final[0] == len(h["flags"]) - 1
    assert not h["enable"][final[0]] and h["u_cmd_v"][final[0]] == 0.0  # the safe command


def test_a_silent_rig_is_a_sensor_timeout_within_its_cycles(tmp_path, resting_rig_plant):
    """The rig alive, its link silent for 1 s (a cable cut on the rig's side): a sensor
    timeout after the safety file's 200 ms (200 slots of 1 ms, skipped ones too), exit 3."""
    proc, out, rig, hlog, _ = _run_pair(["--pty", "--plant", str(resting_rig_plant),
                                         "--silent", "1000@3000"],
                                        ["--duration", "10", *SHARED], "serial", tmp_path)
    assert proc.returncode == exitcodes.SAFETY_FAULT, proc.stderr
    fault = out["safety"]["faults"][0]
    assert fault["kind"] == "sensor_timeout", fault
    h = load_log(hlog)
    used = np.flatnonzero(h["flags"] & records.FLAG_FRAME)
    # the last row is the final command; the fault's cycle is the first whose slot is 200
    # or more after the last frame's (a host stall across that moment skips slots, so the
    # fault can come later than 200 slots after it, never earlier, never a cycle late)
    since = h["slot"][-3:-1] - h["slot"][used[-1]]
    assert since[0] < 200 <= since[1], since
    # silent from frame 3000 after the Arm: 3 s of rig time into the armed run
    assert 2.88 - ARM_WAIT_S <= _armed_run_s(hlog) < 3.00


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


def test_a_sensor_out_of_range_at_the_rig_is_the_hosts_fault(tmp_path, resting_rig_plant):
    """The rig sends its reading saturated with the valid bit clear: the host's sensor-range
    fault, 3 s into the armed run (the drill counts from the Arm). (A stuck sensor is the
    supervisor's business, tested on the virtual rig in tests/test_safety.py: over a wire a
    reading frozen at the set point's code under a steady drive is, by design, not a fault,
    so where the rig's `stuck@N` lands would decide this test.)"""
    proc, out, _, hlog, _ = _run_pair(["--pty", "--plant", str(resting_rig_plant),
                                       "--out-of-range", "3000"],
                                      ["--duration", "10", *SHARED], "serial", tmp_path)
    assert proc.returncode == exitcodes.SAFETY_FAULT, proc.stderr
    assert out["safety"]["faults"][0]["kind"] == "sensor_range"
    assert out["diverged"] is True
    h = load_log(hlog)
    used = np.flatnonzero(h["flags"] & records.FLAG_FRAME)
    at = np.flatnonzero(h["fault"])[0]
    assert 2.88 - ARM_WAIT_S <= h["t_s"][at] - h["t_s"][used[0]] <= 3.00


def test_a_latched_rig_fault_refuses_the_run_until_cleared(tmp_path, resting_rig_plant):
    """A rig faulted before any host came (`--inject rig-fault@50`): the host names the
    fault and exits 4 without arming; with --clear-fault it names it, clears it, arms and
    runs (docs/rig.md)."""
    with rig_process(["--pty", "--plant", str(resting_rig_plant), "--inject",
                      "rig-fault@50"]) as rp:
        time.sleep(0.2)  # the rig passes its 50th frame
        refused, _ = run_host([*host_argv("serial", rp.paths[0]), "--duration", "1", *SHARED])
        cleared, out = run_host([*host_argv("serial", rp.paths[0]), "--duration", "1",
                                 "--clear-fault", *SHARED])
        rig = rp.stop()
    assert refused.returncode == exitcodes.TRANSPORT_ERROR, refused.stderr
    [line] = error_lines(refused.stderr)
    assert "the rig is faulted at connect: rig latched a bad stream" in line
    assert "(fault code 0x10); not arming (--clear-fault clears it" in line
    assert cleared.returncode == exitcodes.OK, cleared.stderr
    assert "clearing it (--clear-fault)" in cleared.stderr
    assert out["safety"]["faults"] == [] and out["run"]["stopped_by"] == "completed"
    assert out["timing"]["cycles"] + out["timing"]["skipped_cycles"] == 1000
    assert rig["link"]["controls"]["clear_fault"] == 1 and rig["link"]["controls"]["arm"] == 1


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


def _first_and_second(kind: str, rig_args: list[str], n_paths: int,
                      host_args: tuple[str, ...] = tuple(SHARED),
                      ) -> tuple[subprocess.CompletedProcess, dict, subprocess.CompletedProcess,
                                 dict]:
    """A first host runs; once its loop runs, a second host tries the same rig (on the
    second pty if there are two); once the second has ended, the first is stopped (SIGINT,
    exit 0). The first's run lasts as long as the second takes, not a fixed time: on this
    loaded machine a second host's start-up alone took more than 4 s, and it then found the
    port free and the rig idle."""
    with rig_process(rig_args, n_paths=n_paths) as rp:
        argv = [PY, "-m", "maglev_hil", *host_argv(kind, rp.paths[0]), "--duration", "100",
                *host_args, "--progress", "--json"]
        first = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True)
        _wait_for_progress(first)
        # a second host is another machine; on this one it must not take the first's CPU at
        # real-time priority (its set-up and pre-flight would starve the first's loop and
        # the kernel worker that moves its pty's bytes): --no-rt
        second, _ = run_host([*host_argv(kind, rp.paths[-1]), "--duration", "1", "--no-rt",
                              *host_args], timeout=90)
        assert first.poll() is None, "the first host ended before the second was done"
        first.send_signal(signal.SIGINT)
        out, err = first.communicate(timeout=60)
        rig = rp.stop()
    done = subprocess.CompletedProcess(argv, first.returncode, out, err)
    result = json.loads(out)
    assert result["run"]["stopped_by"] == "SIGINT", err
    return done, rig, second, result


def test_a_second_host_is_refused_arm_on_a_shared_bus_and_the_first_run_goes_on(
        tmp_path, resting_rig_plant):
    """Two hosts on one emulated CAN bus (two slcan adapters): the rig refuses the second one's
    Arm (another session runs), and the second does not Disarm it (it knew the rig was armed
    before its Arm went out, so not even a lost refusal makes it disarm); the first runs on
    without a fault until it is stopped. (The second host sees all of the first one's traffic as
    well, and python-can's slcan parses them byte by byte: without real-time priority it may
    read the refusal later than the protocol's 3 x 20 ms and say "no reply to Arm" instead; the
    rig's own count of Arm requests shows it refused them either way.) At 250 Hz: the rig
    process relays every frame to both adapters, python-can's slcan parses byte by byte, and at
    1 kHz on this shared machine the first host's commands could queue past even the 250 ms
    watchdog; the refusal is the same at any rate. The paper's (15): the tuned configs declare
    their uncertainty at 1 ms, and the pre-arm check refuses them at 4 ms."""
    safety = tmp_path / "shared-250hz.yaml"  # the shared machine's, in 4 ms cycles
    safety.write_text("sensor:\n  max_frame_age_s: 0.1\n  timeout_s: 0.2\n")
    first, rig, second, out = _first_and_second(
        "can", ["--slcan-pty", "--hosts", "2", "--plant", str(resting_rig_plant),
                "--rate-hz", "250"], 2,
        ("--watchdog-ms", "250", "--safety", str(safety), "--rate-hz", "250",
         "--controller", "ft_ppi_experiment"))
    assert first.returncode == 0, first.stderr
    assert second.returncode == exitcodes.TRANSPORT_ERROR, second.stderr
    [line] = error_lines(second.stderr)
    assert ("refuses Arm: REFUSED, the rig is armed by another host" in line
            or line.endswith("no reply to Arm")), line
    assert out["safety"]["faults"] == [] and out["link"]["bad_frames"] == {}
    controls = rig["link"]["controls"]
    assert controls["arm"] >= 2 and controls["disarm"] == 1  # only the first host's Disarm
    assert rig["rig"]["watchdog_trips"] == 0


def test_a_second_host_on_a_serial_port_is_refused_at_open(resting_rig_plant):
    first, rig, second, out = _first_and_second(
        "serial", ["--pty", "--plant", str(resting_rig_plant)], 1)
    assert first.returncode == 0, first.stderr
    lines = error_lines(second.stderr)
    assert second.returncode == exitcodes.TRANSPORT_ERROR and len(lines) == 1
    assert "cannot open" in lines[0] and "lock" in lines[0]
    assert out["safety"]["faults"] == [] and rig["rig"]["watchdog_trips"] == 0


@pytest.mark.parametrize("watchdog_ms", [250, 100])
def test_a_rig_silent_while_the_host_locks_its_phase_is_waited_for_up_to_the_watchdog(
        tmp_path, resting_rig_plant, watchdog_ms):
    """The rig falls silent for 150 ms five frames after the Arm, while the host is still
    taking the frames' phase. Within the 250 ms watchdog the host asked for (a shared
    machine's), the rig is only late: the host arms, runs and exits 0. Past a 100 ms one it
    is a silent rig: one line, exit 4, and the coils safe: the host's Disarm or, when the
    rig's own 100 ms watchdog (as silent as its frames) came first, its WATCHDOG latch."""
    safety = tmp_path / "safety.yaml"
    safety.write_text("sensor:\n  max_frame_age_s: 0.05\n  timeout_s: 0.09\n")
    proc, out, rig, _, _ = _run_pair(
        ["--pty", "--plant", str(resting_rig_plant), "--silent", "150@5"],
        ["--duration", "1", "--watchdog-ms", str(watchdog_ms), "--safety", str(safety)],
        "serial", tmp_path)
    if watchdog_ms == 250:
        assert proc.returncode == exitcodes.OK, proc.stderr
        assert out["safety"]["faults"] == [] and rig["rig"]["state"] == "idle", rig["rig"]
    else:
        assert proc.returncode == exitcodes.TRANSPORT_ERROR, proc.stderr
        [line] = error_lines(proc.stderr)
        assert line.endswith("the rig went silent right after Arm"), line
        assert (rig["rig"]["state"] == "idle"
                or rig["rig"]["fault_names"] == ["watchdog"]), rig["rig"]
