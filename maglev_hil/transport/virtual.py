"""The virtual transport: the rig model (`maglev_hil.rig.Rig`) in-process, behind the real
transport interface.

Each read is one rig frame; each write one valid CoilCommand; `arm` the rig's Arm (a refusal
is a TransportError); the frames carry the rig's armed / faulted / sensor-valid bits and its
latched fault bits, and the rig's firmware rules hold: 0 V unless armed and enabled, the
driver's bounds, the watchdog (default 5 ms, two periods if the loop is slower than 400 Hz)
that cuts the coil and latches WATCHDOG when no command has come for that long.

The watchdog observes by default (`watchdog="observe"`): an ordinary host (a laptop, a CI
runner) stalls now and then for longer than the firmware's 5 ms, and a run of the virtual rig
should show what the controller does, not what the machine's scheduler did. Each silence past
the watchdog is counted (the rig summary's `host_stalls`: what a physical rig would have cut),
the coil holds its voltage and the plant runs on under it, as a real disc would. With
`watchdog="enforce"` it acts as the firmware does. A `host-stall@N` injection is a drill of
that watchdog: it acts from frame N on (`drill_at`), so the drill ends in the watchdog's fault
every time, and stalls of the machine before it are counted as without the drill. Real rigs
(serial, CAN) are firmware: theirs always acts.

Rig time: free-run steps it by exactly one period per read (the sampled-data simulator's
step, so with the same seed the loop reproduces `maglev-hil simulate` sample for sample),
and the host's clock has no say. In real time it is the host's monotonic clock, 0 at the
first read: everything before it (connect, arm) happens at rig time 0, and a host that
stalls costs plant time, missed commands and, beyond the watchdog, a fault.

When a command's voltage starts: by default at the sample instant of the frame it answers
(the sampled-data simulator's zero-order hold, so the two agree), though the watchdog counts
from when it is written; with ``model_latency`` at the instant it is written, so the host's
read and compute time delay every command as on a rig. Either way the plant is integrated at
the next read, never in the write.

`rig` is the rig model: its record, state machine and summary are the rig's side of a run.
Its record is a fixed-size ring (`rig.record`), never grown inside the loop: `record_rows`
preallocates it for the run (`VirtualFactory.create` sizes it from the run's slots, with room
for the rig's cycles past the loop's end), so it holds every row of the run.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_protocol import PROTOCOL_VERSION_MINOR, Result, RigState
from firmware_protocol.messages import WATCHDOG_MAX_MS, WATCHDOG_MIN_MS
from maglev_hil import rig_faults
from maglev_hil.argtypes import bounded_int, config_file, config_help, non_negative_float
from maglev_hil.config import PlantConfig, load_rig_plant
from maglev_hil.link.watchdog import watchdog_ms_for
from maglev_hil.plant import DEFAULT_SUBSTEPS
from maglev_hil.rig import Rig, parse_injections
from maglev_hil.rig.record import DEFAULT_CAPACITY
from maglev_hil.rig.state import NEVER
from maglev_hil.transport.base import (
    PROTOCOL_VERSION,
    DriveCommand,
    LinkTraits,
    RigInfo,
    SensorSample,
    Transport,
    TransportError,
    rig_summary,
    settings,
)
from maglev_hil.transport.factory import BackendFactory, LinkContext, option

_NAN = math.nan
#: Record rows beyond the run's slots: the rig's cycles while the run shuts down (16 s at 1 kHz).
RECORD_MARGIN_ROWS = 1 << 14


#: What the virtual rig's watchdog does past its timeout (module docstring).
WATCHDOG_MODES = ("observe", "enforce")


class VirtualTransport(Transport):
    """The default virtual rig: a `Rig` read and written in-process.

    inject: {kind: frame} (`maglev_hil.rig.parse_injections`; host-side kinds are ignored);
    watchdog_ms: the rig's watchdog, default `watchdog_ms_for(period_s)`; watchdog:
    "observe" (count host stalls past it, the default) or "enforce" (act as the firmware);
    drill_at: with "observe", the frame from which it acts (a host-stall drill); record_rows:
    the rig's record capacity (default `record.DEFAULT_CAPACITY`: a window of the newest rows).
    """

    name = "virtual"

    def __init__(self, plant: PlantConfig, period_s: float = 1e-3, seed: int = 0,
                 noise_std_m: float | None = None, free_run: bool = False,
                 inject: dict[str, int] | None = None, model_latency: bool = False,
                 watchdog_ms: int | None = None, rig_plant: PlantConfig | None = None,
                 watchdog: str = "observe", drill_at: int | None = None,
                 record_rows: int = DEFAULT_CAPACITY) -> None:
        super().__init__()
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        if watchdog not in WATCHDOG_MODES:
            raise ValueError(f"watchdog must be one of {', '.join(WATCHDOG_MODES)}, "
                             f"got {watchdog!r}")
        self.plant = plant
        self.period_s = period_s
        self.free_run = free_run
        self.model_latency = model_latency
        self.seed, self.noise_std_m = seed, noise_std_m
        self.inject = dict(inject or {})
        #: the plant the disc obeys (`--rig-plant`): the model itself unless given
        self.rig_plant = plant if rig_plant is None else rig_plant
        self.rig = Rig(self.rig_plant, period_s=period_s, seed=seed, noise_std_m=noise_std_m,
                       inject=self.inject,
                       watchdog_ms=watchdog_ms_for(period_s) if watchdog_ms is None
                       else watchdog_ms,
                       watchdog_acts_from=0 if watchdog == "enforce" else (
                           NEVER if drill_at is None else drill_at), capacity=record_rows)
        self._step, self._sample, self._command = self.rig.step, self.rig.sample, self.rig.command
        self._t0_ns = 0  # host monotonic time of rig time 0 (real time); 0: not started
        self.last_command: DriveCommand | None = None
        self.commands_received = 0

    # -- the rig's state, for tests and summaries ------------------------------------------
    def _traits(self) -> LinkTraits:
        # what the rig does to a command: carried exactly (a float), clamped to its driver's
        # bounds (`Rig.command`)
        return LinkTraits(free_run=self.free_run, watchdog_s=self.rig.sm.watchdog_ms * 1e-3,
                          command_limits_v=(self.rig.u_min, self.rig.u_max),
                          noise_std_m=self.noise_std_m, carried=self._carried)

    def _carried(self, upper_v: float) -> float:
        """`upper_v` as the rig gets it: exactly (a subclass may model a wire's rounding)."""
        return upper_v

    def _rig_report(self) -> dict[str, Any]:
        """The rig's side of the run (the summary's `rig`, the same keys as a wire rig's)."""
        return rig_summary(protocol=f"{PROTOCOL_VERSION}.{PROTOCOL_VERSION_MINOR}",
                           **self.rig.summary())

    def _settings(self) -> dict[str, Any]:
        return settings(seed=self.seed, noise_std_m=self.noise_std_m, free_run=self.free_run,
                        model_latency=self.model_latency)

    def _arrays(self) -> dict[str, Any]:
        """The rig's own per-cycle record (`rig_*`: what the coils really got)."""
        return {f"rig_{k}": v for k, v in self.rig.record.arrays().items()}

    def truth(self) -> tuple[float, float] | None:
        rig = self.rig
        return rig.x1, rig.x2

    @property
    def x1(self) -> float:
        return self.rig.x1

    @property
    def x2(self) -> float:
        return self.rig.x2

    @property
    def u(self) -> float:
        """The voltage the driver applies now."""
        return self.rig.u

    @property
    def t_s(self) -> float:
        """The plant's time (rig time) [s]."""
        return self.rig.t_ns / 1e9

    @property
    def floor_x1_m(self) -> float:
        return self.rig.floor_x1_m

    def _rig_now(self) -> int:
        """Rig time now [ns]: the rig's own in free-run, else the host's since the first read."""
        if self.free_run:
            return self.rig.t_ns
        t0 = self._t0_ns
        return time.monotonic_ns() - t0 if t0 else 0

    # -- hooks ---------------------------------------------------------------------------------
    def _open(self) -> RigInfo:
        rig = self.rig
        result = rig.get_version(PROTOCOL_VERSION << 8 | PROTOCOL_VERSION_MINOR, self._rig_now())
        if result is not Result.OK:  # pragma: no cover - the model speaks our version
            raise TransportError(f"virtual: the rig answers GetVersion with {result.name}")
        return RigInfo(PROTOCOL_VERSION, "virtual-plant", rig.status, rig.sm.faults)

    def _arm(self, timeout_s: float) -> None:
        rig = self.rig
        result = rig.arm(self._rig_now())
        if result is not Result.OK:
            if rig.sm.state is RigState.FAULTED:
                raise TransportError(f"virtual: cannot arm: "
                                     f"{rig_faults.describe(rig.sm.faults)}")
            raise TransportError(f"virtual: cannot arm, the rig answers {result.name}")

    def _clear_fault(self) -> None:
        rig = self.rig
        rig.clear_fault(self._rig_now())
        if rig.sm.state is not RigState.IDLE:  # pragma: no cover - the model always clears
            raise TransportError(f"virtual: the rig stays {rig.sm.state.name} after ClearFault")

    def _disarm(self) -> None:
        self.rig.disarm(self._rig_now())

    def _close(self) -> None:
        pass

    def _read_internal(self, deadline_ns: int, now_ns: int) -> SensorSample | None:
        now = now_ns or time.monotonic_ns()  # the loop passes its wake time: the sample instant
        if self.free_run:
            rig = self.rig
            if rig.frames:
                self._step(DEFAULT_SUBSTEPS)
            f = self._sample(rig.t_ns)
        else:
            t0 = self._t0_ns
            if not t0:
                self._t0_ns = t0 = now
            f = self._sample(now - t0)
        if f is None:
            return None
        return SensorSample(f.seq & 0xFFFF, f.t_us, f.x1_m, _NAN, f.status, f.fault_code, now)

    def _write(self, cmd: DriveCommand) -> None:
        self.last_command = cmd
        self.commands_received += 1
        if self.free_run:
            self._command(cmd.upper_v, cmd.lower_v, cmd.enable, self.rig.t_ns)
            return
        t0 = self._t0_ns
        t = time.monotonic_ns() - t0 if t0 else 0
        self._command(cmd.upper_v, cmd.lower_v, cmd.enable, t,
                      None if self.model_latency else self.rig.t_ns)


@dataclass(frozen=True)
class VirtualOptions:
    """The virtual rig's own options (`VirtualTransport`'s arguments of the same meaning)."""

    seed: int = option("--seed", 0)
    noise_std: float | None = option("--noise-std")
    free_run: bool = option("--free-run", False)
    rig_watchdog_ms: int | None = option("--rig-watchdog-ms")
    rig_watchdog: str = option("--rig-watchdog", "observe")
    model_latency: bool = option("--model-latency", False)
    rig_plant: Path | None = option("--rig-plant")


class VirtualFactory(BackendFactory):
    """The virtual rig from the command line (moteus's transport_factory shape)."""

    name = "virtual"
    options = VirtualOptions

    @classmethod
    def add_args(cls, parser: argparse.ArgumentParser) -> None:
        group = cls.group(parser)
        off = argparse.SUPPRESS  # the defaults are VirtualOptions' (transport.factory)
        group.add_argument("--noise-std", metavar="M", default=off, type=non_negative_float,
                           help="sensor noise std [m] (default: the plant config's)")
        group.add_argument("--seed", metavar="N", type=bounded_int(0), default=off,
                           help="sensor noise seed (default: 0, as `simulate`)")
        group.add_argument("--free-run", action="store_true", default=off,
                           help="advance the plant one period per cycle, as fast as possible "
                                "(tests, batch work; no real-time set-up)")
        group.add_argument("--rig-watchdog-ms", metavar="MS", default=off,
                           type=bounded_int(WATCHDOG_MIN_MS, WATCHDOG_MAX_MS),
                           help="the virtual rig's command watchdog (default: 5 ms, as "
                                "firmware_protocol/SPEC.md; benchmarks that must survive host "
                                "stalls set it longer)")
        group.add_argument("--rig-watchdog", choices=WATCHDOG_MODES, default=off,
                           help="observe (default): a host stall longer than the rig's "
                                "watchdog is counted and reported (a physical rig would have "
                                "cut the coils) and the run goes on; enforce: the virtual "
                                "rig cuts the coils and faults, as the firmware does "
                                "(--inject host-stall@N always enforces)")
        group.add_argument("--model-latency", action="store_true", default=off,
                           help="a command changes the coil voltage when it is written, so "
                                "the host's read and compute time delay it as on a rig "
                                "(default: from the sample instant of the frame it answers, "
                                "the simulator's zero-order hold)")
        group.add_argument("--rig-plant", metavar="CONFIG", type=config_file("rigs", "plant"),
                           default=off,
                           help=config_help("the plant the disc obeys: a plant config plus "
                                            "optional 'coil: {tau_s}' (lag of the effective "
                                            "input) and 'disturbance: {force_n}' (a constant "
                                            "force along +x1); its sensor section is the "
                                            "rig's (default: --plant itself, which stays the "
                                            "controller's and estimator's model)",
                                            "rigs", "plant"))

    @classmethod
    def create(cls, options: VirtualOptions, context: LinkContext) -> VirtualTransport:
        """The rig of `options`; a --rig-plant that does not load is a ConfigError (exit 2);
        its record sized for the run (with room for the cycles past the loop's end); a
        host-stall drill tests the firmware's watchdog: it acts from the drill's frame."""
        if context.plant is None:
            raise ValueError("the virtual transport needs a plant config")
        rig_plant = None if options.rig_plant is None else load_rig_plant(options.rig_plant)
        return VirtualTransport(context.plant, context.period_s, options.seed,
                                options.noise_std, options.free_run,
                                parse_injections(context.inject), options.model_latency,
                                options.rig_watchdog_ms, rig_plant=rig_plant,
                                watchdog=options.rig_watchdog, drill_at=context.drill_at,
                                record_rows=context.n_slots + RECORD_MARGIN_ROWS)
