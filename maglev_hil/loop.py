"""The fixed-rate control loop: scheduler, per-cycle timing record, and the cycle itself.

Scheduler: absolute deadlines D_k = D_0 + k*T on time.monotonic_ns (no drift), a hybrid wait
(time.sleep until `spin_ns` before the deadline, then spin on the clock), and ros2_control's
overrun policy: when a cycle finishes after the next deadline, the slots whose deadlines
have passed are skipped and counted (n skipped cycles); the loop resumes at the next future
deadline, never with a burst of catch-up cycles. A deadline miss is one such event: a wake-up
later than one period after its deadline, or a cycle that ran past the next deadline (the
skips that follow a late wake-up are the same event, not a second miss). Skips stop at the
end of the run: an overrun past the last slot counts only the slots up to it and the loop
ends at once (the safe command is not held back), so cycles + skipped cycles == slots
exactly. In free-run mode there is no waiting at all: one cycle per period of plant time, as
fast as the CPU allows, and host time has no say in what is computed (the supervisor's
frame-age check is off).

The cycle, in three phases: read the newest sensor sample (bounded by half a period);
update: validate it (safety), estimate (told the periods since the last sample it estimated
on: more than one after skipped slots or missing / stale samples, and the voltage the coil
got: the last command as the link carries it, clamped to the rig's bounds,
`LinkTraits.applied_voltage`), control, limit (safety);
write the command, then hand the cycle's record to the logging process (`push`: a write into
shared memory) and store the timing. A sample that is not used (stale) is logged without
FLAG_FRAME. Only plain floats and preallocated arrays written by index; no disk, no viewer,
no logging calls, no growing containers, no other thread.

Timing per executed cycle (int64 ns, preallocated): wake latency (wake - deadline), the
interval since the previous cycle's wake (its error from T is the period error), the read
time (the transport's read; for the virtual rig that includes integrating the plant) and the
compute time (sample in hand -> command written).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from maglev_hil.metrics import timing_summary
from maglev_hil.records import FLAG_FINAL, FLAG_FRAME
from maglev_hil.safety import FaultKind, Supervisor
from maglev_hil.scheduler import DEFAULT_SPIN_NS, Scheduler
from maglev_hil.transport.base import (
    SensorSample,
    Transport,
    TransportClosedError,
    TransportError,
    make_drive,
)


class Controller(Protocol):
    @property
    def z(self) -> float: ...  # the integrator state, recorded every cycle (read only)

    def update(self, x1: float, x2: float) -> float: ...


class Estimator(Protocol):
    def update(self, y_m: float, u_prev: float, steps: int = 1) -> tuple[float, float]: ...


class RowSink(Protocol):
    """Where the loop hands each cycle's record (`logging.Recorder.push`): must not block."""

    def __call__(self, *row: object) -> bool: ...


class TimingRecord:
    """Preallocated per-cycle timing arrays (ns) and their summary."""

    FIELDS = ("wake_latency_ns", "interval_ns", "read_ns", "compute_ns", "skipped")

    def __init__(self, capacity: int, period_ns: int) -> None:
        self.period_ns = period_ns
        self.capacity = capacity
        self.wake_latency_ns = np.zeros(capacity, np.int64)
        self.interval_ns = np.zeros(capacity, np.int64)
        self.read_ns = np.zeros(capacity, np.int64)
        self.compute_ns = np.zeros(capacity, np.int64)
        self.skipped = np.zeros(capacity, np.int32)  # slots skipped right before this cycle
        self.n = 0

    def arrays(self) -> dict[str, np.ndarray]:
        return {f"timing_{f}": getattr(self, f)[: self.n].copy() for f in self.FIELDS}

    def period_error_ns(self) -> np.ndarray:
        """|interval - T| of every cycle after the first (a skip shows as a multiple of T)."""
        return np.abs(self.interval_ns[1: self.n] - self.period_ns)

    def summary(self, deadline_misses: int, skipped_cycles: int,
                free_run: bool = False) -> dict[str, Any]:
        """The timing block of the JSON summary (microseconds); free-run has no period, so
        its period error and wake latency are None."""
        n = self.n

        def us(a: np.ndarray, keys: tuple[str, ...]) -> dict[str, float | None]:
            if a.size == 0:
                return dict.fromkeys(keys)
            s = timing_summary(a / 1e3)
            return {k: float(s[k]) for k in keys}

        full = ("p50", "p99", "p999", "max")
        intervals = self.interval_ns[1:n]
        return {
            "cycles": n,
            "deadline_misses": deadline_misses,
            "skipped_cycles": skipped_cycles,
            "period_error_us": us(self.period_error_ns()[:0] if free_run
                                  else self.period_error_ns(), full),
            "wake_latency_us": us(self.wake_latency_ns[:0] if free_run
                                  else self.wake_latency_ns[:n], full),
            "compute_us": us(self.compute_ns[:n], ("p50", "p99", "max")),
            "read_us": us(self.read_ns[:n], ("p50", "p99", "max")),
            "min_interval_us": float(intervals.min() / 1e3) if intervals.size else None,
        }


@dataclass
class LoopResult:
    cycles: int
    slots: int
    stopped_by: str  # "completed", "signal", "fault" or "link"
    deadline_misses: int
    skipped_cycles: int


class ControlLoop:
    """One run: transport, estimator, controller and supervisor on a fixed period.

    Each cycle is ros2_control's three phases: read (the transport's `read`: the newest
    sample), `_update` (validate, estimate, control, limit: the command) and `_write` (the
    command to the transport, the record to `push`). `stop_requested` may be set from a
    signal handler; the loop then ends after the current cycle. Whatever ends the run, the
    last command written is the safe one (0 V, disabled) and its row carries FLAG_FINAL.
    """

    def __init__(self, transport: Transport, estimator: Estimator, controller: Controller,
                 supervisor: Supervisor, push: RowSink, period_s: float, n_slots: int,
                 free_run: bool = False, spin_ns: int = DEFAULT_SPIN_NS,
                 drive: bool = True) -> None:
        self.transport = transport
        self.estimator = estimator
        self.controller = controller
        self.supervisor = supervisor
        self.push = push
        self.period_s = period_s
        self.period_ns = int(round(period_s * 1e9))
        self.n_slots = n_slots
        self.free_run = free_run
        self.drive = drive  # False: dry run, the controller is not run, coils never enabled
        self.scheduler = Scheduler(self.period_ns, spin_ns)
        self.timing = TimingRecord(n_slots, self.period_ns)
        self.stop_requested = False
        self.stop_reason = ""
        # the state carried from cycle to cycle
        self.u_applied = 0.0  # the voltage the coil holds: what the estimator must be told
        self._applied = transport.traits.applied_voltage
        self.seq = 0  # the newest sample's sequence number (the command answers it)
        self.t_s = 0.0  # the newest sample's rig time
        self.est_slot = -1  # the slot of the last sample the estimator was updated with
        self.est_us = 0  # and its rig time [us]
        self.rate_per_us = 1e-6 / period_s  # periods per microsecond of rig time
        self.link_error: TransportError | None = None  # the link failed mid-run

    def request_stop(self, reason: str = "signal") -> None:
        """Ask the loop to stop after the current cycle (signal-handler safe)."""
        self.stop_reason = reason
        self.stop_requested = True

    # -- the phases: read is the transport's own read (the newest sample by half a period
    # after the wake-up, or None); update and write are below --------------------------------
    def _update(self, sample: SensorSample | None, k: int, slot: int, skipped: int,
                t_in: int) -> tuple[float, float, float, float, float, int]:
        """The cycle's command from its sample: (y, x1_hat, x2_hat, u_ctrl, u_cmd, flags).

        No sample: the last command is held until the sensor timeout trips. A sample the
        supervisor refuses: the safe value on a fault, else the held command (stale)."""
        sup = self.supervisor
        dt_s = (1 + skipped) * self.period_s
        nan = math.nan
        if sample is None:
            t_s = self.t_s
            u = sup.limit(self.u_applied, dt_s, k, t_s) if sup.no_frame(k, t_s, slot) else 0.0
            return nan, nan, nan, nan, u, 0
        self.seq = sample.seq
        self.t_s = t_s = sample.rig_time_us * 1e-6
        y = sample.x1_m
        if not sup.check_frame(sample, t_in, k, t_s, slot):
            u = sup.limit(self.u_applied, dt_s, k, t_s)
            # a sample that tripped a fault was acted on; a stale one was not
            return y, nan, nan, nan, u, FLAG_FRAME if sup.fault is not None else 0
        # the periods since the last estimate, by the rig's clock (the samples' timestamps):
        # more than one after skipped slots or missing / stale samples (the plant ran on
        # meanwhile). Not by slots: a late wake-up takes its sample late in its slot, so
        # slots would tell the estimator 1 period for 13 and then 14 for the next 1.
        us = sample.rig_time_us
        steps = (slot - self.est_slot if self.est_slot < 0
                 else max(1, round((us - self.est_us) * self.rate_per_us)))
        x1h, x2h = self.estimator.update(y, self.u_applied, steps)
        self.est_slot = slot
        self.est_us = us
        if not self.drive:
            return y, x1h, x2h, nan, 0.0, FLAG_FRAME
        u_ctrl = self.controller.update(x1h, x2h)
        return y, x1h, x2h, u_ctrl, sup.limit(u_ctrl, dt_s, k, t_s), FLAG_FRAME

    def _write(self, u_cmd: float) -> bool:
        """Send the command (0 V and disabled unless the supervisor is active); its enable."""
        enable = self.supervisor.active
        if not enable:
            u_cmd = 0.0
        self.transport.write(make_drive(self.seq, u_cmd, enable))
        # what the coil gets: the command as the link carries it (its resolution: 1 mV on a
        # wire), clamped to the rig's bounds. The estimator is told this, not u_cmd: the
        # rounding would otherwise look to it like an unexplained acceleration.
        self.u_applied = self._applied(u_cmd) if enable else 0.0
        return enable

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> LoopResult:
        """Run until n_slots have passed, a fault latches, or a stop is requested."""
        sup, push, truth = self.supervisor, self.push, self.transport.truth
        read, update, write, ctrl = self.transport.read, self._update, self._write, self.controller
        tm = self.timing
        wake_a, int_a, read_a, comp_a, skip_a = (tm.wake_latency_ns, tm.interval_ns, tm.read_ns,
                                                 tm.compute_ns, tm.skipped)
        sched = self.scheduler
        wait = sched.wait
        clock = time.monotonic_ns
        period_ns, n_slots, free_run = self.period_ns, self.n_slots, self.free_run
        half = period_ns >> 1
        # free-run: the plant's clock, not the host's, is what counts; a host pause must not
        # make a sample "stale" and change what the run computes
        sup.check_frame_age = not free_run
        k = 0
        slot = 0  # the slot of the current cycle
        next_slot = 0  # the first slot not yet run or skipped: the slot count so far
        prev_wake = 0
        stopped_by = "completed"
        if self.drive:
            sup.activate()
        sched.start()
        sup.last_command_ns = clock()  # (the rig was armed, or last commanded, just now)
        try:
            while True:
                if self.stop_requested:
                    stopped_by = "signal"
                    break
                if next_slot >= n_slots:
                    slot = next_slot
                    break
                if free_run:
                    wake = deadline = clock()
                    skipped = 0
                else:
                    wake, deadline, skipped = wait(n_slots)
                slot = next_slot + skipped
                next_slot = slot + 1
                if slot >= n_slots:  # a stall ran into the end: the skips are counted
                    next_slot = n_slots
                    break
                sample = read(wake + half, wake)
                t_in = clock()
                y, x1h, x2h, u_ctrl, u_cmd, flags = update(sample, k, slot, skipped, t_in)
                enable = write(u_cmd)
                t_end = clock()
                sup.command_gap_ns = t_end - sup.last_command_ns
                sup.last_command_ns = t_end
                x = truth()
                x1t, x2t = x if x is not None else (math.nan, math.nan)
                fault = sup.fault
                lat = wake - deadline
                push(k, slot, self.t_s, y, x1h, x2h, ctrl.z, u_ctrl, u_cmd if enable else 0.0,
                     x1t, x2t, lat, t_in - wake, t_end - t_in, enable,
                     fault.kind if fault is not None else 0, flags)
                wake_a[k] = lat
                int_a[k] = wake - prev_wake if k else period_ns
                read_a[k] = t_in - wake
                comp_a[k] = t_end - t_in
                skip_a[k] = skipped
                prev_wake = wake
                k += 1
                tm.n = k
                if fault is not None:
                    stopped_by = "fault"
                    break
        except TransportError as exc:  # the link failed: the safe command is still attempted
            self.link_error = exc
            stopped_by = "link"
        except Exception as exc:  # a bug mid-cycle: fault, then the safe stop
            sup.trip(FaultKind.LOOP_ERROR, k, self.t_s, f"{type(exc).__name__}: {exc}")
            stopped_by = "fault"
        finally:
            self._final_command(k, slot)
        return LoopResult(k, next_slot, stopped_by,
                          sched.deadline_misses, sched.skipped_cycles)

    def _final_command(self, k: int, slot: int) -> None:
        """Write (and log) the safe command; a dead link here is reported, not raised."""
        sup = self.supervisor
        try:
            self.transport.write(make_drive(self.seq, 0.0, False))
        except TransportClosedError:  # closed already (by a test): nothing to command
            pass
        except Exception as exc:  # noqa: BLE001 - the link is gone; the rig's watchdog acts
            if sup.fault is None and self.link_error is None:
                sup.trip(FaultKind.LOOP_ERROR, k, self.t_s, f"final safe command failed: {exc}")
        self.u_applied = 0.0
        nan = math.nan
        x = self.transport.truth()
        x1t, x2t = x if x is not None else (nan, nan)
        fault = sup.fault
        self.push(k, slot, self.t_s, nan, nan, nan, self.controller.z, nan, 0.0, x1t, x2t,
                  0, 0, 0, False, fault.kind if fault is not None else 0, FLAG_FINAL)
