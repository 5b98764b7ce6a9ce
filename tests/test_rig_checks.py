"""The host checks what the rig promised (issue 16): the main job, as the user runs it,
against a rig that lies (tests/fake_rig.py, built on firmware_protocol alone), over a pty
(serial mapping) and over python-can's slcan interface (CAN mapping), each refusal and each
implausible run: the documented exit status, exactly one line naming the values, no
traceback, and the rig left with its coils safe (never armed, or a disabled last command
and a Disarm: IDLE at the end).

Timing: the shared machine's (a 250 ms watchdog, frames up to 100 ms old still used, a
200 ms sensor timeout); slcan runs at 500 Hz, as in tests/test_rig_link_e2e.py."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from fake_rig import OTHER_TAG, FakeRig, Script

from firmware_protocol import OVERVOLTAGE_NONE, RigState
from maglev_hil.transport.plausibility import MAX_RATE

LINKS = ("serial", "slcan")
#: per link: the host's loop rate and the fake rig's frame period (slcan: 500 Hz, the rate
#: python-can's per-byte reads sustain on a loaded machine)
RATE = {"serial": (1000, 1000), "slcan": (500, 2000)}


@pytest.fixture(scope="module")
def safety(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("checks") / "safety.yaml"
    p.write_text("sensor:\n  max_frame_age_s: 0.1\n  timeout_s: 0.2\n")
    return p


def _run(link: str, script: Script, safety: Path, *extra: str, watchdog_ms: int = 250,
         duration: float = 5.0) -> tuple[subprocess.CompletedProcess, FakeRig]:
    rate, period_us = RATE[link]
    script = replace(script, period_us=int(script.period_us * period_us / 1000))
    with FakeRig(link, script) as rig:
        if link == "serial":
            argv = ["--transport", "serial", "--port", rig.path]
        else:
            argv = ["--transport", "can", "--interface", "slcan", "--channel", rig.path,
                    "--bus-kwargs", "sleep_after_open=0"]
        proc = subprocess.run(
            [sys.executable, "-m", "maglev_hil", *argv, "--rate-hz", str(rate),
             "--watchdog-ms", str(watchdog_ms), "--safety", str(safety),
             "--duration", str(duration), *extra],
            capture_output=True, text=True, timeout=120)
    return proc, rig


def _one_line(proc: subprocess.CompletedProcess, status: int) -> str:
    assert proc.returncode == status, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def _never_armed(rig: FakeRig) -> None:
    assert not rig.seen.armed_ever and "ARM" not in rig.seen.controls
    assert rig.state == RigState.IDLE


def _left_safe(rig: FakeRig) -> None:
    """Armed, then disarmed by the host: a Disarm ended the armed session (both coils at 0 V
    at that instant, SPEC §5), not the rig's watchdog, and the rig is IDLE. The host's last
    command (disabled) answers the last frame its loop used; after a host stall it lands
    stale and is rightly not obeyed (SPEC §5, freshness), so the last obeyed command may
    be an enabled one: the Disarm is what makes the coils safe."""
    s = rig.seen
    assert s.disarmed_ms is not None and s.watchdog_trips == 0, s
    assert rig.state == RigState.IDLE, (rig.state, rig.faults)


# -- refusals before Arm: nothing is ever armed ----------------------------------------------


@pytest.mark.parametrize("link", LINKS)
@pytest.mark.parametrize("answer", ["BAD_ARGUMENT", "REFUSED", "UNSUPPORTED"])
def test_a_setwatchdog_not_answered_ok_is_a_refusal(link, answer, safety):
    proc, rig = _run(link, Script(setwatchdog=answer), safety)
    line = _one_line(proc, 4)
    assert f"SetWatchdog(250 ms) with {answer}" in line and "5 ms" in line, line
    _never_armed(rig)


@pytest.mark.parametrize("link", LINKS)
def test_a_setwatchdog_not_answered_at_all_is_a_refusal(link, safety):
    proc, rig = _run(link, Script(setwatchdog="silent"), safety)
    line = _one_line(proc, 4)
    assert "no reply to SetWatchdog(250 ms)" in line, line
    _never_armed(rig)


@pytest.mark.parametrize("link", LINKS)
def test_an_overvoltage_limit_below_the_safety_limit_is_a_refusal(link, safety):
    proc, rig = _run(link, Script(overvoltage_mv=8000), safety)
    line = _one_line(proc, 4)
    assert "overvoltage limit is 8 V" in line and "safety limit 10 V" in line, line
    _never_armed(rig)


@pytest.mark.parametrize("link", LINKS)
@pytest.mark.parametrize("factor", [2.0, 0.5])
def test_a_rig_streaming_at_another_rate_is_refused(link, factor, safety):
    """A rig at half or twice the host's rate (500 Hz / 2 kHz against 1 kHz on serial)."""
    proc, rig = _run(link, Script(period_us=int(1000 * factor)), safety)
    line = _one_line(proc, 4)
    rate, period_us = RATE[link]
    rig_ms = period_us * factor / 1000
    assert f"a frame every {rig_ms:.3f} ms ({1000 / rig_ms:.0f} Hz)" in line, line
    assert f"this host runs at {rate} Hz" in line, line
    _never_armed(rig)


# -- refusals after Arm: disarmed -------------------------------------------------------------


@pytest.mark.parametrize("link", LINKS)
def test_a_third_partys_setwatchdog_before_the_arm_is_caught_after_it(link, safety):
    """Another host's SetWatchdog(250) lands between this host's SetWatchdog(200) and its
    Arm: page 3 after the Arm says 250 ms, the host disarms."""
    proc, rig = _run(link, Script(third_party_watchdog_ms=250), safety, watchdog_ms=200)
    line = _one_line(proc, 4)
    assert "watchdog in force is 250 ms (Status page 3, after Arm), not the 200 ms" in line
    _left_safe(rig)


@pytest.mark.parametrize("link", LINKS)
@pytest.mark.parametrize("reply", ["corrupt", "no-session"])
def test_a_garbled_arm_reply_is_followed_by_disarm(link, reply, safety):
    """The rig arms but its reply fails its CRC (every retry too), or says OK with no
    session: the host cannot tell whether it armed, and disarms at once (docs/rig.md, "A
    failed or garbled Arm reply"). The fake rig's watchdog is off here: what is tested is
    the host's own Disarm (about 60 ms after the Arm, the Arm's retries; on this loaded
    machine occasionally later than the 250 ms watchdog, which would then end the session
    with its coils at 0 V too)."""
    proc, rig = _run(link, Script(arm_reply=reply, watchdog=False), safety)
    line = _one_line(proc, 4)
    assert ("no reply to Arm" if reply == "corrupt" else "bad Arm reply") in line, line
    assert rig.seen.armed_ever and rig.seen.enabled_commands == 0
    _left_safe(rig)


@pytest.mark.parametrize("link", LINKS)
def test_a_lost_arm_reply_is_followed_by_disarm(link, safety):
    """The rig arms, and its reply never comes: the host disarms at once."""
    proc, rig = _run(link, Script(arm_reply="silent", watchdog=False), safety)
    line = _one_line(proc, 4)
    assert line.endswith("no reply to Arm"), line
    assert rig.seen.armed_ever and rig.seen.enabled_commands == 0
    _left_safe(rig)


@pytest.mark.parametrize("link", LINKS)
def test_a_lost_refusal_does_not_disarm_another_hosts_run(link, safety):
    """Another host's session runs (the GetVersion reply says ARMED): this host's Arm is
    refused and the refusal lost. Its Arm cannot have armed the rig, so it sends no Disarm
    (that would end the other host's run) and the session goes on."""
    proc, rig = _run(link, Script(armed_by_another=True, arm_reply="silent", watchdog=False),
                     safety)
    line = _one_line(proc, 4)
    assert line.endswith("no reply to Arm"), line
    assert "ARM" in rig.seen.controls and "DISARM" not in rig.seen.controls, rig.seen
    assert rig.state == RigState.ARMED and rig.owner == OTHER_TAG


# -- implausible runs: they end as a lost link, the coils commanded safe ---------------------


@pytest.mark.parametrize("link", LINKS)
@pytest.mark.parametrize("scale", [8.0, 0.0])
def test_rig_timestamps_fast_or_frozen_end_the_run(link, scale, safety):
    proc, rig = _run(link, Script(ts_scale=scale), safety)
    line = _one_line(proc, 4)
    assert "the rig's clock ran" in line and "the host's over" in line, line
    ratio = float(line.split("the rig's clock ran ")[1].split("x")[0])
    # outside the rule's band: frozen read 0.2x (what the unwrapping makes of a timestamp
    # that never moves, measured), 8x fast reads 8 at 1 kHz and a negative
    # ratio at 500 Hz (its 16 ms steps alias in the 14-bit timestamp to -0.384 ms)
    assert not 1.0 / MAX_RATE <= ratio <= MAX_RATE, line
    _left_safe(rig)


@pytest.mark.parametrize("link", LINKS)
def test_a_reading_alternating_by_almost_20_mm_ends_the_run(link, safety):
    proc, rig = _run(link, Script(alternate_mm=9.9), safety)
    line = _one_line(proc, 4)
    assert "implausible position step" in line and "9.900 mm" in line, line
    _left_safe(rig)


@pytest.mark.parametrize("link", LINKS)
def test_a_boot_epoch_change_ends_the_run_as_a_lost_link(link, safety):
    proc, rig = _run(link, Script(reboot=True), safety)
    line = _one_line(proc, 4)
    assert "the rig restarted (boot epoch 7 -> 8" in line, line
    # the restarted rig is IDLE (coils at 0 V) and its session is gone: the host sends no
    # Disarm (a session opened since would be another host's)
    assert rig.state == RigState.IDLE and "DISARM" not in rig.seen.controls, rig.seen


# -- no limit: a warning, and the run goes on ------------------------------------------------


@pytest.mark.parametrize("link", LINKS)
def test_a_rig_without_an_overvoltage_limit_is_a_warning(link, safety):
    proc, rig = _run(link, Script(overvoltage_mv=OVERVOLTAGE_NONE), safety, duration=1.0)
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if "no overvoltage limit" in ln]
    assert len(warned) == 1 and warned[0].startswith("maglev-hil: warning: "), proc.stderr
    assert "error:" not in proc.stderr
    assert rig.seen.enabled_commands > 0
    _left_safe(rig)
