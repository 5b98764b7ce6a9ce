"""The rig model: the plant on its support, the coil driver, the sensor, the firmware's state
machine and the fault injections, with no link and no host clock in it.

Time is the rig's clock in integer nanoseconds (`t_ns`), passed in by the caller; the model
never reads a clock and never runs backwards. Both the in-process virtual transport and a
rig process behind a real link drive it through the same calls: `sample` once per frame,
`command` for every valid CoilCommand, the Control opcodes (`arm`, `disarm`, `estop`,
`clear_fault`, `set_watchdog`, `get_version`, or `control`), `truth` for the true state.

Cycles: the rig runs one cycle per `period_s` (SPEC: a SensorFrame every 1 ms). Each
`sample(t)` is a cycle and sets the next one at t + period. When a call comes more than half
a period after the next cycle was due (the host stalled), the cycles due before it are run
first, as the firmware would have: plant advanced to each, the state machine ticked
(missed-command count), a record row written, no frame.

Coils: driven only while ARMED, from the newest valid command with enable set, clamped to
the driver's bounds (the plant's u_min/u_max); a NaN voltage drives 0 V. The model has no
lower coil: lower_v is accepted and not modelled. Every way out of ARMED (Disarm, Estop, a
latched fault, the watchdog) puts 0 V on the coil at that instant; the watchdog's instant is
exact: the plant runs under the held voltage up to last command + timeout and at 0 V after,
whenever the model next learns the time.

Plant: `plant.advance` (RK4) from the initial state x0 (a rig file with a coil lag or a
constant force, `config.load_rig_plant`: `plant.advance_rig`); the disc rests on a support at
min(x0[0], 0) and cannot go below it. Real-time intervals use sub-steps of at most
`SUBSTEP_S`; `step` advances exactly one period with the sampled-data simulator's sub-steps,
so a rig stepped by `step` and sampled after each step reproduces `maglev-hil simulate`
sample for sample (same sensor seed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from firmware_protocol import WATCHDOG_DEFAULT_MS, Opcode, Result, RigState
from maglev_hil.config import PlantConfig
from maglev_hil.link.status import STATE_BITS as _STATE_BITS
from maglev_hil.link.status import STATUS_UPPER_VALID as _VALID
from maglev_hil.plant import DEFAULT_SUBSTEPS, advance, advance_rig
from maglev_hil.rig.injections import KINDS, KNOCK_X1_M, RIG_FAULT_BITS, RIG_KINDS
from maglev_hil.rig.record import DEFAULT_CAPACITY, ROW_SIZE, RigRecord, pack_row
from maglev_hil.rig.state import LOCAL_TAG, NEVER, RigStateMachine
from maglev_hil.rig_faults import fault_names
from maglev_hil.sensor import SimulatedSensor

#: RK4 sub-step length for real-time intervals: four per millisecond, as the simulator uses.
SUBSTEP_S = 0.25e-3

_ARMED = RigState.ARMED
_NAN = math.nan


def _mv(v: float) -> int:
    """Volts to the wire's 1 mV counts for the overvoltage check (NaN: 0, the driver's 0 V)."""
    if v != v:
        return 0
    return max(-0x8000, min(0x7FFF, round(v * 1000.0))) if -1e6 < v < 1e6 else (
        0x7FFF if v > 0 else -0x8000)


class RigFrame:
    """The rig's sensor frame: seq (frame counter, unbounded), t_us (rig clock at the sample,
    unbounded), x1_m (the position reading), status (SensorStatus bits: armed, faulted,
    upper sensor valid), fault_code (latched Fault bits).

    One object per rig, rewritten by every `sample`: copy what must outlive the next one.
    """

    __slots__ = ("seq", "t_us", "x1_m", "status", "fault_code")

    def __init__(self) -> None:
        self.seq = -1
        self.t_us = 0
        self.x1_m = _NAN
        self.status = 0
        self.fault_code = 0

    def __repr__(self) -> str:
        return (f"RigFrame(seq={self.seq}, t_us={self.t_us}, x1_m={self.x1_m!r}, "
                f"status=0x{self.status:x}, fault_code=0x{self.fault_code:02x})")


class Rig:
    """One rig: plant, support, driver, sensor, state machine, injections, record.

    inject: {kind: frame} (`injections.parse_injections`); host-side kinds are ignored.
    capacity: record rows held (a ring: the newest rows, never grown; `record.RigRecord`).
    overvoltage_v: the firmware's limit (an enabled command beyond it latches OVERVOLTAGE;
    None: no check, the driver clamps); boot_epoch: this boot's epoch (SPEC §5);
    watchdog_acts_from: the frame from which the watchdog acts (cuts the coils and
    latches WATCHDOG); before it, it observes: host stalls are counted and the output held
    (`RigStateMachine`). 0: it always acts (the firmware); NEVER: it only observes.
    """

    def __init__(self, plant: PlantConfig, *, period_s: float = 1e-3, seed: int | None = 0,
                 noise_std_m: float | None = None, inject: Mapping[str, int] | None = None,
                 watchdog_ms: int = WATCHDOG_DEFAULT_MS,
                 capacity: int = DEFAULT_CAPACITY, overvoltage_v: float | None = None,
                 boot_epoch: int = 0, watchdog_acts_from: int = 0) -> None:
        period_ns = round(period_s * 1e9)
        if not (period_s > 0.0 and period_ns >= 1):
            raise ValueError(f"period_s must be >= 1 ns, got {period_s}")
        inject = dict(inject or {})
        for kind in inject:
            if kind not in KINDS:
                raise ValueError(f"unknown injection kind {kind!r}")
        self.plant = plant
        self.params = p = plant.params
        self.period_s = period_s
        self.period_ns = period_ns
        self.sensor = SimulatedSensor(plant.sensor, seed, noise_std_m)
        self.floor_x1_m = min(plant.x0[0], 0.0)
        self.u_min, self.u_max = p.u_min, p.u_max
        self.x1, self.x2 = plant.x0
        # a rig that is not the model (`config.load_rig_plant`): coil lag and a constant force
        self._exact = plant.is_model
        self.ue = 0.0  # the effective input behind the coil's lag [V]
        self._rig_k = {"inv_ma": 1.0 / (p.m_kg * p.a), "gap0": p.gap0_m,
                       "sign": 1.0 if p.gap_sign == "paper" else -1.0, "mu": p.mu,
                       "g0": p.g0_mps2, "accel": plant.force_n / p.m_kg,
                       "tau": plant.coil_tau_s}
        self.t_ns = 0  # the plant state's time
        self.u = 0.0  # the voltage the driver applies on the upper coil now
        self._limit_mv = None if overvoltage_v is None else _mv(overvoltage_v)
        self.sm = RigStateMachine(watchdog_ms, boot_epoch=boot_epoch,
                                  overvoltage_mv=self._limit_mv,
                                  watchdog_acts=watchdog_acts_from <= 0)
        self._tick, self._frame, self._measure = self.sm.tick, self.sm.frame, self.sensor.measure
        self.record = RigRecord(capacity)
        self.frame = RigFrame()
        self.frames = 0  # frames sampled so far: the next frame's seq
        self.inject = {k: v for k, v in inject.items() if k in RIG_KINDS}
        self._acts_at = watchdog_acts_from if 0 < watchdog_acts_from < NEVER else -1
        self._any_injection = bool(self.inject) or self._acts_at >= 0
        at = self.inject.get
        self._nan_at = at("sensor-nan", NEVER)
        self._stuck_at = at("stuck", NEVER)
        self._silence_at = at("silence", NEVER)
        self._fault_at = at("rig-fault", -1)
        self._knock_at = at("knock", -1)
        self._disarm_at = at("rig-disarm", -1)
        self._stuck_y = _NAN
        self._sensor_valid = True
        self._half_ns = period_ns // 2
        # the next cycle is due at _late_ns - half; a call after _late_ns runs it first
        self._late_ns = self._half_ns
        self._late_after_ns = period_ns + self._half_ns
        self._pending_ns = NEVER  # a voltage change after the plant's time: when, and to what
        self._pending_u = 0.0

    # -- the plant -------------------------------------------------------------------------
    def _plant_to(self, t_ns: int) -> None:
        """Advance the plant to t_ns under the voltage in force (real-time sub-steps)."""
        if t_ns <= self.t_ns:
            return
        dt_s = (t_ns - self.t_ns) / 1e9
        n = max(1, math.ceil(dt_s / SUBSTEP_S - 1e-9))
        if self._exact:
            x1, x2 = advance(self.x1, self.x2, self.u, dt_s, self.params, n)
        else:
            x1, x2, self.ue = advance_rig(self.x1, self.x2, self.ue, self.u, dt_s,
                                          substeps=n, **self._rig_k)
        if x1 < self.floor_x1_m:  # resting on the support
            x1, x2 = self.floor_x1_m, max(x2, 0.0)
        self.x1, self.x2 = x1, x2
        self.t_ns = t_ns

    def _integrate_to(self, t_ns: int) -> None:
        """The plant to t_ns, switching the voltage at a pending change and at the
        watchdog's instant on the way."""
        if self._pending_ns <= t_ns:
            self._plant_to(self._pending_ns)
            self.u = self._pending_u
            self._pending_ns = NEVER
        d = self.sm.deadline_ns
        if d <= t_ns:
            self._plant_to(d)
            self.sm.poll(d)
            if self.sm.state is not _ARMED:  # (a watchdog that observes holds the output)
                self.u = 0.0
        self._plant_to(t_ns)

    def _schedule(self, at_ns: int, u: float) -> None:
        """The driver applies u from at_ns on (now if at_ns is not after the plant's time)."""
        pt = self._pending_ns
        if pt != NEVER:
            if pt < at_ns:
                self._integrate_to(pt)  # settle the earlier change first
            else:
                self._pending_ns = NEVER  # a change for the same instant replaces it
        if at_ns <= self.t_ns:
            self.u = u
        else:
            self._pending_ns, self._pending_u = at_ns, u

    def _run_cycles(self, t_ns: int) -> None:
        """Run the cycles due more than half a period before t_ns (no frames)."""
        half = self._half_ns
        c = self._late_ns - half
        lim = t_ns - half
        sm, rec, period = self.sm, self.record, self.period_ns
        while c < lim:
            self._integrate_to(c)
            sm.tick(c)
            rec.append(c, -1, self.x1, self.x2, self.u, sm.state, sm.faults)
            c += period
        self._late_ns = c + half

    def _reach(self, t_ns: int) -> None:
        """Before an event at t_ns: the cycles due, and the watchdog's trip if it has come."""
        if t_ns > self._late_ns:
            self._run_cycles(t_ns)
        d = self.sm.deadline_ns
        if t_ns >= d:
            self.sm.poll(t_ns)
            if self.sm.state is not _ARMED:
                self._schedule(d, 0.0)

    def _coils_follow(self, t_ns: int) -> None:
        """After an event at t_ns: 0 V from t_ns on unless ARMED."""
        if self.sm.state is not _ARMED and (self.u or self._pending_ns != NEVER):
            self._schedule(t_ns, 0.0)

    def advance_to(self, t_ns: int) -> None:
        """Integrate the plant up to t_ns (real-time sub-steps), running the cycles due
        before it and honouring the watchdog's instant and any pending voltage change."""
        if t_ns > self._late_ns:
            self._run_cycles(t_ns)
        self._integrate_to(t_ns)

    def step(self, substeps: int = DEFAULT_SUBSTEPS) -> None:
        """Advance exactly one period: `substeps` RK4 steps over period_s, the sampled-data
        simulator's step (split with real-time sub-steps if the watchdog trips inside it)."""
        t = self.t_ns + self.period_ns
        if self._pending_ns > t and self.sm.deadline_ns > t and t <= self._late_ns:
            if self._exact:
                x1, x2 = advance(self.x1, self.x2, self.u, self.period_s, self.params,
                                 substeps)
            else:
                x1, x2, self.ue = advance_rig(self.x1, self.x2, self.ue, self.u, self.period_s,
                                              substeps=substeps, **self._rig_k)
            if x1 < self.floor_x1_m:
                x1, x2 = self.floor_x1_m, max(x2, 0.0)
            self.x1, self.x2 = x1, x2
            self.t_ns = t
        else:
            self.advance_to(t)

    def truth(self) -> tuple[float, float]:
        """The true state (x1 [m], x2 [m/s]) at the plant's time."""
        return self.x1, self.x2

    @property
    def t_s(self) -> float:
        return self.t_ns / 1e9

    @property
    def status(self) -> int:
        """The status bits a frame sent now would carry."""
        return (_VALID if self._sensor_valid else 0) | _STATE_BITS[self.sm.state]

    # -- the cycle -------------------------------------------------------------------------
    def sample(self, t_ns: int) -> RigFrame | None:
        """One cycle with a frame at t_ns: the plant advanced to t_ns, the frame-N
        injections applied, the position measured, a record row written. The frame (the
        rig's one `frame` object, rewritten), or None when an injection silences it."""
        if t_ns > self._late_ns:
            self._run_cycles(t_ns)
        if t_ns > self.t_ns:  # (a change or a trip at the plant's own time is never pending)
            self._integrate_to(t_ns)
        self._tick(t_ns)
        self._frame(t_ns)
        self._late_ns = t_ns + self._late_after_ns
        k = self.frames
        self.frames = k + 1
        inj = self._any_injection
        if inj:
            if k == self._knock_at:
                self.x1, self.x2 = KNOCK_X1_M, 0.0
            if k == self._fault_at:
                self.fault(RIG_FAULT_BITS, t_ns)
            if k == self._disarm_at:
                self.disarm(t_ns)
            if k == self._acts_at:
                self.sm.start_acting(t_ns)
        y = self._measure(self.x1)
        valid = _VALID
        if inj:
            if k >= self._nan_at:
                y = _NAN
                valid = 0
            if k == self._stuck_at:
                self._stuck_y = y
            if k >= self._stuck_at:
                y = self._stuck_y
            self._sensor_valid = valid != 0
        sm = self.sm
        state = sm.state
        faults = sm.faults
        rec = self.record
        i = rec.n
        pack_row(rec.buf, i % rec.capacity * ROW_SIZE, t_ns, k, self.x1, self.x2, self.u,
                 state, faults)
        rec.n = i + 1
        if inj and k >= self._silence_at:
            return None
        f = self.frame
        f.seq = k
        f.t_us = (t_ns + 500) // 1000  # to the nearest us
        f.x1_m = y
        f.status = valid | _STATE_BITS[state]
        f.fault_code = faults
        return f

    def command(self, upper_v: float, lower_v: float, enable: bool, t_ns: int,
                from_ns: int | None = None, answers_seq: int | None = None) -> bool:
        """A valid CoilCommand arrived at t_ns: feeds the watchdog if fresh; the driver
        applies it from t_ns on (or from `from_ns`, an earlier instant such as the sample it
        answers, but never before the plant's time). False if the rig does not obey it: not
        ARMED, stale (`answers_seq` more than MAX_COMMAND_AGE frames behind the newest
        frame; None: an in-process host, always fresh) or over the overvoltage limit (which
        latches OVERVOLTAGE and cuts the coil)."""
        sm = self.sm
        if enable and upper_v == upper_v:
            u = self.u_max if upper_v > self.u_max else (
                self.u_min if upper_v < self.u_min else upper_v)
        else:
            u = 0.0
        if self._limit_mv is None:
            up_mv = lo_mv = 0
        else:
            up_mv, lo_mv = _mv(upper_v), _mv(lower_v)
        if t_ns > self._late_ns or t_ns >= sm.deadline_ns:  # cycles due, or a trip
            if (from_ns is not None and sm.state is _ARMED and t_ns < sm.deadline_ns
                    and sm.would_obey(answers_seq, up_mv, lo_mv, enable)):
                # accepted and backdated: the voltage from from_ns on, then the cycles
                self._schedule(max(from_ns, self.t_ns), u)
                self._reach(t_ns)
                return sm.command(t_ns, answers_seq, up_mv, lo_mv, enable)
            self._reach(t_ns)
        if not sm.command(t_ns, answers_seq, up_mv, lo_mv, enable):
            self._coils_follow(t_ns)
            return False
        at = t_ns if from_ns is None else from_ns
        if at <= self.t_ns and self._pending_ns == NEVER:
            self.u = u
        else:
            self._schedule(at, u)
        return True

    # -- Control opcodes (SPEC §2, §5) ------------------------------------------------------
    def control(self, opcode: int, arg: int, t_ns: int) -> tuple[Result, int]:
        """Execute a Control request at t_ns: (result, reply value)."""
        self._reach(t_ns)
        reply = self.sm.control(opcode, arg, t_ns, self._sensor_valid)
        self._coils_follow(t_ns)
        return reply

    def get_version(self, host_version: int, t_ns: int) -> Result:
        return self.control(Opcode.GET_VERSION, host_version, t_ns)[0]

    def arm(self, t_ns: int, tag: int = LOCAL_TAG) -> Result:
        """Arm for the host tagged `tag` (the in-process host: LOCAL_TAG); the session it
        opens is `sm.session`."""
        return self.control(Opcode.ARM, tag, t_ns)[0]

    def disarm(self, t_ns: int) -> Result:
        return self.control(Opcode.DISARM, 0, t_ns)[0]

    def estop(self, t_ns: int) -> Result:
        return self.control(Opcode.ESTOP, 0, t_ns)[0]

    def clear_fault(self, t_ns: int) -> Result:
        return self.control(Opcode.CLEAR_FAULT, 0, t_ns)[0]

    def set_watchdog(self, ms: int, t_ns: int) -> Result:
        return self.control(Opcode.SET_WATCHDOG, ms, t_ns)[0]

    def fault(self, bits: int, t_ns: int) -> None:
        """Latch fault bits the firmware detected (FAULTED, 0 V from t_ns on)."""
        self._reach(t_ns)
        self.sm.fault(bits, t_ns)
        self._coils_follow(t_ns)

    # -- reporting -----------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The rig's side of a run, for a JSON summary."""
        sm = self.sm
        return {
            "state": sm.state.name.lower(),
            "faults": sm.faults,
            "fault_names": fault_names(sm.faults),
            "watchdog_ms": sm.watchdog_ms,
            "watchdog": "enforce" if sm.watchdog_acts else "observe",
            "watchdog_trips": sm.watchdog_trips,
            "watchdog_trip_s": None if sm.trip_ns is None else sm.trip_ns / 1e9,
            "host_stalls": host_stalls(sm, self.period_ns),
            "missed_commands": sm.missed_commands,
            "frames": self.frames,
            "cycles": self.record.n,
            "status": {},
        }


def host_stalls(sm: RigStateMachine, period_ns: int) -> dict[str, Any]:
    """The silences an observing watchdog counted (all zero for one that acts): how many,
    the longest, the first ones (rig time and rig cycle of the last command before each), and
    the sentence a summary prints (None without any)."""
    first = [{"at_s": fed / 1e9, "rig_cycle": fed // period_ns, "silence_ms": n / 1e6}
             for fed, n in sm.stall_log]
    longest_ms = sm.longest_stall_ns / 1e6
    message = None
    if sm.stalls:
        message = (f"{sm.stalls} host stall{'s' if sm.stalls != 1 else ''} longer than the "
                   f"rig's {sm.watchdog_ms} ms watchdog (longest {longest_ms:.1f} ms): a "
                   f"physical rig would have cut the coils")
    return {"count": sm.stalls, "longest_ms": longest_ms, "first": first, "message": message}
