"""`maglev-hil rig`: a rig process, the rig model behind a real link, as its firmware runs.

The model of `maglev_hil.rig` on its own 1 kHz clock (`rig.process.RigLoop`), speaking the
wire protocol (`rig.endpoint`) on one port: a new pty pair (`--pty`, the path printed on
stdout for the host's `--port`), a pyserial port (`--port`), slcan adapters emulated on new
ptys (`--slcan-pty`, for the host's python-can ``slcan`` interface; `--hosts N` adapters on
one bus), or any python-can bus (`--interface`/`--channel`). Faults: the model's own
(`--inject KIND@N`) and the link's (`--drop`, `--corrupt`, ...: `rig.linkfaults`). On exit
(`--duration`, SIGINT or SIGTERM) the rig's summary (`--json`: one JSON object on stdout)
and its own record (`--log FILE.npz`: every cycle, every frame sent, every command received
while armed). The records are fixed-size rings, so the rig's memory stays bounded however
long it runs: with `--log` a writer thread takes every row out to the file's spill as it
comes (`rig.logwriter`); without, the rings keep the newest rows and count the rest
(`record` in the summary).

The fault drills' frame numbers (`--out-of-range`, `--silent`, `--kill-at`) count from the
rig's first accepted Arm, so "frame 3500" is 3.5 s into the armed run at 1 kHz however long
the host took to start; `--inject` counts the rig model's frames, as the main job's does.

`--qemu` runs the rig firmware of firmware/ on QEMU's emulated Cortex-M4 instead, with its
simulated rig (`rig.qemu`, docs/firmware.md).

Exit status: 0 the rig ran and stopped; 2 bad input (with --qemu also a missing toolchain);
4 the port could not be opened (or the C rig or QEMU failed).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from maglev_hil import exitcodes
from maglev_hil.argtypes import (
    bounded_int,
    config_file,
    config_help,
    finite_float,
    non_negative_float,
)
from maglev_hil.commands._common import fail
from maglev_hil.config import DEFAULT_PLANT, ConfigError, load_plant
from maglev_hil.link.codec import PROTOCOL_MAJOR, PROTOCOL_MINOR, RigCodec
from maglev_hil.link.watchdog import watchdog_ms_for
from maglev_hil.rig import Rig, parse_injections, rig_side
from maglev_hil.rig.endpoint import RigEndpoint
from maglev_hil.rig.linkfaults import FaultSpec, LinkFaults, parse_silent
from maglev_hil.rig.logwriter import LogWriter
from maglev_hil.rig.ports import CanBusPort, PortError, RigPort, SerialPort, SlcanPort
from maglev_hil.rig.process import DEFAULT_SPIN_NS, RigLoop
from maglev_hil.rig.rowring import RowRing

DESCRIPTION = ("Run an emulated rig for a host to drive. The rig model behind a serial "
               "port, a pty, an emulated slcan adapter or a CAN bus, on its own 1 kHz clock "
               "(docs/rig.md); or the rig firmware on QEMU's emulated Cortex-M4 (--qemu, "
               "docs/firmware.md).")
#: 4: the port could not be opened (or the C rig or QEMU failed).
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT, exitcodes.TRANSPORT_ERROR)

_probability = finite_float(lambda v: 0.0 <= v <= 1.0, "must be a probability in [0, 1]")


def _version(text: str) -> tuple[int, int]:
    try:
        major, minor = (int(x) for x in text.split("."))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MAJOR.MINOR, got {text[:20]!r}") from None
    if not (0 <= major <= 255 and 0 <= minor <= 255):
        raise argparse.ArgumentTypeError(f"must be 0..255.0..255, got {text[:20]!r}")
    return major, minor


def _silent(text: str) -> tuple[float, int]:
    try:
        return parse_silent(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", type=config_file("plant"), default=DEFAULT_PLANT,
                   metavar="CONFIG", help=config_help("the plant config", "plant",
                                                      default=DEFAULT_PLANT))
    g = p.add_argument_group("link (one of)")
    g.add_argument("--pty", action="store_true",
                   help="serial mapping on a new pty pair; prints the host's end on stdout")
    g.add_argument("--port", metavar="PORT", default=None,
                   help="serial mapping on a device path or pyserial URL")
    g.add_argument("--slcan-pty", action="store_true",
                   help="CAN mapping behind slcan adapters emulated on new ptys (for the "
                        "host's python-can 'slcan' interface); prints each pty on stdout")
    g.add_argument("--qemu", action="store_true",
                   help="the rig firmware of firmware/ on QEMU's Cortex-M4 (mps2-an386) with "
                        "its simulated rig (--plant's, in single precision), its UART on a "
                        "new pty; prints the "
                        "host's end on stdout (needs gcc-arm-none-eabi, "
                        "libnewlib-arm-none-eabi, qemu-system-arm; docs/firmware.md)")
    g.add_argument("--interface", metavar="I", default=None,
                   help="CAN mapping on a python-can bus of this interface (python-can's "
                        "config loader completes the rest)")
    g.add_argument("--channel", metavar="C", default=None, help="python-can channel")
    g.add_argument("--bitrate", metavar="B", type=bounded_int(1), default=None,
                   help="python-can bit rate")
    g.add_argument("--baud", metavar="B", type=bounded_int(1), default=921_600,
                   help="baud rate with --port (default: 921600)")
    g.add_argument("--node", metavar="N", type=bounded_int(0, 63), default=1,
                   help="CAN node id (default: 1)")
    g.add_argument("--hosts", metavar="N", type=bounded_int(1, 8), default=1,
                   help="slcan adapters on the emulated bus, one pty each (default: 1)")
    r = p.add_argument_group("rig")
    r.add_argument("--firmware", choices=("python", "c"), default="python",
                   help="the firmware's state machine: the Python rig model (default) or the "
                        "C one of firmware_protocol/c/ (built with gcc; --pty only, the plant "
                        "still the Python model's)")
    r.add_argument("--rate-hz", metavar="HZ", default=1000.0,
                   type=finite_float(lambda v: 1.0 <= v <= 10_000.0, "must be in [1, 10000]"),
                   help="frame rate (default: 1000)")
    r.add_argument("--duration", metavar="S", default=None,
                   type=finite_float(lambda v: v > 0.0, "must be > 0"),
                   help="stop after S seconds of rig time (default: at SIGINT/SIGTERM)")
    r.add_argument("--watchdog-ms", metavar="MS", type=bounded_int(2, 250), default=None,
                   help="the watchdog at start (default: 5 ms, or two periods if longer)")
    r.add_argument("--overvoltage-v", metavar="V", default=None,
                   type=finite_float(lambda v: 0.001 <= v <= 32.767,
                                     "must be in [0.001, 32.767] (the wire's 1 mV counts)"),
                   help="the firmware's overvoltage limit, reported in Status page 5: an "
                        "enabled command beyond V on either coil latches OVERVOLTAGE (the "
                        "rig faults, 0 V, session ended; SPEC.md §5). Default: none (page 5 "
                        "says none configured; the driver clamps to the plant's bounds)")
    r.add_argument("--seed", metavar="N", type=bounded_int(0), default=0,
                   help="sensor noise seed (default: 0)")
    r.add_argument("--noise-std", metavar="M", type=non_negative_float, default=None,
                   help="sensor noise std [m] (default: the plant config's)")
    r.add_argument("--boot-epoch", metavar="N", type=bounded_int(0, 0xFFFF),
                   default=int(time.time()) & 0xFFFF,
                   help="this boot's epoch, as a firmware keeps it in flash (default: the "
                        "clock's seconds mod 65536, new at every start)")
    r.add_argument("--protocol-version", metavar="MAJOR.MINOR", type=_version, default=None,
                   help="announce this version instead of this codebase's (a handshake drill: "
                        "hosts of another major are refused)")
    r.add_argument("--rt", action=argparse.BooleanOptionalAction, default=True,
                   help="real-time set-up where permitted, as the host's (SCHED_FIFO, CPU, "
                        "mlockall, timer slack, a CPU idle exit latency of 0; one rt: line "
                        "per step on stderr; the C rig and its plant too; default: --rt)")
    r.add_argument("--rt-priority", metavar="P", type=bounded_int(1, 99), default=70,
                   help="SCHED_FIFO priority with --rt (default: 70, below the host's 80)")
    r.add_argument("--cpu", metavar="N", type=bounded_int(0), default=None,
                   help="CPU with --rt (default: the first one this process may use, when "
                        "there are two or more: the host's loop takes the last)")
    r.add_argument("--spin-us", metavar="US", type=non_negative_float,
                   default=DEFAULT_SPIN_NS / 1e3,
                   help=f"spin this long before each deadline (default: {DEFAULT_SPIN_NS / 1e3:g})")
    f = p.add_argument_group(
        "fault injection", "the link's faults (--drop .. --kill-at) start at the rig's first "
        "accepted Arm: the handshake always gets through")
    f.add_argument("--inject", metavar="KIND@FRAME", action="append", default=[],
                   help="the rig model's injections (rig-side kinds of the main job's "
                        "--inject), e.g. stuck@500")
    f.add_argument("--out-of-range", metavar="FRAME", type=bounded_int(0), default=None,
                   help="from frame FRAME after the Arm on, the sensor reads beyond its range "
                        "(sent saturated, valid bit clear)")
    f.add_argument("--drop", metavar="P", type=_probability, default=0.0,
                   help="drop each unit sent (a frame) with probability P")
    f.add_argument("--corrupt", metavar="P", type=_probability, default=0.0,
                   help="corrupt each byte sent (CAN: each payload byte) with probability P")
    f.add_argument("--duplicate", metavar="P", type=_probability, default=0.0,
                   help="send each unit twice with probability P")
    f.add_argument("--reorder", metavar="P", type=_probability, default=0.0,
                   help="send each unit after the next one with probability P")
    f.add_argument("--delay", metavar="P", type=_probability, default=0.0,
                   help="delay each unit by --delay-ms with probability P")
    f.add_argument("--delay-ms", metavar="MS", type=non_negative_float, default=2.0,
                   help="the delay of --delay (default: 2 ms)")
    f.add_argument("--silent", metavar="MS@FRAME", type=_silent, default=None,
                   help="from frame FRAME after the Arm on, send nothing for MS milliseconds")
    f.add_argument("--kill-at", metavar="FRAME", type=bounded_int(0), default=None,
                   help="SIGKILL this rig process at frame FRAME after the Arm (no log, no "
                        "summary)")
    f.add_argument("--fault-seed", metavar="N", type=bounded_int(0), default=0,
                   help="seed of the link faults' random stream (default: 0)")
    o = p.add_argument_group("output")
    o.add_argument("--json", action="store_true", help="one JSON summary on stdout at exit")
    o.add_argument("--log", metavar="FILE", type=Path, default=None,
                   help="the rig's own record (.npz): cycles (rig_*), frames sent (tx_*), "
                        "commands received (rx_*)")


def _links(args: argparse.Namespace) -> list[str]:
    chosen = []
    if args.pty:
        chosen.append("--pty")
    if args.port is not None:
        chosen.append("--port")
    if args.slcan_pty:
        chosen.append("--slcan-pty")
    if args.qemu:
        chosen.append("--qemu")
    if args.interface is not None or args.channel is not None:
        chosen.append("--interface/--channel")
    return chosen


def _faults(args: argparse.Namespace) -> FaultSpec:
    silent_ms, silent_at = args.silent if args.silent is not None else (0.0, -1)
    return FaultSpec(drop=args.drop, corrupt=args.corrupt, duplicate=args.duplicate,
                     reorder=args.reorder, delay=args.delay, delay_ms=args.delay_ms,
                     silent_ms=silent_ms, silent_at=silent_at,
                     kill_at=-1 if args.kill_at is None else args.kill_at, seed=args.fault_seed)


def _open_port(args: argparse.Namespace, faults: LinkFaults) -> RigPort:
    if args.pty:
        return SerialPort(None, faults=faults)
    if args.port is not None:
        return SerialPort(args.port, args.baud, faults=faults)
    if args.slcan_pty:
        return SlcanPort(args.node, args.hosts, faults=faults)
    return CanBusPort({"interface": args.interface, "channel": args.channel,
                       "bitrate": args.bitrate}, args.node, faults=faults)


def _cpu(args: argparse.Namespace) -> int | None:
    """The rig's CPU: --cpu, else one that is not the host loop's (`realtime.rig_cpu`)."""
    from maglev_hil.realtime import rig_cpu

    return args.cpu if args.cpu is not None else rig_cpu()


def _say(line: str) -> None:
    print(f"maglev-hil rig: {line}", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    links = _links(args)
    if len(links) != 1:
        return fail("rig: give exactly one link: --pty, --port, --slcan-pty, --qemu or "
                    "--interface "
                    f"(got {', '.join(links) or 'none'})")
    if args.hosts != 1 and not args.slcan_pty:
        return fail("rig: --hosts applies to --slcan-pty only")
    try:
        pc = load_plant(args.plant)
        inject = rig_side(parse_injections(args.inject))
    except ConfigError as exc:
        return fail(str(exc))
    except ValueError as exc:
        return fail(f"--inject: {exc}")
    period_s = 1.0 / args.rate_hz
    watchdog_ms = args.watchdog_ms if args.watchdog_ms is not None else watchdog_ms_for(period_s)
    if args.qemu:
        return _qemu(args, pc, period_s, watchdog_ms)
    if args.firmware == "c":
        return _c_rig(args, period_s, watchdog_ms)
    major, minor = args.protocol_version or (PROTOCOL_MAJOR, PROTOCOL_MINOR)
    spec = _faults(args)
    faults = LinkFaults(spec)
    try:
        port = _open_port(args, faults)
    except PortError as exc:
        return fail(f"rig: {exc}", exitcodes.TRANSPORT_ERROR)
    rig = Rig(pc, period_s=period_s, seed=args.seed, noise_std_m=args.noise_std, inject=inject,
              watchdog_ms=watchdog_ms, boot_epoch=args.boot_epoch,
              overvoltage_v=args.overvoltage_v)
    endpoint = RigEndpoint(rig, RigCodec(major, minor, args.boot_epoch), log=_say,
                           errors=port.errors, set_session=port.set_session,
                           out_of_range_at=-1 if args.out_of_range is None
                           else args.out_of_range)
    loop = RigLoop(endpoint, port, period_s, spin_ns=int(args.spin_us * 1e3),
                   kill_at=spec.kill_at)
    rings = {"rig": rig.record, **endpoint.record.rings()}
    writer = None
    if args.log is not None:
        try:  # the file created now: a bad path fails before the run
            writer = LogWriter(args.log, rings)
        except OSError as exc:
            port.close()
            return fail(f"--log: {args.log}: {exc.strerror or exc}")
    for path in getattr(port, "paths", [port.path] if port.path else []):
        print(path, flush=True)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        loop.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rt = None
    try:
        if args.rt:  # the host's own set-up, its rt: lines on stderr (docs/realtime.md)
            from maglev_hil.realtime import setup_realtime

            rt = setup_realtime(args.rt_priority, _cpu(args))
        if writer is not None:  # after the set-up: the loop's priority and CPU (logwriter)
            writer.start()
        loop.run(args.duration)
    finally:
        if rt is not None:
            rt.restore()
        port.close()
        if writer is not None:
            writer.stop()  # the last rows taken (the summary counts them)
        for s, h in old.items():
            signal.signal(s, h)
    summary = _summary(args, rig, endpoint, loop, port, spec, rt)
    summary["record"] = _record_summary(rings, writer)
    if writer is not None:
        try:
            writer.finish({"summary_json": np.array(json.dumps(summary, default=_plain))})
        except OSError as exc:
            return fail(f"--log: {args.log}: {exc.strerror or exc}")
        print(f"maglev-hil rig: log written to {writer.path}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary, default=_plain, allow_nan=False), flush=True)
    return exitcodes.OK


def _c_rig(args: argparse.Namespace, period_s: float, watchdog_ms: int) -> int:
    """The C rig: its own harness, the Python plant (rig.c_rig)."""
    from maglev_hil.rig.c_rig import CRigError, run

    if not args.pty:
        return fail("rig: --firmware c runs on --pty only")
    unsupported = [flag for flag, on in (
        ("--inject", bool(args.inject)), ("--protocol-version", args.protocol_version),
        ("--out-of-range", args.out_of_range is not None),
        ("--drop/--corrupt/--duplicate/--reorder/--delay/--silent/--kill-at",
         _faults(args).any or args.kill_at is not None)) if on]
    if unsupported:
        return fail(f"rig: {unsupported[0]} is not offered by --firmware c (the Python rig "
                    "injects faults)")
    try:
        return run(args, period_s, watchdog_ms, _cpu(args) if args.rt else None)
    except CRigError as exc:
        return fail(f"rig: {exc}", exitcodes.TRANSPORT_ERROR)


def _qemu(args: argparse.Namespace, pc: Any, period_s: float, watchdog_ms: int) -> int:
    """The firmware on QEMU's Cortex-M4 (rig.qemu): its own rig, plant and clock."""
    from maglev_hil.rig.qemu import QemuError, run

    unsupported = [flag for flag, on in (
        ("--firmware c", args.firmware != "python"),
        ("--inject", bool(args.inject)),
        ("--protocol-version", args.protocol_version is not None),
        ("--out-of-range", args.out_of_range is not None), ("--log", args.log is not None),
        ("--json", args.json),
        ("--drop/--corrupt/--duplicate/--reorder/--delay/--silent/--kill-at",
         _faults(args).any or args.kill_at is not None)) if on]
    if unsupported:
        return fail(f"rig: {unsupported[0]} is not offered by --qemu (the Python rig injects "
                    "faults and writes the records)")
    cpu = args.cpu
    if args.rt and cpu is None:
        import os

        cpus = sorted(os.sched_getaffinity(0))
        cpu = cpus[0] if len(cpus) > 1 else None
    try:
        return run(period_s, watchdog_ms, args.boot_epoch, args.seed, pc, args.noise_std,
                   args.duration, args.rt_priority if args.rt else None, cpu, _say)
    except QemuError as exc:
        return fail(f"rig: {exc}", exc.status)
    except OSError as exc:
        return fail(f"rig: qemu-system-arm: {exc.strerror or exc}", exitcodes.TRANSPORT_ERROR)


def _summary(args: argparse.Namespace, rig: Rig, endpoint: RigEndpoint, loop: RigLoop,
             port: RigPort, spec: FaultSpec, rt: Any) -> dict[str, Any]:
    return {
        "rig": {**rig.summary(), "overvoltage_mv": rig.sm.overvoltage_mv},
        "link": {**endpoint.summary(), **port.summary()},
        "loop": {**loop.summary(), "rate_hz": args.rate_hz},
        "faults": spec.to_dict(),
        "inject": list(args.inject),
        "realtime": rt.to_dict() if rt is not None else [],
    }


def _record_summary(rings: dict[str, RowRing], writer: LogWriter | None) -> dict[str, Any]:
    """Rows per record (rig cycles, frames, commands not ignored) and those missing from
    what the rig keeps: with --log, rows the writer lost; without, rows outside the
    rings' windows."""
    out: dict[str, Any] = {"log": None, "rows": {p: r.n for p, r in rings.items()}}
    if writer is not None:
        report = writer.report()
        out.update(log=report["path"], dropped=report["lost"], error=report["error"])
    else:
        out.update(held={p: len(r) for p, r in rings.items()},
                   dropped={p: r.dropped for p, r in rings.items()})
    return out


def _plain(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
