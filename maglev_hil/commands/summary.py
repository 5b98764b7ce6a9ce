"""The main job's end-of-run summary: the JSON object, its human form and the exit status.

Every field of the JSON object is described in docs/json-summary.md.
"""

from __future__ import annotations

import json
import math
import os
import sys
from typing import Any

import numpy as np

from maglev_hil import __version__, exitcodes
from maglev_hil.metrics import record_metrics
from maglev_hil.telemetry import summary as telemetry_summary


def build(args: Any, parts: Any, loop: Any, result: Any, supervisor: Any, transport: Any,
          log: Any, rt: Any, preflight: dict[str, Any] | None) -> dict:
    """The summary of one run (plain JSON types only)."""
    fault = supervisor.fault
    rows = log.rows
    metrics = (record_metrics(rows, parts.pc.params, parts.pc.x0[0], parts.period_s)
               if rows is not None else None)
    tr = transport.report()  # the transport's side: settings, rig, final truth
    st = tr.settings
    x_final = tr.truth
    left = fault is not None and fault.kind.left_safe_region
    diverged = left or (x_final is not None and not math.isfinite(x_final[0]))
    stopped_by = loop.stop_reason if result.stopped_by == "signal" else result.stopped_by
    link_error = getattr(loop, "link_error", None)
    return {
        "version": __version__,
        "diverged": bool(diverged),
        "metrics": metrics,
        "timing": loop.timing.summary(result.deadline_misses, result.skipped_cycles,
                                      bool(st["free_run"])),
        "safety": {"faults": [fault.to_dict()] if fault is not None else [],
                   "slew_limited_cycles": supervisor.slew_limited,
                   "stale_frames": supervisor.stale_frames},
        "run": {
            "transport": args.transport, "controller": parts.cc.name,
            "controller_file": parts.cc.source, "plant_file": parts.pc.source,
            "safety_file": parts.sc.source, "duration_s": args.duration,
            "rate_hz": args.rate_hz, "seed": st["seed"],
            "noise_std_m": (parts.pc.sensor.noise_std_m
                            if st["noise_std_m"] is None else st["noise_std_m"]),
            "free_run": bool(st["free_run"]), "dry_run": args.dry_run,
            "rt": bool(args.rt and not st["free_run"]), "stopped_by": stopped_by,
            "slots": result.slots, "inject": list(args.inject),
            "link_error": None if link_error is None else str(link_error),
        },
        "log": {"file": None if args.log is None else str(args.log),
                "rows": log.pushed, "rows_written": getattr(log, "file_rows", None),
                "rows_lost": log.lost, "ring_full_drops": log.dropped,
                "error": log.error},
        "telemetry": telemetry_summary(getattr(log, "reports", []),
                                       getattr(log, "close_s", None)),
        "link": transport.stats.to_dict(),
        "rig": tr.rig,
        "realtime": rt.to_dict() if rt is not None else [],
        "preflight": preflight,
    }


def status(summary: dict, supervisor: Any, log: Any, args: Any, loop: Any) -> int:
    """The exit status, and the one line per problem on stderr: a fault outranks a link
    error, which outranks an incomplete record (all are reported)."""
    fault = supervisor.fault
    link_error = getattr(loop, "link_error", None)
    if fault is not None:
        _err(fault.line())
    if link_error is not None:
        _err(str(link_error))  # it names its link already ("serial /dev/pts/3: ...")
    if log.error is not None or log.lost:
        missing = (f"{log.lost} of {log.pushed + log.dropped} rows missing from the record"
                   if log.lost else "")
        _err("; ".join(x for x in (f"{_which(args, log.error)}: {log.error}" if log.error
                                   else "", missing) if x))
    if fault is not None:
        return exitcodes.SAFETY_FAULT
    if link_error is not None:
        return exitcodes.TRANSPORT_ERROR
    if log.error is not None or log.lost:
        return exitcodes.LOG_INCOMPLETE
    return exitcodes.OK


def _which(args: Any, error: str) -> str:
    """The option whose file an error line is about (--record's, else --log's)."""
    rec = getattr(args, "record", None)
    return "--record" if rec is not None and error.startswith(rec.target) else "--log"


def emit(summary: dict, as_json: bool) -> None:
    """Print the summary; a closed stdout (`| head`) loses the text, not the exit status."""
    text = (json.dumps(summary, allow_nan=False, default=_json_default) if as_json
            else human(summary))
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _err(msg: str) -> None:
    print(f"maglev-hil: error: {msg}", file=sys.stderr, flush=True)


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _fmt(v: Any, scale: float = 1.0, unit: str = "", prec: str = ".4g") -> str:
    return "n/a" if v is None else f"{v * scale:{prec}}{unit}"


def _residual_line(m: dict) -> str:
    """The residual's figures and their window, or why there are none."""
    w = m.get("residual_window_s")
    if w is None:
        why = ("never settled" if m.get("settling_time_s") is None
               else "settled too close to the end of the run")
        return f"  mean residual     n/a ({why})"
    return (f"  mean residual     {_fmt(m.get('mean_residual_m'), 1, ' m')}   "
            f"std {_fmt(m.get('std_residual_m'), 1, ' m')}   "
            f"(measured, {w[0]:.4g}..{w[1]:.4g} s)")


def _energy_line(m: dict) -> str:
    e = _fmt(m.get("energy_j"), 1, " J")
    if m.get("energy_j") is not None and m.get("trajectory_source") == "measured":
        e += "   (from the measured position: sensor noise can make it negative)"
    return f"  energy            {e}"


def _stall_line(rig: dict | None, t: dict) -> str | None:
    """What the host's stalls meant for the rig: counted by a virtual rig that observes,
    or the worst wake-up against a real rig's watchdog."""
    if not rig or rig.get("watchdog") != "observe":
        return None
    stalls = rig.get("host_stalls") or {}
    if stalls.get("message"):
        return f"  host stalls       {stalls['message']}"
    return (f"  host stalls       none longer than the rig's {rig['watchdog_ms']} ms watchdog"
            if t["cycles"] else None)


def human(s: dict) -> str:
    """The summary as a few aligned lines."""
    r, t, m, lg = s["run"], s["timing"], s["metrics"] or {}, s["log"]
    pe, cu, wl = t["period_error_us"], t["compute_us"], t["wake_latency_us"]
    faults = s["safety"]["faults"]
    lines = [
        f"{r['controller']} on {r['transport']} at {r['rate_hz']:g} Hz, {t['cycles']} cycles "
        f"({r['stopped_by']}){', free-run' if r['free_run'] else ''}"
        f"{', dry run' if r['dry_run'] else ''}",
        f"  settling time     {_fmt(m.get('settling_time_s'), 1, ' s')}",
        _residual_line(m),
        _energy_line(m),
        f"  period error [us] p50 {_fmt(pe['p50'])}  p99 {_fmt(pe['p99'])}  "
        f"p99.9 {_fmt(pe['p999'])}  max {_fmt(pe['max'])}",
        f"  wake-up [us]      p50 {_fmt(wl['p50'])}  p99 {_fmt(wl['p99'])}  "
        f"max {_fmt(wl['max'])}   (later than the deadline)",
        f"  compute [us]      p50 {_fmt(cu['p50'])}  p99 {_fmt(cu['p99'])}  "
        f"max {_fmt(cu['max'])}",
        f"  deadline misses   {t['deadline_misses']} (skipped cycles {t['skipped_cycles']})",
    ]
    if (stall := _stall_line(s.get("rig"), t)) is not None:
        lines.append(stall)
    lines.append(f"  safety            {faults[0]['message'] if faults else 'no fault'}")
    if lg["file"] is not None:
        done = "not complete" if lg["error"] or lg["rows_lost"] else "written"
        lines.append(f"  log               {lg['file']} ({lg['rows']} rows, {done})")
    for o in (s.get("telemetry") or {}).get("outputs", []):
        state = (f"{o['dropped_blocks']} of {o['blocks']} blocks dropped ({o['status']})"
                 if o["dropped_blocks"] or o["status"] != "ok" else f"{o['rows']} rows")
        lines.append(f"  telemetry         {o['output']} {o['target']}: {state}")
    return "\n".join(lines)
