"""What a rig's frames may say, judged on the host (docs/rig.md, "What the host checks").

A rig that passes every CRC can still lie: stream at another rate, run its clock fast or not
at all, or report a disc that jumps further in one frame than any disc can move. The wire
transport feeds every frame it unwraps to a `FrameChecks`; a frame that breaks a rule gives
one line (the transport ends the run with it as an implausible link, exit status 4).

The rules and their bounds:

* **Frame period** (`period_error`, at arm: on the frames received while the host waits for
  the Status pages after SetWatchdog, and again after Arm): the median of the rig's
  timestamp step per step of its sequence counter within `PERIOD_TOLERANCE` (10 %) of the
  host's period. Rig time against rig seq, so the host's own jitter does not enter.
* **Clock rate**: over every window of at least `WINDOW_S` (1 s) of host receive time, the
  rig's clock advances between 1/`MAX_RATE` and `MAX_RATE` (2x) times the host's. Host or
  rig stalls move the two apart by the stall's length, so stalls adding up to less than
  0.5 s within one window never trip it (a loaded 2-CPU machine stalls for tens of ms,
  occasionally ~100 ms); a clock 8x fast (ratio 8; at 500 Hz its 16 ms steps alias in the
  14-bit timestamp to -0.384 ms, a negative ratio) or frozen (ratio 0) trips it at the end
  of its first window. Not frame by frame: an emulated rig's tick runs late while its
  process waits for a CPU, and then early (the firmware's POSIX build on a loaded machine
  stepped 2-2.5 ms between consecutive frames at 1 kHz, four in a row; in QEMU 0.31 ms at
  500 Hz), so only a window tells a clock that is wrong from one that was late.
* **Position step**: between two valid in-range readings dt apart by the rig's timestamps,
  at most `max_speed_mps * dt + noise_band_m` (the plant config's envelope speed, and twice
  six sensor noise sigmas plus its quantisation and the wire's 2 um step: a step made of
  two readings' noise). Readings out of range are left to the safety supervisor (its
  sensor-range fault), invalid ones restart the comparison.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from firmware_protocol import POSITION_RESOLUTION_M

#: The rig's frame period may differ from the host's by this fraction.
PERIOD_TOLERANCE = 0.10
#: Host receive time per clock-rate window [s], and the ratio either way it may reach.
WINDOW_S = 1.0
MAX_RATE = 2.0
#: Sensor noise sigmas per reading in the position-step band.
NOISE_SIGMAS = 6.0


def period_error(frames: list[tuple[int, int]], period_s: float) -> str | None:
    """Why the rig's frame period is not the host's (one line naming both), or None;
    `frames`: (unwrapped seq, rig time [us]) of the frames received in order. The period is
    the median over consecutive pairs of rig time per seq step: a gap the host unwrapped
    with its own period (a rig at another rate after a host stall) cannot skew it."""
    steps = sorted((t1 - t0) / (s1 - s0)
                   for (s0, t0), (s1, t1) in itertools.pairwise(frames) if s1 > s0)
    if not steps:
        return None
    rig_s = steps[len(steps) // 2] * 1e-6
    if abs(rig_s - period_s) <= PERIOD_TOLERANCE * period_s:
        return None
    rate = f"{1.0 / rig_s:.0f} Hz" if rig_s > 0 else "a frozen clock"
    return (f"the rig sends a frame every {rig_s * 1e3:.3f} ms ({rate}) by its timestamps, "
            f"this host runs at {1.0 / period_s:.0f} Hz ({period_s * 1e3:g} ms)")


@dataclass(frozen=True)
class Bounds:
    """The position-step limit: the disc's fastest speed and the readings' noise band."""

    max_speed_mps: float = 5.0
    noise_band_m: float = 2.0 * (NOISE_SIGMAS * 4.32e-6 + POSITION_RESOLUTION_M)

    @classmethod
    def of_plant(cls, plant: object) -> Bounds:
        """From a plant config (`envelope.x2_mps`, `sensor.noise_std_m`, `quantization_m`);
        the defaults without one."""
        if plant is None:
            return cls()
        s = plant.sensor  # type: ignore[attr-defined]
        band = 2.0 * (NOISE_SIGMAS * s.noise_std_m + s.quantization_m + POSITION_RESOLUTION_M)
        return cls(plant.envelope.x2_mps, band)  # type: ignore[attr-defined]


class FrameChecks:
    """The clock-rate and position-step rules over a run's frames (module docstring); plain
    ints and floats, no allocation until a rule breaks."""

    def __init__(self, period_s: float, bounds: Bounds, beyond_m: float) -> None:
        self.period_s = period_s
        self.bounds = bounds
        self._beyond = beyond_m  # what an out-of-range reading reads as (left to safety)
        self._window_ns = int(WINDOW_S * 1e9)
        self.reset()

    def reset(self) -> None:
        """Start afresh (a new run, or after arming)."""
        self._rx0 = -1
        self._t0 = 0
        self._x_t = 0
        self._x = 0.0
        self._x_ok = False

    def feed(self, seq: int, t_us: int, x1_m: float, valid: bool, rx_ns: int) -> str | None:
        """One frame (unwrapped seq and rig time, upper reading, its valid bit, host
        receive time); why it is implausible (one line), or None."""
        if self._rx0 < 0:
            self._rx0, self._t0 = rx_ns, t_us
        elif rx_ns - self._rx0 >= self._window_ns:
            host_us = (rx_ns - self._rx0) / 1e3
            ratio = (t_us - self._t0) / host_us
            if not 1.0 / MAX_RATE <= ratio <= MAX_RATE:
                return (f"the rig's clock ran {ratio:.3g}x the host's over "
                        f"{host_us / 1e6:.2f} s ({(t_us - self._t0) / 1e3:.1f} ms of rig time; "
                        f"allowed {1.0 / MAX_RATE:g}x..{MAX_RATE:g}x)")
            self._rx0, self._t0 = rx_ns, t_us
        if not valid or not -self._beyond < x1_m < self._beyond:
            self._x_ok = False
            return None
        if self._x_ok:
            dt_s = (t_us - self._x_t) * 1e-6
            b = self.bounds
            most = b.max_speed_mps * max(dt_s, 0.0) + b.noise_band_m
            step = x1_m - self._x
            if not -most <= step <= most:
                return (f"implausible position step: x1 went from {self._x * 1e3:+.3f} mm to "
                        f"{x1_m * 1e3:+.3f} mm in {dt_s * 1e3:.3f} ms of rig time (at most "
                        f"{most * 1e3:.3f} mm: the envelope's {b.max_speed_mps:g} m/s and a "
                        f"{b.noise_band_m * 1e6:.0f} um noise band)")
        self._x, self._x_t, self._x_ok = x1_m, t_us, True
        return None
