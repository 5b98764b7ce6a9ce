"""The main job, ``maglev-hil --transport NAME``: the closed loop on a rig, then a summary.

Sequence: load and validate the configs (the safety limits against the plant, the wire and
the rig's watchdog); build estimator, controller, supervisor and transport; start the
logging process; connect (version and status check); arm (skipped with --dry-run); the
real-time set-up and its pre-flight latency check; the fixed-rate loop; the safe command,
disarm, close; the logging process drains, writes the log and hands the record back; a
summary (or one JSON object on stdout with --json). Every error a user can cause ends in one
line on stderr and a documented exit status. SIGINT/SIGTERM stop the loop after the current
cycle and are ignored while the run shuts down (a second Ctrl-C cannot cut the flush short).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from maglev_hil import exitcodes, rig_faults
from maglev_hil.commands import summary as report
from maglev_hil.commands._common import (
    add_config_arguments,
    config_file,
    config_help,
    fail,
    finite_float,
    warn,
)
from maglev_hil.config import ConfigError, load_controller, load_plant
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.link.status import STATUS_FAULTED
from maglev_hil.logging import ProgressSpec, Recorder, Sink, sink_for_path
from maglev_hil.loop import DEFAULT_SPIN_NS, Controller, ControlLoop
from maglev_hil.realtime import RealtimeSession, setup_realtime
from maglev_hil.rig.injections import (
    CONTROLLER_BLOWUP_V,
    HOST_STALL_S,
    format_kinds,
    host_side,
    parse_injections,
    rig_side,
)
from maglev_hil.safety import (
    DEFAULT_SAFETY,
    Supervisor,
    check_controller_fits,
    check_safety_fits,
    load_safety,
)
from maglev_hil.telemetry import TelemetryOptionError, add_telemetry_arguments, telemetry_sinks
from maglev_hil.transport import (
    BACKENDS,
    LinkContext,
    Transport,
    TransportError,
    UnknownTransportError,
    transport_factory,
)
from maglev_hil.transport.factory import foreign_option

DESCRIPTION = ("Run the 1 ms control loop against a rig (the main job). The other commands "
               "are listed below; each has its own --help.")
#: What `main` can return: report.status gives 0, 3, 4 or 5; a bad input is 2.
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT, exitcodes.SAFETY_FAULT,
                 exitcodes.TRANSPORT_ERROR, exitcodes.LOG_INCOMPLETE)

#: At most this many slots per run: the timing record is preallocated per slot (36 bytes each,
#: locked in memory under --rt), so 1e7 slots (2.8 h at 1 kHz) cost 360 MB.
MAX_SLOTS = 10_000_000
MAX_RATE_HZ = 1e6
#: How long the pre-flight check measures wake-up latency before arming [s].
PREFLIGHT_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    g = parser.add_argument_group("closed-loop run")
    g.add_argument("--transport", metavar="NAME", required=True, choices=sorted(BACKENDS),
                   help=f"the rig link: {', '.join(sorted(BACKENDS))} (required)")
    g.add_argument("--safety", metavar="CONFIG", type=config_file("safety"),
                   default=DEFAULT_SAFETY,
                   help=config_help("the safety limits", "safety", default=DEFAULT_SAFETY))
    g.add_argument("--duration", metavar="S", default=10.0,
                   type=finite_float(lambda v: v > 0.0, "must be > 0"),
                   help="run length in seconds (default: 10)")
    g.add_argument("--rate-hz", metavar="HZ", default=None,
                   type=finite_float(lambda v: 0.0 < v <= MAX_RATE_HZ,
                                     f"must be in (0, {MAX_RATE_HZ:g}]"),
                   help="loop rate; the controller is discretized at 1/rate (default: 1 / the "
                        "controller config's period_s, 1000 for every packaged one)")
    g.add_argument("--rt", action=argparse.BooleanOptionalAction, default=True,
                   help="real-time set-up where permitted: SCHED_FIFO, CPU affinity, mlockall, "
                        "timer slack, a CPU idle exit latency of 0 (the machine's idle CPUs "
                        "poll for the run: more power), gc frozen and off; each step reports "
                        "done / not "
                        "permitted and the run goes on without it (default: --rt; ignored "
                        "with --free-run, which must not hog a CPU at RT priority)")
    g.add_argument("--rt-priority", metavar="P", type=int, default=80,
                   help="SCHED_FIFO priority with --rt (default: 80)")
    g.add_argument("--cpu", metavar="N", type=int, default=None,
                   help="CPU to pin the loop to with --rt (default: the last one)")
    g.add_argument("--spin-us", metavar="US", default=DEFAULT_SPIN_NS / 1e3,
                   type=finite_float(lambda v: v >= 0.0, "must be >= 0"),
                   help="spin this long before each deadline instead of sleeping "
                        f"(default: {DEFAULT_SPIN_NS / 1e3:g})")
    g.add_argument("--clear-fault", action="store_true",
                   help="if the rig reports a latched fault at connect, say which, send "
                        "ClearFault and go on to arm (default: refuse to arm, exit 4); see "
                        "docs/rig.md")
    g.add_argument("--dry-run", action="store_true",
                   help="read and check the sensors without arming or driving the coils")
    g.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout instead of the summary "
                        "(fields: docs/json-summary.md)")
    g.add_argument("--log", metavar="FILE", type=Path, default=None,
                   help="write every cycle's record to FILE (.npz with the timing arrays, or "
                        ".csv); the logging process writes it, never the loop, to a "
                        "temporary renamed onto FILE only when complete (an existing FILE "
                        "is kept if the run records no row or the file cannot be written)")
    g.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="live progress line on stderr (default: when stderr is a terminal)")
    g.add_argument("--excite", action="store_true",
                   help="add the identification excitation to the controller's output: a "
                        "white PRBS of +-10 mV plus one of +-20 mV held 50 ms, under the safety "
                        "supervisor (record with --log, then `maglev-hil identify`; "
                        "docs/commissioning.md)")
    g.add_argument("--inject", metavar="KIND@FRAME", action="append", default=[],
                   help=f"fault injection for drills and tests, e.g. --inject stuck@500; "
                        f"KIND: {format_kinds()}")
    add_telemetry_arguments(parser)
    _add_backend_arguments(parser)


def _add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """Every backend's own options, one group each (`BackendFactory.add_args`)."""
    for name in sorted(BACKENDS):
        transport_factory(name).add_args(parser)


def _check_args(args: argparse.Namespace) -> str | None:
    factories = [transport_factory(name) for name in sorted(BACKENDS)]
    if (msg := foreign_option(args, transport_factory(args.transport), factories)) is not None:
        return msg
    if args.duration * args.rate_hz > MAX_SLOTS:
        return (f"--duration: {args.duration:g} s at {args.rate_hz:g} Hz is more than "
                f"{MAX_SLOTS:,} cycles (split a longer run into several)")
    if int(round(args.duration * args.rate_hz)) < 1:
        return f"--duration: {args.duration:g} s is shorter than one period"
    if not 1 <= args.rt_priority <= 99:
        return f"--rt-priority: must be in 1..99, got {args.rt_priority}"
    if args.cpu is not None:
        try:
            allowed = sorted(os.sched_getaffinity(0))
        except (AttributeError, OSError):  # no affinity API here: setup_realtime reports it
            allowed = None
        if allowed is not None and args.cpu not in allowed:
            return (f"--cpu: CPU {args.cpu} is not in this process's CPU set "
                    f"{{{', '.join(map(str, allowed))}}}")
    return None


def _stall_before_write(transport: Any, at: int) -> None:
    """The host-stall drill: the host sleeps HOST_STALL_S between cycle `at`'s read and its
    write (the loop writes exactly once per cycle, so the at-th write is cycle `at`'s)."""
    write = transport.write
    writes = 0

    def stalled_write(cmd: Any) -> None:
        nonlocal writes
        if writes == at:
            time.sleep(HOST_STALL_S)
        writes += 1
        write(cmd)

    transport.write = stalled_write


class _PerCycleController:
    """A controller whose k-th output passes through `change(k, u)`: a host-side injection
    from its `at`-th update on (drills and tests: the cycle `at` when every cycle before it
    had a usable sample), or the identification excitation added (the loop tells the
    estimator the sum, the voltage it commanded)."""

    def __init__(self, inner: Controller, change: Callable[[int, float], float]) -> None:
        self.inner, self.change, self.k = inner, change, 0

    @property
    def z(self) -> float:
        return self.inner.z

    def update(self, x1: float, x2: float) -> float:
        k = self.k
        self.k = k + 1
        return self.change(k, self.inner.update(x1, x2))


def _injected(kind: str, at: int) -> Callable[[int, float], float]:
    bad = math.nan if kind == "controller-nan" else CONTROLLER_BLOWUP_V
    return lambda k, u: u if k < at else bad


def _excited(excitation: Any) -> Callable[[int, float], float]:
    n = len(excitation)
    return lambda k, u: u + float(excitation[k]) if k < n else u


@dataclass
class _Parts:
    """Everything one run is made of, built before the rig is touched."""

    pc: Any
    cc: Any
    sc: Any
    period_s: float
    n_slots: int
    controller: Controller
    estimator: Any
    transport: Transport
    sinks: list[Sink]


def _build(args: argparse.Namespace) -> _Parts | int:
    """Configs, controller, estimator, transport and log sinks; or an exit status."""
    if args.rate_hz is None:  # the controller config's period_s drives the loop (its range,
        # 1e-5 .. 1 s, lies inside --rate-hz's)
        try:
            cc_period = load_controller(args.controller).period_s
        except ConfigError as exc:
            return fail(str(exc))
        args.rate_hz = 1.0 / cc_period
    if (msg := _check_args(args)) is not None:
        return fail(msg)
    period_s = 1.0 / args.rate_hz
    n_slots = int(round(args.duration * args.rate_hz))
    try:
        pc = load_plant(args.plant)
        cc = load_controller(args.controller)
        sc = load_safety(args.safety)
    except ConfigError as exc:
        return fail(str(exc))
    try:
        injections = parse_injections(args.inject, n_frames=n_slots)
    except ValueError as exc:
        return fail(f"--inject: {exc}")
    host = host_side(injections)
    rig = tuple(f"{k}@{v}" for k, v in rig_side(injections).items())
    try:
        factory = transport_factory(args.transport)
        transport = factory.create(factory.from_args(args), LinkContext(
            period_s, pc, rig, drill_at=host.get("host-stall"), n_slots=n_slots))
        traits = transport.traits
        # the estimator is tuned to the noise the sensor will have (a virtual rig's may be set)
        estimator = build_estimator(cc, pc, period_s=period_s, noise_std_m=traits.noise_std_m)
        controller: Controller = build_controller(cc, pc, period_s=period_s,
                                                  estimator=estimator)
        from maglev_hil.prearm_cache import cached_check
        # PrearmError (a ValueError): one line, exit 2; a verdict of these very configs and
        # code from an earlier start is taken as it was (prearm_cache: it is deterministic)
        prearm = cached_check(cc, pc, period_s)
        if prearm.warnings:  # slow but stable: the run goes ahead, the user is told
            more = len(prearm.warnings) - 1
            warn(prearm.warnings[0]
                 + (f" (and {more} more case{'s' if more > 1 else ''})" if more else ""))
        if args.excite:
            from maglev_hil.identify import excitation
            controller = _PerCycleController(controller,
                                             _excited(excitation(n_slots, 0, period_s)))
        for kind, at in host.items():
            if kind != "host-stall":
                controller = _PerCycleController(controller, _injected(kind, at))
        if "host-stall" in host:
            _stall_before_write(transport, host["host-stall"])
    except (UnknownTransportError, ValueError) as exc:
        return fail(str(exc))
    except TransportError as exc:
        return fail(str(exc), exitcodes.TRANSPORT_ERROR)
    try:  # the host must notice a silent rig no later than the rig's own watchdog does
        check_safety_fits(sc, pc, period_s, traits.watchdog_s)
        check_controller_fits(sc, cc, pc)
    except ConfigError as exc:
        return fail(str(exc))
    sinks: list[Sink] = []
    if args.log is not None:
        try:
            sinks.append(sink_for_path(args.log))
        except ValueError as exc:
            return fail(f"--log: {exc}")
        except OSError as exc:
            return fail(f"--log: {args.log}: {exc.strerror}")
    try:
        sinks += telemetry_sinks(args, _recording_meta(args, pc, cc, period_s, transport))
    except TelemetryOptionError as exc:
        return fail(str(exc))
    return _Parts(pc, cc, sc, period_s, n_slots, controller, estimator, transport, sinks)


def _recording_meta(args: argparse.Namespace, pc: Any, cc: Any, period_s: float,
                    transport: Transport) -> dict:
    """The configuration a recording carries (`telemetry.meta`); the transport's settings
    (`TransportReport.settings`) as it decided them."""
    from maglev_hil.telemetry import meta

    st = transport.report().settings
    return meta.build("run", {"plant": args.plant, "controller": args.controller,
                              "safety": args.safety}, {
        "transport": args.transport, "controller": cc.name, "duration_s": args.duration,
        "rate_hz": args.rate_hz, "period_s": period_s, "seed": st["seed"],
        "noise_std_m": (pc.sensor.noise_std_m if st["noise_std_m"] is None
                        else st["noise_std_m"]),
        "free_run": bool(st["free_run"]), "dry_run": args.dry_run,
        "model_latency": bool(st["model_latency"]), "inject": list(args.inject),
        "rt": bool(args.rt and not st["free_run"]), "spin_us": args.spin_us})


def _logging_cpus(args: argparse.Namespace, free_run: bool) -> set[int] | None:
    """The CPUs the logging process may use: all but the loop's, when the loop is pinned
    (--rt, not free-run) and another CPU is left; else None (anywhere)."""
    if not args.rt or free_run:
        return None
    try:
        allowed = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    target = args.cpu if args.cpu is not None else max(allowed)
    return (allowed - {target}) or None


def _extras(loop: ControlLoop, transport: Transport) -> dict[str, Any]:
    """Whole-run arrays for the log: the loop's timing record and the transport's own
    (`TransportReport.arrays`: a modelled rig's per-cycle record, what the coils got)."""
    extra = dict(loop.timing.arrays())
    extra.update(transport.report(with_arrays=True).arrays)
    return {**extra, **_run_figures(loop, transport)}


def _run_figures(loop: ControlLoop, transport: Transport) -> dict[str, Any]:
    """The whole-run figures a recording carries besides the arrays (`telemetry.stream`'s
    summary document): the scheduler's counters, the fault, the link statistics."""
    import json

    fault = loop.supervisor.fault
    try:
        link = json.dumps(transport.stats.to_dict(), default=str)
    except Exception:  # noqa: BLE001 - statistics are informative only
        link = "null"
    return {"deadline_misses": loop.scheduler.deadline_misses,
            "skipped_cycles": loop.scheduler.skipped_cycles, "free_run": loop.free_run,
            "period_ns": loop.period_ns, "fault_line": fault.line() if fault else "",
            "link_stats_json": link}


def _connect(args: argparse.Namespace, transport: Transport) -> int | None:
    """Open the link and check the rig (not yet armed; a latched fault cleared with
    --clear-fault); an exit status on failure."""
    try:
        info = transport.open(clear_fault=args.clear_fault)
    except TransportError as exc:
        transport.close()
        return fail(str(exc), exitcodes.TRANSPORT_ERROR)
    if info.status & STATUS_FAULTED:
        what = rig_faults.describe(info.fault_code)
        if not args.clear_fault:
            transport.close()
            return fail(f"{args.transport}: the rig is faulted at connect: {what}; not arming "
                        f"(--clear-fault clears it, once its cause is dealt with)",
                        exitcodes.TRANSPORT_ERROR)
        print(f"maglev-hil: the rig is faulted at connect: {what}; clearing it "
              f"(--clear-fault)", file=sys.stderr, flush=True)
    return None


class _Stop:
    """SIGINT/SIGTERM from the first moment of the main job: during start-up a request to
    stop before arming (`reason`); once the loop runs, the loop's stop request."""

    def __init__(self) -> None:
        self.reason = ""
        self.loop: ControlLoop | None = None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.loop is not None:
            self.loop.request_stop(name)  # later signals: the same request
        elif not self.reason:
            self.reason = name

    def hand_to(self, loop: ControlLoop) -> None:
        """From now on a signal stops the loop (one that came just before: at once)."""
        self.loop = loop
        if self.reason:
            loop.request_stop(self.reason)


def main(args: argparse.Namespace) -> int:
    """The main job; returns the exit status."""
    stop = _Stop()
    old_handlers = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(args, stop)
    finally:
        for s, h in old_handlers.items():
            signal.signal(s, h)


def _stopped_in_start_up(stop: _Stop) -> int:
    print(f"maglev-hil: stopped during start-up ({stop.reason}): nothing was armed, the coils "
          f"were never driven", file=sys.stderr, flush=True)
    return exitcodes.OK


def _run(args: argparse.Namespace, stop: _Stop) -> int:
    parts = _build(args)
    if isinstance(parts, int):
        return parts
    if stop.reason:
        return _stopped_in_start_up(stop)
    transport = parts.transport
    traits = transport.traits
    show = sys.stderr.isatty() if args.progress is None else args.progress
    # the logging process is forked before the link is opened and before any real-time step,
    # so it inherits neither; its start is not part of the loop's timing
    try:
        recorder = Recorder(parts.sinks, progress=ProgressSpec(args.duration,
                                                               sys.stderr.isatty())
                            if show else None, cpus=_logging_cpus(args, traits.free_run))
    except OSError as exc:  # no memory for the ring, no process for the logging (limits)
        return fail(f"the logging process could not start: {exc.strerror or exc}; nothing "
                    "was run", exitcodes.LOG_INCOMPLETE)
    if (status := _connect(args, transport)) is not None:
        recorder.close()
        return status
    supervisor = Supervisor(parts.sc, traits.watchdog_s, parts.period_s)
    loop = ControlLoop(transport, parts.estimator, parts.controller, supervisor, recorder.push,
                       parts.period_s, parts.n_slots, free_run=traits.free_run,
                       spin_ns=int(args.spin_us * 1e3), drive=not args.dry_run)
    rt: RealtimeSession | None = None
    preflight: dict[str, Any] | None = None
    armed = False
    try:
        if not stop.reason and args.rt and not traits.free_run:
            rt = setup_realtime(args.rt_priority, args.cpu, helper_tids=(recorder.pid,))
        if not stop.reason and not traits.free_run:
            # measured before arming: an armed rig wants commands
            preflight = _preflight(args.spin_us, traits.watchdog_s)
        if not stop.reason and not args.dry_run:
            # the safety limits against the rig's overvoltage limit
            warnings = transport.arm(max_command_v=max(abs(parts.sc.min_v),
                                                       abs(parts.sc.max_v)))
            armed = True
            for line in warnings:
                warn(line)
    except TransportError as exc:
        _abandon(rt, transport, recorder)
        return fail(str(exc), exitcodes.TRANSPORT_ERROR)
    if stop.reason and not armed:
        _abandon(rt, transport, recorder)
        return _stopped_in_start_up(stop)
    stop.hand_to(loop)
    try:
        result = loop.run()
    finally:
        # disarm and close at once: the real-time restore can take longer than the rig's
        # watchdog
        transport.close()
        if rt is not None:
            rt.restore()
        log = recorder.close(_extras(loop, transport))
    summary = report.build(args, parts, loop, result, supervisor, transport, log, rt,
                           preflight)
    report.emit(summary, args.json)
    return report.status(summary, supervisor, log, args, loop)


def _abandon(rt: RealtimeSession | None, transport: Transport, recorder: Recorder) -> None:
    """Undo start-up before the loop ran: real-time steps, the link (disarmed), the logging
    process."""
    if rt is not None:
        rt.restore()
    transport.close()
    recorder.close()


def _preflight(spin_us: float, watchdog_s: float) -> dict[str, Any] | None:
    """PREFLIGHT_S of measured wake-up latency before arming: one line on stderr, a warning
    if it exceeds half the rig's watchdog (see docs/realtime.md)."""
    try:
        from maglev_hil.realtime import preflight_latency, preflight_line, preflight_warning
    except ImportError:
        return None
    worst_s = preflight_latency(PREFLIGHT_S, spin_ns=int(spin_us * 1e3))
    warning = preflight_warning(worst_s, watchdog_s)
    line = preflight_line(worst_s, watchdog_s, PREFLIGHT_S)
    if warning:
        warn(line)
    else:
        print(line, file=sys.stderr, flush=True)
    return {"max_wake_latency_us": worst_s * 1e6, "window_s": PREFLIGHT_S,
            "rig_watchdog_ms": watchdog_s * 1e3, "could_drive_rig": warning is None,
            "warning": warning}
