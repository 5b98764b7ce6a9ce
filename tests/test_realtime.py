"""The pre-flight check: the warning on given numbers, the measurement on a fake clock and on
this machine."""

from __future__ import annotations

import math
import os
import time

import pytest

from maglev_hil.loop import DEFAULT_SPIN_NS
from maglev_hil.realtime import preflight_latency, preflight_line, preflight_warning

WATCHDOG_S = 5e-3


class FakeClock:
    """Advances 1 us per read (a spin ends in a few hundred reads); `sleep` advances by the
    time asked, plus `stall_s` on the `stall_at`-th call."""

    def __init__(self, stall_at: int = -1, stall_s: float = 0.0) -> None:
        self.t = 1_000_000_000
        self.sleeps = 0
        self.stall_at, self.stall_ns = stall_at, int(stall_s * 1e9)

    def clock(self) -> int:
        self.t += 1000
        return self.t

    def sleep(self, s: float) -> None:
        self.t += int(s * 1e9)
        if self.sleeps == self.stall_at:
            self.t += self.stall_ns
        self.sleeps += 1


# -- preflight_warning -----------------------------------------------------------------------------

@pytest.mark.parametrize("latency_s", [0.0, 1e-4, 2.4e-3, 2.5e-3])
def test_no_warning_up_to_half_the_watchdog(latency_s):
    assert preflight_warning(latency_s, WATCHDOG_S) is None


def test_warning_line_above_half_the_watchdog():
    line = preflight_warning(3.2e-3, WATCHDOG_S)
    assert line == ("pre-flight: wake-up latency reached 3.20 ms, more than half the rig's "
                    "5 ms watchdog: this machine could not drive a physical rig with that "
                    "watchdog now; see docs/realtime.md")
    assert preflight_line(3.2e-3, WATCHDOG_S, 0.5) == line


def test_preflight_line_says_what_it_saw_and_what_it_cannot_see():
    line = preflight_line(2.1e-4, WATCHDOG_S, 0.5)
    assert line.startswith("pre-flight: worst wake-up 0.21 ms in 0.5 s, within half the rig's "
                           "5 ms watchdog: a physical rig could be driven")
    assert "seldom" in line and "\n" not in line
    assert "\n" not in line


def test_warning_threshold_follows_the_watchdog():
    assert preflight_warning(4e-3, 10e-3) is None
    line = preflight_warning(6e-3, 10e-3)
    assert line is not None and "6.00 ms" in line and "10 ms watchdog" in line
    assert preflight_warning(math.inf, WATCHDOG_S) is not None


@pytest.mark.parametrize(("latency_s", "watchdog_s"),
                         [(math.nan, WATCHDOG_S), (-1e-3, WATCHDOG_S), (1e-3, 0.0),
                          (1e-3, -5e-3), (1e-3, math.nan), (1e-3, math.inf)])
def test_warning_rejects_bad_numbers(latency_s, watchdog_s):
    with pytest.raises(ValueError):
        preflight_warning(latency_s, watchdog_s)


# -- preflight_latency on a fake clock -------------------------------------------------------------

def test_fake_clock_no_stall_is_near_zero():
    fc = FakeClock()
    worst = preflight_latency(0.5, 1e-3, clock=fc.clock, sleep=fc.sleep)
    assert 0.0 <= worst <= 1e-6
    assert fc.sleeps == 500  # one sleep per period: the loop's sleep-then-spin wait


def test_fake_clock_stall_is_the_maximum():
    # a 3 ms oversleep in the 100th wait: the wait returns 3 ms - the spin after its deadline
    fc = FakeClock(stall_at=100, stall_s=3e-3)
    worst = preflight_latency(0.5, 1e-3, clock=fc.clock, sleep=fc.sleep)
    assert worst == pytest.approx(3e-3 - DEFAULT_SPIN_NS * 1e-9, abs=2e-6)
    assert preflight_warning(worst, WATCHDOG_S) is not None


def test_fake_clock_spin_is_the_callers():
    fc = FakeClock(stall_at=10, stall_s=1e-3)
    worst = preflight_latency(0.1, 1e-3, spin_ns=50_000, clock=fc.clock, sleep=fc.sleep)
    assert worst == pytest.approx(1e-3 - 50e-6, abs=2e-6)


@pytest.mark.parametrize("kwargs", [{"duration_s": 0.0}, {"duration_s": -1.0},
                                    {"duration_s": math.nan}, {"duration_s": math.inf},
                                    {"period_s": 0.0}, {"period_s": math.nan},
                                    {"spin_ns": -1}])
def test_latency_rejects_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        preflight_latency(**kwargs)


# -- preflight_latency on this machine -------------------------------------------------------------

def test_measurement_on_this_machine():
    duration_s = 0.2
    t0 = time.monotonic()
    worst = preflight_latency(duration_s)
    elapsed = time.monotonic() - t0
    assert math.isfinite(worst) and 0.0 < worst < 1.0  # seconds; a stall of 1 s is not sane
    assert 0.9 * duration_s <= elapsed <= duration_s + 2.0


# -- the idle exit latency step --------------------------------------------------------------------

_QOS_PROBE = """
import json, os, struct
from maglev_hil.realtime import CPU_DMA_LATENCY, setup_realtime

def now():
    try:
        fd = os.open(CPU_DMA_LATENCY, os.O_RDONLY)
    except OSError:
        return None
    try:
        return struct.unpack("i", os.read(fd, 4))[0]
    finally:
        os.close(fd)

lines = []
before = now()
s = setup_realtime(10, report=lines.append)
held = now()
s.restore()
print(json.dumps({"lines": lines, "before": before, "held": held, "after": now()}))
"""


def test_the_idle_exit_latency_is_held_at_zero_for_the_run_and_released_after():
    """The kernel's own figure (read back from /dev/cpu_dma_latency) is 0 while the set-up
    holds it and what it was once it is restored; where the device is refused, one line
    names it and the set-up goes on."""
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _QOS_PROBE], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    (line,) = [ln for ln in out["lines"] if ln.startswith("rt: cpu_dma_latency: ")]
    assert out["lines"][-1].startswith("rt: gc: done")  # still the last step
    if line == "rt: cpu_dma_latency: done (0 us held for the run: idle CPUs poll)":
        assert out["held"] == 0
        assert out["after"] == out["before"] and out["before"] > 0
    else:
        assert line.startswith("rt: cpu_dma_latency: not permitted (/dev/cpu_dma_latency: ")
        assert os.geteuid() != 0 or not os.path.exists("/dev/cpu_dma_latency")
