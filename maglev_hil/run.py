"""The main job, ``maglev-hil --transport NAME``: the closed loop on a rig, then a summary.

Sequence: load and validate the configs; build estimator, controller, supervisor and
transport; connect (version and status check); arm (skipped with --dry-run); optional
real-time set-up; the fixed-rate loop; the safe command, disarm, close; flush the log; print
a summary (or one JSON object on stdout with --json). `run_main(args)` returns the exit
status (maglev_hil.exitcodes) and never calls sys.exit; every error a user can cause ends in
one line on stderr. SIGINT/SIGTERM stop the loop after the current cycle: safe command, log
flushed, transport closed, exit 0.

The entry point is `maglev_hil.cli` (``maglev-hil`` / ``python -m maglev_hil``): it adds
--plant and --controller (``cli.add_config_arguments``) and this module's options
(`add_run_arguments`), then calls `run_main`.

The progress line is printed by a small daemon thread at <= 5 Hz, never by the loop: the loop
only stores its latest values every few cycles (plain attribute stores), so neither the
formatting nor a blocking stderr write (a full pipe) can stall a cycle. By default it is shown
only when stderr is a terminal (--progress forces it, --no-progress silences it). It never
touches stdout, so --json stays one object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from maglev_hil import exitcodes
from maglev_hil.config import ConfigError, load_controller, load_plant
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.logging_sink import COLUMNS, FLAG_FRAME, MemorySink, Recorder, Sink, sink_for_path
from maglev_hil.loop import DEFAULT_SPIN_NS, Controller, ControlLoop
from maglev_hil.metrics import compute_metrics
from maglev_hil.plant import coil_force
from maglev_hil.realtime import RealtimeSession, setup_realtime
from maglev_hil.safety import DEFAULT_SAFETY, FaultKind, Supervisor, load_safety
from maglev_hil.transport import (
    BACKENDS,
    TransportError,
    TransportOptions,
    UnknownTransportError,
    create_transport,
)

PROG = "maglev-hil"
#: Injections the run applies to the controller; the rest go to the (virtual) transport.
CONTROLLER_INJECTIONS = ("controller-nan", "controller-blowup")


def add_run_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The main job's options. The caller (the CLI) adds --plant and --controller
    (`cli.add_config_arguments`); `run_main` reads them as `args.plant`, `args.controller`."""
    g = parser.add_argument_group("closed-loop run")
    g.add_argument("--transport", metavar="NAME",
                   help=f"the rig link: {', '.join(sorted(BACKENDS))}")
    g.add_argument("--safety", metavar="FILE", type=Path, default=DEFAULT_SAFETY,
                   help="safety limits YAML (default: configs/safety/default.yaml)")
    g.add_argument("--duration", metavar="S", type=float, default=10.0,
                   help="run length in seconds (default: 10)")
    g.add_argument("--rate-hz", metavar="HZ", type=float, default=1000.0,
                   help="loop rate; the controller is discretized at 1/rate (default: 1000)")
    g.add_argument("--noise-std", metavar="M", type=float, default=None,
                   help="virtual sensor noise std [m] (default: the plant config's)")
    g.add_argument("--seed", metavar="N", type=int, default=0,
                   help="virtual sensor noise seed (default: 0, as `simulate`)")
    g.add_argument("--rt", action=argparse.BooleanOptionalAction, default=True,
                   help="real-time set-up where permitted: SCHED_FIFO, CPU affinity, mlockall, "
                        "timer slack, gc frozen and off; each step reports done / not "
                        "permitted and the run goes on without it (default: --rt; ignored "
                        "with --free-run, which must not hog a CPU at RT priority)")
    g.add_argument("--rt-priority", metavar="P", type=int, default=80,
                   help="SCHED_FIFO priority with --rt (default: 80)")
    g.add_argument("--cpu", metavar="N", type=int, default=None,
                   help="CPU to pin the loop to with --rt (default: the last one)")
    g.add_argument("--spin-us", metavar="US", type=float, default=DEFAULT_SPIN_NS / 1e3,
                   help="spin this long before each deadline instead of sleeping "
                        f"(default: {DEFAULT_SPIN_NS / 1e3:g})")
    g.add_argument("--model-latency", action="store_true",
                   help="virtual transport: a command changes the coil voltage when it is "
                        "written, so the host's read and compute time delay it as on a rig "
                        "(default: from the sample instant of the frame it answers, the "
                        "simulator's zero-order hold)")
    g.add_argument("--free-run", action="store_true",
                   help="virtual transport only: advance the plant one period per cycle, "
                        "as fast as possible (tests, batch work)")
    g.add_argument("--dry-run", action="store_true",
                   help="read and check the sensors without arming or driving the coils")
    g.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout instead of the summary")
    g.add_argument("--log", metavar="FILE", type=Path, default=None,
                   help="write every cycle's record to FILE (.npz or .csv) when the run ends")
    g.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="live progress line on stderr (default: when stderr is a terminal)")
    g.add_argument("--inject", metavar="KIND@FRAME", action="append", default=[],
                   help="fault injection for drills and tests: sensor-nan, stuck, silence, "
                        "rig-fault, knock (virtual transport), controller-nan, "
                        "controller-blowup; e.g. --inject stuck@500")
    return parser


class _InjectedController:
    """Wraps a controller to misbehave from a given cycle on (commissioning drills)."""

    def __init__(self, inner: Controller, kind: str, at: int) -> None:
        self.inner, self.at, self.k = inner, at, 0
        self.value = math.nan if kind == "controller-nan" else 1e6

    def update(self, x1: float, x2: float) -> float:
        u = self.inner.update(x1, x2)
        self.k += 1
        return self.value if self.k > self.at else u


def _err(msg: str) -> None:
    print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)


class _Progress:
    """The live progress line, printed by its own daemon thread at most every 0.2 s.

    It reads the loop's latest stored values (plain attributes; a torn read only shows a
    slightly inconsistent line) and the scheduler's counters; the loop never calls it.
    """

    INTERVAL_S = 0.2  # 5 Hz

    def __init__(self, loop: ControlLoop, duration_s: float, tty: bool) -> None:
        self.loop = loop
        self.duration_s = duration_s
        self.tty = tty
        self.shown = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="maglev-progress", daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def thread_ids(self) -> tuple[int, ...]:
        """The thread's kernel id (moved off the loop's CPU with the recorder's)."""
        tid = self._thread.native_id
        return () if tid is None else (tid,)

    def _run(self) -> None:
        last = -1
        while not self._stop.wait(self.INTERVAL_S):
            lp = self.loop
            cycle = lp.cycle
            if cycle == last:  # nothing new (before the first stored cycle, or stalled)
                continue
            last = cycle
            s = lp.scheduler
            line = (f"t {lp.last_t_s:6.2f}/{self.duration_s:g} s  cycles {cycle:7d}  "
                    f"misses {s.deadline_misses}  skipped {s.skipped_cycles}  "
                    f"x1 {lp.last_y * 1e3:+8.4f} mm  u {lp.last_u:+7.4f} V")
            try:
                sys.stderr.write(("\r" + line) if self.tty else (line + "\n"))
                sys.stderr.flush()
            except (OSError, ValueError):  # stderr closed or gone: stop showing progress
                return
            self.shown = True

    def end(self) -> None:
        """Stop the thread (after its current line) and end the line on a terminal."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self.shown and self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


#: At most this many slots per run: the timing record is preallocated per slot (36 bytes each,
#: locked in memory under --rt), so 1e7 slots (2.8 h at 1 kHz) cost 360 MB.
MAX_SLOTS = 10_000_000
MAX_RATE_HZ = 1e6


def _check_args(args: argparse.Namespace) -> str | None:
    if args.transport is None:
        return f"--transport is required (available: {', '.join(sorted(BACKENDS))})"
    if not (args.duration > 0.0 and math.isfinite(args.duration)):
        return f"--duration: must be > 0, got {args.duration}"
    if not (args.rate_hz > 0.0 and math.isfinite(args.rate_hz)):
        return f"--rate-hz: must be > 0, got {args.rate_hz}"
    if args.rate_hz > MAX_RATE_HZ:
        return f"--rate-hz: at most {MAX_RATE_HZ:g} Hz, got {args.rate_hz:g}"
    if args.duration * args.rate_hz > MAX_SLOTS:
        return (f"--duration: {args.duration:g} s at {args.rate_hz:g} Hz is more than "
                f"{MAX_SLOTS:,} cycles (split a longer run into several)")
    if args.noise_std is not None and not (args.noise_std >= 0.0
                                           and math.isfinite(args.noise_std)):
        return f"--noise-std: must be >= 0, got {args.noise_std}"
    if args.seed < 0:
        return f"--seed: must be >= 0, got {args.seed}"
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
    if not (args.spin_us >= 0.0 and math.isfinite(args.spin_us)):
        return f"--spin-us: must be a finite number >= 0, got {args.spin_us}"
    return None


def _metrics(rows: np.ndarray, pc: Any, period_s: float) -> dict[str, Any] | None:
    """The paper's metrics of the cycles that used a frame (None if there were none)."""
    col = {c: i for i, c in enumerate(COLUMNS)}
    sel = (rows[:, col["flags"]].astype(int) & FLAG_FRAME) != 0 if rows.size else []
    r = rows[sel]
    if r.shape[0] == 0:
        return None
    t = r[:, col["t_s"]]
    y = r[:, col["y_m"]]
    x1t = r[:, col["x1_true_m"]]
    u = r[:, col["u_cmd_v"]]
    have_truth = bool(np.all(np.isfinite(x1t)))
    f_u = coil_force(x1t if have_truth else y, u, pc.params)
    # a 10 s run's last sample is at 10 s - T: it covers the paper's 8..10 s window
    w1 = min(10.0, float(t[-1])) if t[-1] >= 10.0 - 1.5 * period_s else 10.0
    try:
        m = compute_metrics(t, x1t if have_truth else None, y, f_u, window=(8.0, w1),
                            x1_0=None if have_truth else pc.x0[0])
    except ValueError:
        return None
    return m.to_dict()


def run_main(args: argparse.Namespace) -> int:
    """The main job; returns the exit status."""
    if (msg := _check_args(args)) is not None:
        _err(msg)
        return exitcodes.BAD_INPUT
    try:
        pc = load_plant(args.plant)
        cc = load_controller(args.controller)
        sc = load_safety(args.safety)
    except ConfigError as exc:
        _err(str(exc))
        return exitcodes.BAD_INPUT
    period_s = 1.0 / args.rate_hz
    n_slots = int(round(args.duration * args.rate_hz))
    if n_slots < 1:
        _err(f"--duration {args.duration} s is shorter than one period")
        return exitcodes.BAD_INPUT
    ctrl_inject = [s for s in args.inject if s.partition("@")[0] in CONTROLLER_INJECTIONS]
    tr_inject = tuple(s for s in args.inject if s not in ctrl_inject)
    try:
        controller: Controller = build_controller(cc, pc, period_s=period_s)
        estimator = build_estimator(cc, pc, period_s=period_s, noise_std_m=args.noise_std)
        for spec in ctrl_inject:
            kind, _, at = spec.partition("@")
            if not at.isdigit():
                raise ValueError(f"bad injection {spec!r}: expected {kind}@FRAME")
            controller = _InjectedController(controller, kind, int(at))
        transport = create_transport(args.transport, TransportOptions(
            period_s=period_s, plant=pc, seed=args.seed, noise_std_m=args.noise_std,
            free_run=args.free_run, inject=tr_inject, model_latency=args.model_latency))
    except (UnknownTransportError, ValueError) as exc:
        _err(str(exc))
        return exitcodes.BAD_INPUT
    except TransportError as exc:
        _err(str(exc))
        return exitcodes.TRANSPORT_ERROR
    memory = MemorySink()
    sinks: list[Sink] = [memory]
    if args.log is not None:
        try:
            sinks.append(sink_for_path(args.log))
        except (ValueError, OSError) as exc:
            _err(f"--log: {exc}" if isinstance(exc, ValueError) else
                 f"--log: {args.log}: {exc.strerror}")
            return exitcodes.BAD_INPUT

    # -- connect, check, arm -------------------------------------------------------------------
    try:
        info = transport.open()
        if info.status & 0x02:
            transport.close()
            _err(f"{args.transport}: rig reports a fault at connect (code "
                 f"0x{info.fault_code:02x}); not arming")
            return exitcodes.TRANSPORT_ERROR
        if not args.dry_run:
            transport.arm()
    except TransportError as exc:
        transport.close()
        _err(str(exc))
        return exitcodes.TRANSPORT_ERROR

    recorder = Recorder(sinks)  # its writer thread starts before the RT set-up: normal policy
    supervisor = Supervisor(sc)
    tty = sys.stderr.isatty()
    show = tty if args.progress is None else args.progress
    # the loop stores its latest values 20 times a second of run time for the progress line
    loop = ControlLoop(transport, estimator, controller, supervisor, recorder, period_s,
                       n_slots, free_run=args.free_run, spin_ns=int(args.spin_us * 1e3),
                       drive=not args.dry_run, status_every=max(1, int(args.rate_hz / 20)))
    progress = _Progress(loop, args.duration, tty) if show else None
    if progress is not None:
        progress.start()  # like the writer thread: before the RT set-up, normal policy
    helper_tids = recorder.thread_ids + (progress.thread_ids if progress is not None else ())

    def on_signal(signum: int, frame: FrameType | None) -> None:
        loop.request_stop(signal.Signals(signum).name)

    old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rt: RealtimeSession | None = None
    old_switch = sys.getswitchinterval()
    try:
        if args.rt and not args.free_run:
            rt = setup_realtime(args.rt_priority, args.cpu, helper_tids=helper_tids)
        # a thread that wants the GIL waits at most this long for the loop to let it go,
        # and the loop as long for the writer
        sys.setswitchinterval(1e-4)
        result = loop.run()
    finally:
        sys.setswitchinterval(old_switch)
        if rt is not None:
            rt.restore()
        transport.close()
        if progress is not None:
            progress.end()
        log_error: BaseException | None = None
        try:
            recorder.close(loop.timing.arrays())
        except Exception as exc:  # noqa: BLE001 - reported in one line below
            log_error = exc
        for s, h in old_handlers.items():
            signal.signal(s, h)

    fault = supervisor.fault
    metrics = _metrics(memory.array(), pc, period_s)
    x1_final = transport.truth()
    diverged = (fault is not None and fault.kind is FaultKind.ENVELOPE) or (
        x1_final is not None and not math.isfinite(x1_final[0]))
    timing = loop.timing.summary(result.deadline_misses, result.skipped_cycles, args.free_run)
    summary: dict[str, Any] = {
        "diverged": bool(diverged),
        "metrics": metrics,
        "timing": timing,
        "safety": {"faults": [fault.to_dict()] if fault is not None else [],
                   "slew_limited_cycles": supervisor.slew_limited,
                   "stale_frames": supervisor.stale_frames},
        "run": {
            "transport": args.transport, "controller": cc.name, "controller_file": cc.source,
            "plant_file": pc.source, "safety_file": sc.source, "duration_s": args.duration,
            "rate_hz": args.rate_hz, "seed": args.seed,
            "noise_std_m": (pc.sensor.noise_std_m if args.noise_std is None
                            else args.noise_std),
            "free_run": args.free_run, "dry_run": args.dry_run,
            "rt": bool(args.rt and not args.free_run),
            "stopped_by": result.stopped_by if result.stopped_by != "signal"
            else loop.stop_reason, "slots": result.slots,
            "log_file": str(args.log) if args.log is not None else None,
            "log_rows_dropped": recorder.dropped,
        },
        "link": transport.stats.to_dict(),
        "realtime": rt.to_dict() if rt is not None else [],
    }
    if args.json:
        print(json.dumps(summary, allow_nan=False, default=_json_default))
    else:
        _print_summary(summary)
    # a safety fault outranks a log that could not be written: both are reported (one line
    # each), the status is the fault's
    if fault is not None:
        _err(fault.line())
    if log_error is not None:
        _err(f"--log: {args.log}: {log_error}")
    if fault is not None:
        return exitcodes.SAFETY_FAULT
    if log_error is not None:
        return exitcodes.BAD_INPUT
    return exitcodes.OK


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _fmt(v: Any, scale: float = 1.0, unit: str = "", prec: str = ".4g") -> str:
    return "n/a" if v is None else f"{v * scale:{prec}}{unit}"


def _print_summary(s: dict[str, Any]) -> None:
    r, t, m = s["run"], s["timing"], s["metrics"] or {}
    print(f"{r['controller']} on {r['transport']} at {r['rate_hz']:g} Hz, "
          f"{t['cycles']} cycles ({r['stopped_by']})"
          f"{', free-run' if r['free_run'] else ''}{', dry run' if r['dry_run'] else ''}")
    print(f"  settling time     {_fmt(m.get('settling_time_s'), 1, ' s')}")
    print(f"  mean residual     {_fmt(m.get('mean_residual_m'), 1, ' m')}   "
          f"std {_fmt(m.get('std_residual_m'), 1, ' m')}   (measured, 8..10 s)")
    print(f"  energy            {_fmt(m.get('energy_j'), 1, ' J')}")
    pe, cu = t["period_error_us"], t["compute_us"]
    print(f"  period error [us] p50 {_fmt(pe['p50'])}  p99 {_fmt(pe['p99'])}  "
          f"p99.9 {_fmt(pe['p999'])}  max {_fmt(pe['max'])}")
    print(f"  compute [us]      p50 {_fmt(cu['p50'])}  p99 {_fmt(cu['p99'])}  "
          f"max {_fmt(cu['max'])}")
    print(f"  deadline misses   {t['deadline_misses']} (skipped cycles "
          f"{t['skipped_cycles']})")
    faults = s["safety"]["faults"]
    print(f"  safety            {faults[0]['message'] if faults else 'no fault'}")


if __name__ == "__main__":  # the entry point is maglev_hil.cli; say so instead of doing nothing
    print(f"{PROG}: error: run the main job as `python -m maglev_hil` or `{PROG}`",
          file=sys.stderr)
    raise SystemExit(exitcodes.BAD_INPUT)
