"""The safety supervisor: the last line between the controller and the coils.

It sits between controller and transport and checks, every cycle:

* the sensor frame: a fault the rig reports (its FAULTED bit), a rig that reports not ARMED
  while the run is active (in a dry run, INACTIVE, not armed is normal), NaN, the rig's
  sensor-valid bit, the sensor's range, a stuck sensor (below), the frame's age (a frame older
  than max_frame_age_s by the host clock is not used: a host stall is not a sensor fault by
  itself). The age check is for real time only: in free-run the plant's clock, not the
  host's, is what counts, so the loop turns it off (`check_frame_age = False`) and a host
  pause can never change what the run computes;
* the sensor timeout: `timeout_s` of loop time without a usable frame (missing or stale),
  counted in the loop's slots (skipped ones too), so a host that skips slots notices
  silence no later than the rig's watchdog does: in real time slots are host time, in
  free-run plant time;
* the position envelope |x1| <= x1_max_m on the measured position;
* the controller's output: NaN, or outside [min_v, max_v]. The controller already saturates
  to its own bounds with anti-windup, so an output beyond the safety bounds means the
  controller is broken or misconfigured: that is a fault, not something to clamp quietly;
* the slew rate |du/dt| <= slew_v_per_s: this one *limits* (clamps) and counts. The controller
  is not told: its integrator keeps its own anti-windup, and the estimator is fed the voltage
  actually applied, so the model stays right. The default limit (20 V/ms) never binds for the
  paper's controllers; a tighter one is a guard against a runaway, not part of the control law.

Stuck sensor: a disc that the coil pushes must move; a disc at rest under a steady command need
not. So a reading that does not change is a fault only while the drive changes. A window opens
whenever the reading leaves `stuck_tolerance_m` of the window's reference (the reading that
opened it); the commanded voltages of the window (as `limit` returns them, smoothed by a
(1, 2, 1)/4 filter that cancels chatter at half the loop rate) are averaged over consecutive
blocks of `stuck_s / 2` (rig time). When a block's mean differs from the window's first
block's by more than `stuck_drive_v`, the sensor is stuck: so at the earliest `stuck_s` after
the reading last moved. A quantised, noise-free sensor at rest repeats its reading for ever
under a steady command and never trips; a dry run never drives, so it never trips either.
`stuck_s = 0` turns the check off.

A fault is latched (state FAULT) and from then on every command is the safe value, 0 V on both
coils with enable = False, starting on the very cycle the fault was detected. The loop stops
the run after that cycle; the fault's `message` is the one line the CLI prints.
States: INACTIVE (dry run: sensors are read and checked, the coils never driven), ACTIVE, FAULT.

`check_safety_fits` checks a safety config against what lies below it (the plant, the wire,
the rig's watchdog) before a run.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_protocol import (
    POSITION_RANGE_M,
    VOLTAGE_RESOLUTION_V,
    WATCHDOG_DEFAULT_MS,
    CoilCommand,
)
from maglev_hil import rig_faults
from maglev_hil.config import (
    CONFIG_DIR,
    ConfigError,
    PlantConfig,
    Schema,
    _validate,
    in_range,
    read_yaml,
)
from maglev_hil.link.status import STATUS_ARMED
from maglev_hil.transport.base import SensorSample

SAFE_V = 0.0  # the safe command on both coils (with enable = False)

#: The coil voltages the wire can carry: CoilCommand's int16 field of VOLTAGE_RESOLUTION_V
#: counts (firmware_protocol/SPEC.md), -32.768 V .. +32.767 V.
WIRE_MIN_V = CoilCommand.RANGES["upper_mv"][0] * VOLTAGE_RESOLUTION_V
WIRE_MAX_V = CoilCommand.RANGES["upper_mv"][1] * VOLTAGE_RESOLUTION_V

#: The rig's watchdog when it reports none (SPEC.md section 5).
RIG_WATCHDOG_DEFAULT_S = WATCHDOG_DEFAULT_MS * 1e-3

#: Rig timestamps have 1 us resolution: a stuck block of stuck_s / 2 ends this much early, so
#: that rounding of the timestamps cannot lengthen it by a frame.
_T_SLACK_S = 1e-6


class FaultKind(enum.IntEnum):
    """Latched faults; the value is logged per cycle, the name goes into the JSON summary."""

    NONE = 0
    RIG_FAULT = 1
    SENSOR_NAN = 2
    SENSOR_INVALID = 3
    SENSOR_RANGE = 4
    SENSOR_STUCK = 5
    SENSOR_TIMEOUT = 6  # no usable frame (missing or stale) for timeout_s
    ENVELOPE = 7
    CONTROLLER_NAN = 8
    CONTROLLER_BOUNDS = 9
    LOOP_ERROR = 10
    RIG_DISARMED = 11  # the rig reports not armed while the run is active

    @property
    def key(self) -> str:
        return self.name.lower()

    @property
    def left_safe_region(self) -> bool:
        """Whether this fault means the state may have left where it may be (the position
        envelope, the sensor's range): the run summary's "diverged"."""
        return self in (FaultKind.ENVELOPE, FaultKind.SENSOR_RANGE)


class State(enum.Enum):
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"


@dataclass(frozen=True)
class SafetyConfig:
    """The supervisor's limits; configs/safety/default.yaml documents each (same defaults)."""

    min_v: float = -10.0
    max_v: float = 10.0
    slew_v_per_s: float = 20000.0
    x1_max_m: float = 0.01
    sensor_range_m: float = 0.025
    stuck_s: float = 0.05
    stuck_tolerance_m: float = 0.5e-6
    stuck_drive_v: float = 5.0e-5
    max_frame_age_s: float = 0.003
    timeout_s: float = 0.004
    source: str = "<defaults>"


#: Each limit's physically meaningful range (`config.in_range`; the message states it): a
#: limit outside it is a typo or turns its check off (stuck_tolerance_m 1e300), never a plan.
#: check_safety_fits then fits them to the plant, the wire and the rig's watchdog.
SAFETY_SCHEMA: Schema = {
    "voltage": {
        "min_v": (float, in_range(-1000.0, 1000.0, "V"), -10.0),
        "max_v": (float, in_range(-1000.0, 1000.0, "V"), 10.0),
        "slew_v_per_s": (float, in_range(1.0, 1e9, "V/s"), 20000.0),
    },
    "position": {"x1_max_m": (float, in_range(0.0, 1.0, "m", open_lo=True), 0.01)},
    "sensor": {
        "range_m": (float, in_range(0.0, 1.0, "m", open_lo=True), 0.025),
        "stuck_s": (float, in_range(0.0, 10.0, "s"), 0.05),
        "stuck_tolerance_m": (float, in_range(0.0, 1e-3, "m"), 0.5e-6),
        "stuck_drive_v": (float, in_range(1e-9, 100.0, "V"), 5.0e-5),
        "max_frame_age_s": (float, in_range(1e-5, 10.0, "s"), 0.003),
        "timeout_s": (float, in_range(1e-5, 1000.0, "s"), 0.004),
    },
}

DEFAULT_SAFETY = CONFIG_DIR / "safety" / "default.yaml"


def load_safety(path: str | Path) -> SafetyConfig:
    """The safety limits of a YAML file (ConfigError: one line naming file and key)."""
    where = str(path)
    raw = read_yaml(path)
    if isinstance(raw, dict) and "timeout_frames" in (raw.get("sensor") or {}):
        raise ConfigError(f"{where}: sensor.timeout_frames: replaced by sensor.timeout_s, a "
                          "time in seconds (the old 4 cycles at 1 kHz: timeout_s: 0.004)")
    d = _validate(raw, SAFETY_SCHEMA, where)
    v, s = d["voltage"], d["sensor"]
    if not v["min_v"] <= SAFE_V <= v["max_v"] or not v["min_v"] < v["max_v"]:
        raise ConfigError(f"{where}: voltage.max_v: need min_v < max_v and the safe value "
                          f"{SAFE_V} V inside, got [{v['min_v']}, {v['max_v']}]")
    if s["range_m"] < d["position"]["x1_max_m"]:
        raise ConfigError(f"{where}: position.x1_max_m: must be <= sensor.range_m")
    return SafetyConfig(v["min_v"], v["max_v"], v["slew_v_per_s"], d["position"]["x1_max_m"],
                        s["range_m"], s["stuck_s"], s["stuck_tolerance_m"], s["stuck_drive_v"],
                        s["max_frame_age_s"], s["timeout_s"], where)


def check_safety_fits(sc: SafetyConfig, plant: PlantConfig, period_s: float,
                      rig_watchdog_s: float = RIG_WATCHDOG_DEFAULT_S) -> None:
    """Refuse safety limits wider than what lies below them (ConfigError, one line naming
    the safety file and key): [min_v, max_v] inside the plant's input bounds and the wire's
    voltage range, x1_max_m inside the plant's envelope, and the host's sensor timeout
    (timeout_s, rounded up to whole periods of period_s) no longer than the rig's watchdog,
    so the host notices silence no later than the rig does; and sensor.range_m inside the
    positions the wire carries as valid readings (firmware_protocol.POSITION_RANGE_M).
    """
    where, p, pfile = sc.source, plant.params, plant.source
    if sc.min_v < p.u_min:
        raise ConfigError(f"{where}: voltage.min_v: {sc.min_v:g} V is below the plant's "
                          f"input.u_min {p.u_min:g} V ({pfile})")
    if sc.max_v > p.u_max:
        raise ConfigError(f"{where}: voltage.max_v: {sc.max_v:g} V is above the plant's "
                          f"input.u_max {p.u_max:g} V ({pfile})")
    if not WIRE_MIN_V <= sc.min_v <= sc.max_v <= WIRE_MAX_V:
        key = "voltage.min_v" if sc.min_v < WIRE_MIN_V else "voltage.max_v"
        raise ConfigError(f"{where}: {key}: [{sc.min_v:g}, {sc.max_v:g}] V is beyond what "
                          f"the wire carries, [{WIRE_MIN_V:g}, {WIRE_MAX_V:g}] V")
    lo, hi = POSITION_RANGE_M
    if sc.sensor_range_m > min(-lo, hi):
        raise ConfigError(f"{where}: sensor.range_m: {sc.sensor_range_m:g} m is wider than the "
                          f"wire's valid readings [{lo:g}, {hi:g}] m")
    if sc.x1_max_m > plant.envelope.x1_m:
        raise ConfigError(f"{where}: position.x1_max_m: {sc.x1_max_m:g} m is wider than the "
                          f"plant's envelope.x1_m {plant.envelope.x1_m:g} m ({pfile})")
    timeout_s = timeout_slots(sc.timeout_s, period_s) * period_s
    if timeout_s > rig_watchdog_s * (1.0 + 1e-9):
        limit = ("the loop period itself is longer than the watchdog"
                 if period_s > rig_watchdog_s * (1.0 + 1e-9) else
                 f"at most {rig_watchdog_s:g}")
        raise ConfigError(f"{where}: sensor.timeout_s: {sc.timeout_s:g} s ({timeout_s * 1e3:g} "
                          f"ms in periods of {period_s * 1e3:g} ms) exceeds the rig's watchdog "
                          f"of {rig_watchdog_s * 1e3:g} ms ({limit})")


#: The hold input u* with as much again for control: what the safety limits and the
#: controller's output clamp must admit (`check_controller_fits`).
HOLD_MARGIN = 1.0


def check_controller_fits(sc: SafetyConfig, cc: Any, plant: PlantConfig) -> None:
    """Refuse a controller the safety limits would fault on its own output (ConfigError,
    one line): the controller's output clamp (its config's output.u_min / u_max, else the plant's
    input bounds) must lie within [min_v, max_v], since an output beyond them is a fault,
    not a clamp; and the clamp must admit the plant's hold input u* times (1 + HOLD_MARGIN),
    with the sign of u*, so the controller can hold the disc at the set point and still
    correct (e.g. `max_v: 0.1` with the default controller, whose clamp is the plant's
    +-10 V, is refused here instead of faulting at cycle 0)."""
    from maglev_hil.plant import hold_input

    p, where = plant.params, sc.source
    lo = p.u_min if cc.u_min is None else cc.u_min
    hi = p.u_max if cc.u_max is None else cc.u_max
    for key, bound, ckey, outside in (("voltage.min_v", sc.min_v, "u_min", lo < sc.min_v),
                                      ("voltage.max_v", sc.max_v, "u_max", hi > sc.max_v)):
        if outside:
            clamp = (f"output.{ckey} in {cc.source}" if getattr(cc, ckey) is not None
                     else f"the plant's input bounds, {plant.source}")
            raise ConfigError(f"{where}: {key}: {bound:g} V is inside the controller's output "
                              f"clamp [{lo:g}, {hi:g}] V ({clamp}): an output the controller "
                              "may give would be a safety fault; widen the limit or narrow "
                              "the controller's output.u_min / u_max")
    need = hold_input(p) * (1.0 + HOLD_MARGIN)
    if not lo <= need <= hi:
        raise ConfigError(f"{cc.source}: output.u_{'max' if need > 0 else 'min'}: the output clamp "
                          f"[{lo:g}, {hi:g}] V does not admit {need:.4g} V, the plant's hold "
                          f"input u* = {hold_input(p):.4g} V ({plant.source}) with "
                          f"{HOLD_MARGIN:.0%} margin: the disc cannot be held")


def timeout_slots(timeout_s: float, period_s: float) -> int:
    """The sensor timeout in whole loop periods (rounded up, at least one)."""
    return max(1, math.ceil(timeout_s / period_s - 1e-9))


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    cycle: int
    t_s: float
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind.key, "cycle": self.cycle, "t_s": self.t_s,
                "message": self.message}

    def line(self) -> str:
        """The one line the CLI prints."""
        return f"safety fault at cycle {self.cycle} (t = {self.t_s:.3f} s): {self.message}"


class Supervisor:
    """Limits and validation of one run; plain floats, no allocation until a fault.

    rig_watchdog_s: the rig's watchdog; `last_command_ns` and `command_gap_ns` (set by the
    loop after each write: when, host monotonic time, and the interval since the write before
    it): a watchdog fault's line says how long the host was silent.
    """

    def __init__(self, cfg: SafetyConfig,
                 rig_watchdog_s: float = RIG_WATCHDOG_DEFAULT_S,
                 period_s: float = 1e-3) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self._timeout_slots = timeout_slots(cfg.timeout_s, period_s)
        self._ok_slot = -1  # the slot of the last usable frame
        self.rig_watchdog_s = rig_watchdog_s
        self.last_command_ns = 0
        self.command_gap_ns = 0
        self.state = State.INACTIVE
        self.fault: Fault | None = None
        self.u_prev = SAFE_V  # the last command `limit` returned
        self.slew_limited = 0  # cycles the slew limit clamped the command
        self.stale_frames = 0  # frames too old to use (counted toward the timeout)
        self._missed = 0
        self._age_ns = int(cfg.max_frame_age_s * 1e9)
        self._check_age = True
        # stuck check (module docstring): the window's reference reading and start, and the
        # block being summed (4x the (1, 2, 1)/4-smoothed commands, their count, its start)
        self._stuck_on = cfg.stuck_s > 0.0
        self._block_s = cfg.stuck_s / 2.0 - _T_SLACK_S
        self._u_prev2 = SAFE_V  # the command before u_prev
        self._ref_y = math.nan
        self._ref_t = 0.0
        self._first_mean = math.nan  # the mean drive of the window's first block
        self._block_t = 0.0
        self._block_sum = 0.0
        self._block_n = 0

    @property
    def check_frame_age(self) -> bool:
        """Whether frames older than max_frame_age_s (host clock) are refused; off in
        free-run, where host time means nothing to the plant."""
        return self._check_age

    @check_frame_age.setter
    def check_frame_age(self, on: bool) -> None:
        self._check_age = bool(on)

    # -- state ---------------------------------------------------------------------------------
    @property
    def faulted(self) -> bool:
        return self.state is State.FAULT

    @property
    def active(self) -> bool:
        return self.state is State.ACTIVE

    def activate(self) -> None:
        """Allow commands (after arming); refused once a fault is latched."""
        if self.state is State.INACTIVE:
            self.state = State.ACTIVE

    def trip(self, kind: FaultKind, cycle: int, t_s: float, message: str) -> None:
        """Latch a fault (the first one wins) and drop the command to the safe value."""
        if self.fault is None:
            self.fault = Fault(kind, cycle, t_s, message)
        self.state = State.FAULT
        self.u_prev = SAFE_V

    # -- checks --------------------------------------------------------------------------------
    def check_frame(self, frame: SensorSample, now_ns: int, cycle: int, t_s: float,
                    slot: int | None = None) -> bool:
        """Validate a new frame; False (and a latched fault) if it must not be used.
        `slot`: the loop's slot of this cycle (skipped slots count; default: the cycle)."""
        c = self.cfg
        y = frame.x1_m
        if frame.faulted:
            # the silence: since the last command, or the one that ended with it
            last = self.last_command_ns
            silence_ns = max(now_ns - last, self.command_gap_ns)
            self.trip(FaultKind.RIG_FAULT, cycle, t_s, rig_faults.describe(
                frame.fault_code, silence_s=silence_ns * 1e-9 if last else None,
                watchdog_s=self.rig_watchdog_s))
        elif self.state is State.ACTIVE and not frame.status & STATUS_ARMED:
            self.trip(FaultKind.RIG_DISARMED, cycle, t_s,
                      f"rig reports not armed (status 0x{frame.status:02x}) during an armed run")
        elif y != y:
            self.trip(FaultKind.SENSOR_NAN, cycle, t_s, "sensor reading is NaN")
        elif not frame.sensor_valid:
            self.trip(FaultKind.SENSOR_INVALID, cycle, t_s, "rig flags the sensor invalid")
        elif not -c.sensor_range_m <= y <= c.sensor_range_m:
            self.trip(FaultKind.SENSOR_RANGE, cycle, t_s,
                      f"sensor reading {y:.6g} m outside its range +-{c.sensor_range_m:g} m")
        elif self._check_age and now_ns - frame.rx_ns > self._age_ns:
            # too old to act on (the host stalled after receiving it): not used, and it
            # counts toward the sensor timeout like a missing frame; one stall is not a fault
            self.stale_frames += 1
            self.no_frame(cycle, t_s, slot)
            return False
        elif not -c.x1_max_m <= y <= c.x1_max_m:
            self.trip(FaultKind.ENVELOPE, cycle, t_s,
                      f"position x1 = {y * 1e3:.3f} mm outside the envelope "
                      f"+-{c.x1_max_m * 1e3:g} mm")
        elif self._stuck_on:
            d = y - self._ref_y
            if not -c.stuck_tolerance_m <= d <= c.stuck_tolerance_m:  # moved: a new window
                self._ref_y = y
                self._ref_t = self._block_t = t_s
                self._first_mean = math.nan
                self._block_sum = 0.0
                self._block_n = 0
            elif t_s - self._block_t >= self._block_s and self._block_n:
                self._end_block(cycle, t_s)
        if self.state is State.FAULT:
            return False
        self._missed = 0
        self._ok_slot = cycle if slot is None else slot
        return True

    def _end_block(self, cycle: int, t_s: float) -> None:
        """The stuck check's block of commands ends (module docstring): compare its mean with
        the window's first block's, and start the next block."""
        mean = self._block_sum / (4 * self._block_n)
        first = self._first_mean
        if first != first:
            self._first_mean = mean
        elif not -self.cfg.stuck_drive_v <= mean - first <= self.cfg.stuck_drive_v:
            self.trip(FaultKind.SENSOR_STUCK, cycle, t_s,
                      f"sensor stuck at {self._ref_y:.6g} m for {t_s - self._ref_t:.3f} s "
                      f"while the mean drive moved {(mean - first) * 1e3:+.3f} mV")
        self._block_t = t_s
        self._block_sum = 0.0
        self._block_n = 0

    def no_frame(self, cycle: int, t_s: float, slot: int | None = None) -> bool:
        """A cycle without a usable frame; False once timeout_s of slots (skipped ones
        too; `slot` default: the cycle) passed since the last usable frame's."""
        self._missed += 1
        n = (cycle if slot is None else slot) - self._ok_slot
        if n >= self._timeout_slots:
            self.trip(FaultKind.SENSOR_TIMEOUT, cycle, t_s,
                      f"sensor timeout: no fresh frame for {n * self.period_s * 1e3:g} ms "
                      f"({n} periods, {self._missed} cycles run)")
        return self.state is not State.FAULT

    def limit(self, u: float, dt_s: float, cycle: int, t_s: float) -> float:
        """The voltage to command for the controller's output u (the safe value on a fault
        or outside ACTIVE); clamps the slew rate over dt_s."""
        if self.state is not State.ACTIVE:
            self.u_prev = self._u_prev2 = SAFE_V
            return SAFE_V
        c = self.cfg
        if u != u:
            self.trip(FaultKind.CONTROLLER_NAN, cycle, t_s, "controller output is NaN")
            return SAFE_V
        if not c.min_v <= u <= c.max_v:
            self.trip(FaultKind.CONTROLLER_BOUNDS, cycle, t_s,
                      f"controller output {u:.6g} V outside [{c.min_v:g}, {c.max_v:g}] V")
            return SAFE_V
        step = c.slew_v_per_s * dt_s
        prev = self.u_prev
        if u > prev + step:
            u = prev + step
            self.slew_limited += 1
        elif u < prev - step:
            u = prev - step
            self.slew_limited += 1
        self._block_sum += u + 2.0 * prev + self._u_prev2  # the stuck check's drive, x4
        self._block_n += 1
        self._u_prev2 = prev
        self.u_prev = u
        return u
