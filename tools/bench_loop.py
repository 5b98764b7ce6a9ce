#!/usr/bin/env python3
"""Benchmark: the control loop against a bare CPython loop and cyclictest, under CPU load.

Three kinds of side take turns in `--rounds` interleaved rounds (this VM's stalls come in
bursts of seconds, so each side must see the same weather); the order rotates each round:

- loop NAME: the real main job (`python -m maglev_hil --transport virtual`, --rt at
  SCHED_FIFO --priority on --cpu) for each controller; its timing comes from its --log;
- bare loop: CPython alone, in its own process (no project code, no numpy, no threads):
  absolute deadlines on time.monotonic_ns, sleep until --spin-us before each deadline, then
  spin; ~15 us of busy work per cycle; skip-on-overrun as the loop's scheduler; SCHED_FIFO at
  the same priority on the same CPU, mlockall, gc off. Python's own limit on this machine;
- cyclictest (Debian's rt-tests) with the same period, priority and CPU. When it is
  missing the tool says so in one line and measures the other sides.

With `--load N`, N busy processes (pure CPU spinners) pinned to the CPUs other than --cpu
run through every round, for every side; they are started before the first round and
stopped after the last (whatever ends the run: an error, Ctrl-C, SIGTERM), never inside a
timed section.

For each side, per round and in total: the count of wake-ups later than 1 ms (wake latency
> 1000 us; for the loops such a wake-up also shows up as a deadline miss on the next cycle),
wake latency p50/p99/max, and for the loops period error p50/p99/max, compute p50/p99 and
deadline misses. Then a Markdown table and the verdict on the target: each controller's
count of late wake-ups at most 1.5 times the bare loop's (0 against 0 meets it; any against
0 does not). The target is set for --load 2; it is checked at any load. A loop run that a
safety fault ends early (exit 3: a stall under load can throw the disc out of its envelope)
counts with the cycles it ran; the fault is reported beside its figures.

With `--telemetry`, each loop also runs (in the same rounds) with `--record` and
`--rerun serve` (on 127.0.0.1), and with `--rerun connect` to a port where nothing listens;
each is compared with the same loop without telemetry: compute p50 may rise by at most 5 us,
and the median over rounds of its p99 period error and of its late wake-up count must stay
within the spread (at most the maximum) of the telemetry-off rounds (the mean and the
maximum are printed too: a stall burst hits one round); the recording and the server must
drop no block.

    python tools/bench_loop.py --load 2                  # 10,000 cycles per side, 20 rounds
    python tools/bench_loop.py --load 0 --cycles 30000 --json
    python tools/bench_loop.py --load 2 --telemetry --controller configs/controllers/ppi.yaml

Exit status: 0 when every check holds, 1 when one does not (or a side failed to run),
2 for a bad option.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from background_load import dead, start_load, stop_load

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ROOT / "configs" / "controllers"
PROG = "bench_loop"
LATE_US = 1000  # a wake-up later than this counts as late
TARGET_RATIO = 1.5  # loop's late wake-ups <= TARGET_RATIO * bare loop's
BARE_WORK_US = 15.0
LOAD_SETTLE_S = 0.5  # the busy processes start spinning before the first round
MAX_LOAD = 64

#: The busy process: dies with its parent (PR_SET_PDEATHSIG, SIGKILL), then spins.
#: The bare loop: argv = slots period_ns spin_ns work_ns priority cpu out_file.
#: Writes wake latency, interval and work time (int64 ns per executed cycle) to out_file,
#: prints one JSON line (cycles, misses, skipped, the real-time steps that failed).
BARE_LOOP = """\
import array, ctypes, gc, json, os, sys, time
slots, period, spin, work, prio, cpu = (int(a) for a in sys.argv[1:7])
failed = []
try:
    os.sched_setaffinity(0, {cpu})
except OSError as e:
    failed.append(f"affinity: {e}")
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
except OSError as e:
    failed.append(f"SCHED_FIFO: {e}")
if ctypes.CDLL(None, use_errno=True).mlockall(3) != 0:
    failed.append("mlockall")
wake_a = array.array("q", bytes(8 * slots))
int_a = array.array("q", bytes(8 * slots))
work_a = array.array("q", bytes(8 * slots))
gc.collect()
gc.disable()
clock, sleep = time.monotonic_ns, time.sleep
t0 = clock() + period
end = t0 + slots * period
d = t0
prev = 0
k = misses = skipped = 0
while d < end:
    now = clock()
    if now > d:
        s = -(-(now - d) // period)
        misses += 1
        if d + s * period >= end:
            skipped += (end - d) // period
            break
        skipped += s
        d += s * period
    rem = d - now
    if rem > spin:
        sleep((rem - spin) * 1e-9)
    now = clock()
    while now < d:
        now = clock()
    stop = now + work
    x = 0.0
    while clock() < stop:
        x = x * 0.5 + 1.0
    t_end = clock()
    wake_a[k] = now - d
    int_a[k] = now - prev if k else period
    work_a[k] = t_end - now
    prev = now
    d += period
    k += 1
gc.enable()
with open(sys.argv[7], "wb") as f:
    wake_a[:k].tofile(f)
    int_a[:k].tofile(f)
    work_a[:k].tofile(f)
print(json.dumps({"cycles": k, "misses": misses, "skipped": skipped, "failed": failed}))
"""


class BenchError(Exception):
    """A side could not be run: one line, exit 1."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        self.exit(2, f"{PROG}: error: {message}\n")


def _bad(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


# -- the busy processes ---------------------------------------------------------------------------

def check_load(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    if gone := dead(procs):
        raise BenchError(f"busy process(es) {', '.join(map(str, gone))} exited; "
                         "the load is not what was asked")


# -- the sides ------------------------------------------------------------------------------------

def telemetry_args(variant: str | None, tmp: Path) -> list[str]:
    """The main job's telemetry options for a variant (`TELEMETRY`): none, a recording and a
    loopback server, or a viewer URL where nothing listens."""
    if variant is None:
        return []
    if variant == "record+serve":
        return ["--record", str(tmp / "loop.rrd"), "--rerun", f"serve={_free_port()}"]
    if variant == "connect-nowhere":
        return ["--rerun", f"connect={_free_port()}"]
    raise ValueError(variant)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_loop(controller: Path, cycles: int, period_us: int, priority: int, cpu: int,
             spin_us: float | None, telemetry: str | None = None) -> dict[str, Any]:
    """The main job for `cycles` slots: its counters and raw timing arrays (us).

    The one place that knows how the loop is built and run and where its timing comes from
    (today: the main job in a subprocess, its timing record read back from its --log .npz).
    `telemetry`: a `TELEMETRY` variant, or None (no telemetry option).
    """
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "loop.npz"
        cmd = [sys.executable, "-m", "maglev_hil", "--transport", "virtual",
               "--controller", str(controller), "--duration", f"{cycles * period_us / 1e6}",
               "--rate-hz", f"{1e6 / period_us}", "--rt", "--rt-priority", str(priority),
               "--cpu", str(cpu), "--json", "--no-progress", "--log", str(log),
               # the loop's timing is measured, not the rig's safety: a host stall must not
               # end the run (with the default 5 ms watchdog it would, exit 3)
               "--rig-watchdog-ms", "250"]
        if spin_us is not None:
            cmd += ["--spin-us", str(spin_us)]
        cmd += telemetry_args(telemetry, Path(tmp))
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        # exit 3: a safety fault ended the run early (a stall under load can do that); its
        # timing up to the fault is in the log and counts, the fault is reported
        if proc.returncode not in (0, 3) or not log.is_file():
            last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise BenchError(f"loop {controller.stem} exited {proc.returncode}: {last}")
        summary = json.loads(proc.stdout)
        faults = [f.get("message", "?") for f in summary["safety"]["faults"]]
        with np.load(log) as d:
            raw = {"slots": d["slot"][d["flags"] == 1],
                   "wake_us": d["timing_wake_latency_ns"] / 1e3,
                   "interval_us": d["timing_interval_ns"][1:] / 1e3,
                   "compute_us": d["timing_compute_ns"] / 1e3,
                   "read_us": d["timing_read_ns"] / 1e3}
    t = summary["timing"]
    tel = summary.get("telemetry") or {}
    return {"raw": raw, "cycles": t["cycles"], "misses": t["deadline_misses"],
            "skipped": t["skipped_cycles"], "faults": faults,
            "rt_steps": summary.get("realtime", []),
            "telemetry": {"rows": tel.get("rows", 0), "blocks": tel.get("blocks", 0),
                          "dropped_blocks": tel.get("dropped_blocks", 0),
                          "close_s": tel.get("close_s")}}


def run_bare(cycles: int, period_us: int, priority: int, cpu: int,
             spin_us: float) -> dict[str, Any]:
    """The bare CPython loop for `cycles` slots, in its own interpreter (-I: no site path)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bare.bin"
        cmd = [sys.executable, "-I", "-c", BARE_LOOP, str(cycles), str(period_us * 1000),
               str(int(spin_us * 1000)), str(int(BARE_WORK_US * 1000)), str(priority),
               str(cpu), str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise BenchError(f"bare loop exited {proc.returncode}: {last}")
        info = json.loads(proc.stdout)
        a = np.fromfile(out, np.int64).reshape(3, info["cycles"])
    return {"raw": {"wake_us": a[0] / 1e3, "interval_us": a[1][1:] / 1e3,
                    "compute_us": a[2] / 1e3},
            "cycles": info["cycles"], "misses": info["misses"], "skipped": info["skipped"],
            "rt_failed": info["failed"]}


def run_cyclictest(exe: str, loops: int, period_us: int, priority: int,
                   cpu: int) -> dict[str, Any]:
    """One cyclictest run: its 1-us latency histogram, overflows and max."""
    hist_max = 10 * period_us
    cmd = [exe, "-m", "-q", "-t", "1", "-a", str(cpu), "-p", str(priority),
           "-i", str(period_us), "-l", str(loops), "-h", str(hist_max)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BenchError(f"cyclictest failed: {proc.stderr.strip()}")
    counts = np.zeros(hist_max + 1, np.int64)
    overflows = 0
    mx = None
    for line in proc.stdout.splitlines():
        if line.startswith("#"):
            if "Histogram Overflows" in line:
                overflows = int(line.split(":")[1].split()[0])
            elif "Max Latencies" in line:
                mx = int(line.split(":")[1].split()[0])
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            counts[int(parts[0])] += int(parts[1])
    if mx is None:
        nz = np.flatnonzero(counts)
        mx = int(nz[-1]) if nz.size else 0
    return {"counts": counts, "overflows": overflows, "max": float(mx),
            "command": " ".join(cmd)}


# -- summaries ------------------------------------------------------------------------------------

def _q(a: np.ndarray, keys: tuple[str, ...] = ("p50", "p99", "p999", "max")
       ) -> dict[str, float | None]:
    if a.size == 0:
        return dict.fromkeys(keys)
    v = dict(zip(("p50", "p99", "p999"), np.percentile(a, [50, 99, 99.9]).tolist(),
                 strict=True))
    v["max"] = float(a.max())
    return {k: v[k] for k in keys}


def timed_summary(parts: list[dict[str, Any]], period_us: int) -> dict[str, Any]:
    """A loop's or the bare loop's figures over several runs (their concatenated arrays)."""
    cat = {k: np.concatenate([p["raw"][k] for p in parts]) for k in parts[0]["raw"]
           if k != "slots"}
    out: dict[str, Any] = {
        "cycles": sum(p["cycles"] for p in parts),
        "late_wakeups": int(np.count_nonzero(cat["wake_us"] > LATE_US)),
        "wake_latency_us": _q(cat["wake_us"]),
        "period_error_us": _q(np.abs(cat["interval_us"] - period_us)),
        "compute_us": _q(cat["compute_us"], ("p50", "p99", "max")),
        "deadline_misses": sum(p["misses"] for p in parts),
        "skipped_cycles": sum(p["skipped"] for p in parts),
    }
    if "read_us" in cat:
        out["read_us"] = _q(cat["read_us"], ("p50", "p99", "max"))
    if "faults" in parts[0]:
        out["faults"] = [f for p in parts for f in p["faults"]]
    if "telemetry" in parts[0]:
        tel = [p["telemetry"] for p in parts]
        out["telemetry"] = {"blocks": sum(t["blocks"] for t in tel),
                            "dropped_blocks": sum(t["dropped_blocks"] for t in tel),
                            "max_close_s": max((t["close_s"] or 0.0) for t in tel)}
    if "slots" in parts[0]["raw"]:
        out["slots_strictly_increasing"] = all(
            bool(np.all(np.diff(p["raw"]["slots"]) >= 1)) for p in parts)
    return out


def cyclictest_summary(parts: list[dict[str, Any]], period_us: int) -> dict[str, Any]:
    """Percentiles of the summed 1-us histograms of several cyclictest runs."""
    counts = np.sum([p["counts"] for p in parts], axis=0)
    overflows = sum(p["overflows"] for p in parts)
    n = int(counts.sum()) + overflows
    cum = np.cumsum(counts)

    def pct(q: float) -> float:
        i = int(np.searchsorted(cum, q / 100.0 * n))
        return float(i) if i < counts.size else math.inf

    return {"cycles": n,
            "late_wakeups": int(counts[LATE_US + 1:].sum()) + overflows,
            "wake_latency_us": {"p50": pct(50), "p99": pct(99), "p999": pct(99.9),
                                "max": max(p["max"] for p in parts)},
            "overruns": int(counts[period_us + 1:].sum()) + overflows,
            "command": parts[0]["command"]}


def ratio_verdict(loop_late: int, bare_late: int) -> tuple[bool, str]:
    """The target: the loop's late wake-ups at most TARGET_RATIO x the bare loop's.
    0 against 0 meets it (ratio taken as 1); any against 0 does not."""
    if bare_late == 0:
        if loop_late == 0:
            return True, "0 vs 0 (taken as 1.0x)"
        return False, f"{loop_late} vs 0 (no late wake-up in the bare loop)"
    r = loop_late / bare_late
    return r <= TARGET_RATIO, f"{loop_late} vs {bare_late} = {r:.2f}x"


def _spread(vals: list[float | None]) -> dict[str, float | None]:
    v = [x for x in vals if x is not None]
    if not v:
        return {"min": None, "median": None, "mean": None, "max": None}
    return {"min": float(min(v)), "median": float(np.median(v)), "mean": float(np.mean(v)),
            "max": float(max(v))}


def telemetry_comparison(total: dict[str, Any], rounds: list[dict[str, Any]],
                         controllers: list[Path]) -> dict[str, Any]:
    """Each telemetry side against the same loop without telemetry, from the same rounds:
    the rise of compute p50 (totals), and the per-round p99 period error and late wake-up
    counts of the telemetry side (median) against the spread of the telemetry-off rounds."""
    out: dict[str, Any] = {}
    for c in controllers:
        off = f"loop {c.stem}"
        for v in TELEMETRY:
            on = off + TELEMETRY_SUFFIX[v]
            if on not in total:
                continue
            p99 = {n: _spread([r[n]["period_error_us"]["p99"] for r in rounds])
                   for n in (off, on)}
            late = {n: _spread([r[n]["late_wakeups"] for r in rounds]) for n in (off, on)}
            c_off, c_on = total[off]["compute_us"]["p50"], total[on]["compute_us"]["p50"]
            rise = None if c_off is None or c_on is None else c_on - c_off
            # the median over rounds (robust to the one round a VM stall burst hits: those
            # show in the max and the mean, printed too) within the off rounds' spread
            within = {k: (d[on]["median"] is not None and d[off]["max"] is not None
                          and d[on]["median"] <= d[off]["max"])
                      for k, d in (("p99", p99), ("late", late))}
            out[on] = {
                "off": off, "variant": v,
                "compute_p50_us": {"off": c_off, "on": c_on, "rise": rise},
                "p99_period_error_us_per_round": p99, "late_wakeups_per_round": late,
                "totals": {n: {"p99_period_error_us": total[n]["period_error_us"]["p99"],
                               "late_wakeups": total[n]["late_wakeups"]} for n in (off, on)},
                "telemetry": total[on].get("telemetry"),
                "checks": {
                    f"compute_p50_rise_le_{TELEMETRY_COMPUTE_P50_US:g}us":
                        rise is not None and rise <= TELEMETRY_COMPUTE_P50_US,
                    "p99_period_error_within_off_spread": within["p99"],
                    "late_wakeups_within_off_spread": within["late"],
                    **({"no_dropped_blocks": (total[on].get("telemetry") or {}).get(
                        "dropped_blocks") == 0} if v == "record+serve" else {}),
                },
            }
    return out


def _three(d: dict[str, float | None], prec: str) -> str:
    return (f"{_f(d['min'], '.0f')} / {_f(d['median'], prec)} / {_f(d['max'], '.0f')} "
            f"(mean {_f(d['mean'], prec)})")


def telemetry_table(load: int, comp: dict[str, Any]) -> str:
    """The telemetry comparison as a Markdown table."""
    rows = [f"| --load {load} | compute p50 off / on (rise) [us] | p99 period error per round "
            "[us], min / median / max: off; on | late wake-ups per round, min / median / max: "
            "off; on (totals off / on) | telemetry blocks dropped | checks |",
            "|---|---|---|---|---|---|"]
    for name, c in comp.items():
        cp, p99, late = (c["compute_p50_us"], c["p99_period_error_us_per_round"],
                         c["late_wakeups_per_round"])
        po, pn, lo, ln = p99[c["off"]], p99[name], late[c["off"]], late[name]
        tot = c["totals"]
        tel = c["telemetry"] or {}
        failed = [k for k, v in c["checks"].items() if not v]
        rows.append(
            f"| {name} | {_f(cp['off'], '.2f')} / {_f(cp['on'], '.2f')} "
            f"({_f(cp['rise'], '+.2f')}) | {_three(po, '.1f')}; {_three(pn, '.1f')} | "
            f"{_three(lo, '.2f')}; {_three(ln, '.2f')} "
            f"({tot[c['off']]['late_wakeups']} / {tot[name]['late_wakeups']}) | "
            f"{tel.get('dropped_blocks', 'n/a')} of {tel.get('blocks', 'n/a')} | "
            f"{'NOT met: ' + ', '.join(failed) if failed else 'all met'} |")
    return "\n".join(rows)


# -- printing -------------------------------------------------------------------------------------

def _f(v: float | None, prec: str) -> str:
    return "n/a" if v is None else ("inf" if math.isinf(v) else f"{v:{prec}}")


def side_line(name: str, s: dict[str, Any]) -> str:
    wl = s["wake_latency_us"]
    line = (f"{name:<24} cycles {s['cycles']:6d}   late>1ms {s['late_wakeups']:4d}   "
            f"latency p50/p99/max "
            f"{_f(wl['p50'], '.2f')}/{_f(wl['p99'], '.1f')}/{_f(wl['max'], '.0f')} us")
    if "period_error_us" in s:
        pe, cu = s["period_error_us"], s["compute_us"]
        line += (f"   period error p50/p99/max {_f(pe['p50'], '.2f')}/{_f(pe['p99'], '.1f')}"
                 f"/{_f(pe['max'], '.0f')} us   compute p50/p99 {_f(cu['p50'], '.1f')}/"
                 f"{_f(cu['p99'], '.1f')} us   misses {s['deadline_misses']}")
    if s.get("faults"):
        line += f"   FAULTED {len(s['faults'])}x ({s['faults'][0]})"
    return line


def markdown_table(load: int, sides: dict[str, dict[str, Any]]) -> str:
    rows = [f"| --load {load} | cycles | wake-ups > 1 ms | wake latency p50 / p99 / max [us] | "
            "period error p50 / p99 / max [us] | compute p50 / p99 [us] | deadline misses |",
            "|---|---|---|---|---|---|---|"]
    for name, s in sides.items():
        wl = s["wake_latency_us"]
        lat = f"{_f(wl['p50'], '.1f')} / {_f(wl['p99'], '.1f')} / {_f(wl['max'], '.0f')}"
        if "period_error_us" in s:
            pe, cu = s["period_error_us"], s["compute_us"]
            per = f"{_f(pe['p50'], '.2f')} / {_f(pe['p99'], '.1f')} / {_f(pe['max'], '.0f')}"
            comp = f"{_f(cu['p50'], '.1f')} / {_f(cu['p99'], '.1f')}"
            miss = f"{s['deadline_misses']} ({s['skipped_cycles']} skipped)"
            if s.get("faults"):
                miss += f", {len(s['faults'])} run(s) ended by a safety fault"
        else:
            per = comp = miss = "—"
        rows.append(f"| {name} | {s['cycles']} | {s['late_wakeups']} | {lat} | {per} | "
                    f"{comp} | {miss} |")
    return "\n".join(rows)


# -- main -----------------------------------------------------------------------------------------

def _parse(argv: list[str] | None) -> argparse.Namespace:
    ap = _Parser(prog=PROG, description=__doc__,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--load", type=int, default=0, metavar="N",
                    help="busy processes pinned to the CPUs other than --cpu (default 0)")
    ap.add_argument("--cycles", type=int, default=10_000,
                    help="cycles per side over all rounds (default 10,000)")
    ap.add_argument("--rounds", type=int, default=20,
                    help="slices the cycles are split into, the sides taking turns "
                         "(default 20: the VM's stalls come in bursts of seconds)")
    ap.add_argument("--period-us", type=int, default=1000)
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority (default 80)")
    ap.add_argument("--cpu", type=int, default=None,
                    help="the CPU of every timed side (default: the last one)")
    ap.add_argument("--controller", action="append", type=Path, default=None,
                    help="controller YAML (repeatable; default: ppi and ft_ppi_experiment)")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="spin before each deadline, for the loop and the bare loop "
                         "(default: the loop's own, 200)")
    ap.add_argument("--telemetry", action="store_true",
                    help="also run each loop with telemetry: --record and --rerun serve "
                         "(loopback), and --rerun connect to a port where nothing listens; "
                         "compared with the same loop without, round by round")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap.parse_args(argv)


def _check(args: argparse.Namespace, allowed: set[int]) -> str | None:
    if not 0 <= args.load <= MAX_LOAD:
        return f"--load: must be in 0..{MAX_LOAD}, got {args.load}"
    if args.rounds < 1:
        return f"--rounds: must be >= 1, got {args.rounds}"
    if args.cycles < args.rounds:
        return f"--cycles: must be >= --rounds ({args.rounds}), got {args.cycles}"
    if not 1 <= args.period_us <= 1_000_000:
        return f"--period-us: must be in 1..1000000, got {args.period_us}"
    if not 1 <= args.priority <= 99:
        return f"--priority: must be in 1..99, got {args.priority}"
    if args.cpu not in allowed:
        return (f"--cpu: CPU {args.cpu} is not in this process's CPU set "
                f"{{{', '.join(map(str, sorted(allowed)))}}}")
    if args.load and not allowed - {args.cpu}:
        return f"--load: no CPU other than {args.cpu} to put the busy processes on"
    if args.spin_us is not None and not (math.isfinite(args.spin_us) and args.spin_us >= 0):
        return f"--spin-us: must be a finite number >= 0, got {args.spin_us}"
    for c in args.controller:
        if not c.is_file():
            return f"--controller: {c}: no such file"
    return None


def _on_sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    allowed = set(os.sched_getaffinity(0))
    if args.cpu is None:
        args.cpu = max(allowed)
    args.controller = args.controller or [CONTROLLERS / "ppi.yaml",
                                          CONTROLLERS / "ft_ppi_experiment.yaml"]
    if (msg := _check(args, allowed)) is not None:
        return _bad(msg)
    spin_us = 200.0 if args.spin_us is None else args.spin_us
    exe = shutil.which("cyclictest")
    if exe is None:
        print(f"{PROG}: cyclictest not found (Debian: apt-get install rt-tests); "
              "measuring the other sides", file=sys.stderr)
    per = args.cycles // args.rounds
    others = allowed - {args.cpu}
    # Ctrl-C and SIGTERM end the run through the finally that stops the busy processes
    # (SIGINT explicitly: a shell starting us in the background sets it to ignored)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        rounds, sides = _measure(args, exe, per, spin_us, others)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; busy processes stopped", file=sys.stderr)
        return 130
    except BenchError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
    return _report(args, rounds, sides, per, spin_us, others)


def _side_names(args: argparse.Namespace, exe: str | None) -> list[str]:
    return ((["cyclictest"] if exe else []) + ["bare CPython loop"]
            + [f"loop {c.stem}{TELEMETRY_SUFFIX[v]}" for c in args.controller
               for v in ((None, *TELEMETRY) if args.telemetry else (None,))])


#: Telemetry variants of a loop side (--telemetry) and the suffix of their side's name.
TELEMETRY = ("record+serve", "connect-nowhere")
TELEMETRY_SUFFIX: dict[str | None, str] = {None: "", "record+serve": " +record+serve",
                                           "connect-nowhere": " +connect (no listener)"}
#: The telemetry target: compute p50 rises by at most this much over the same loop without.
TELEMETRY_COMPUTE_P50_US = 5.0


def _measure(args: argparse.Namespace, exe: str | None, per: int, spin_us: float,
             others: set[int]) -> tuple[list[dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """Every round of every side, with the busy processes running throughout."""
    names = _side_names(args, exe)
    ctrl = {f"loop {c.stem}{TELEMETRY_SUFFIX[v]}": (c, v) for c in args.controller
            for v in (None, *TELEMETRY)}
    parts: dict[str, list[dict[str, Any]]] = {n: [] for n in names}
    rounds: list[dict[str, Any]] = []
    load = start_load(args.load, others) if args.load else []
    try:
        if load:
            time.sleep(LOAD_SETTLE_S)
        for r in range(args.rounds):
            check_load(load)
            if not args.json:
                print(f"round {r + 1}/{args.rounds}", flush=True)
            this: dict[str, Any] = {}
            for i in range(len(names)):  # the order rotates: no side always goes first
                name = names[(r + i) % len(names)]
                if name == "cyclictest":
                    assert exe is not None
                    p = run_cyclictest(exe, per, args.period_us, args.priority, args.cpu)
                elif name in ctrl:
                    c, variant = ctrl[name]
                    p = run_loop(c, per, args.period_us, args.priority, args.cpu,
                                 args.spin_us, variant)
                else:
                    p = run_bare(per, args.period_us, args.priority, args.cpu, spin_us)
                parts[name].append(p)
            for name in names:
                s = (cyclictest_summary if name == "cyclictest" else timed_summary)(
                    [parts[name][-1]], args.period_us)
                this[name] = s
                if not args.json:
                    print("  " + side_line(name, s), flush=True)
            rounds.append(this)
        check_load(load)
    finally:
        stop_load(load)
    return rounds, parts


def _report(args: argparse.Namespace, rounds: list[dict[str, Any]],
            parts: dict[str, list[dict[str, Any]]], per: int, spin_us: float,
            others: set[int]) -> int:
    total = {n: (cyclictest_summary if n == "cyclictest" else timed_summary)(p, args.period_us)
             for n, p in parts.items()}
    ct = total.get("cyclictest")
    bare = total["bare CPython loop"]
    checks: dict[str, dict[str, bool | None]] = {}
    verdicts: dict[str, str] = {}
    for name, t in total.items():
        if not name.startswith("loop "):
            continue
        met, text = ratio_verdict(t["late_wakeups"], bare["late_wakeups"])
        verdicts[name] = text
        checks[name] = {
            "late_wakeups_le_1.5x_bare": met,
            "p99_period_error_le_cyclictest_p99": (
                None if ct is None else t["period_error_us"]["p99"]
                <= ct["wake_latency_us"]["p99"]),
            "misses_le_cyclictest_overruns": (
                None if ct is None else t["deadline_misses"] <= ct["overruns"]),
            "compute_p50_le_50us": (t["compute_us"]["p50"] or math.inf) <= 50.0,
            "every_miss_skipped_no_burst": bool(t["slots_strictly_increasing"]) and (
                t["deadline_misses"] == 0 or t["skipped_cycles"] >= t["deadline_misses"]),
        }
    ok = all(v is not False for c in checks.values() for v in c.values())
    bare_failed = sorted({f for p in parts["bare CPython loop"] for f in p["rt_failed"]})
    first_loop = next((p for n, p in parts.items() if n.startswith("loop ")), None)
    setup = {"load": args.load, "load_cpus": sorted(others) if args.load else [],
             "cpu": args.cpu, "priority": args.priority, "period_us": args.period_us,
             "spin_us": spin_us, "bare_work_us": BARE_WORK_US, "rounds": args.rounds,
             "cycles_per_round": per, "late_threshold_us": LATE_US,
             "bare_rt_failed": bare_failed,
             "loop_rt_steps": first_loop[0]["rt_steps"] if first_loop else []}
    comp = telemetry_comparison(total, rounds, args.controller) if args.telemetry else {}
    ok = ok and all(v for c in comp.values() for v in c["checks"].values())
    if args.json:
        print(json.dumps({"setup": setup, "total": total, "rounds": rounds, "checks": checks,
                          "target": verdicts, "telemetry": comp, "ok": ok},
                         default=_json_default))
        return 0 if ok else 1
    print()
    print(f"total: {per * args.rounds} slots per side asked, in {args.rounds} interleaved rounds "
          "(a run ended by a safety fault runs fewer cycles), "
          f"period {args.period_us} us, SCHED_FIFO {args.priority}, CPU {args.cpu}, "
          f"spin {spin_us:g} us, --load {args.load}"
          + (f" (busy on CPU {','.join(map(str, sorted(others)))})" if args.load else ""))
    if bare_failed:
        print(f"  bare loop real-time steps not permitted: {'; '.join(bare_failed)}")
    for name, s in total.items():
        print("  " + side_line(name, s))
    for name, c in checks.items():
        print(f"{name}:")
        for check, passed in c.items():
            mark = "n/a " if passed is None else ("ok  " if passed else "FAIL")
            print(f"  {mark} {check}")
    print()
    print(markdown_table(args.load, total))
    print()
    for name, text in verdicts.items():
        met = checks[name]["late_wakeups_le_1.5x_bare"]
        print(f"target{'' if args.load == 2 else ' (set for --load 2)'}: {name} late "
              f"wake-ups vs bare loop's: {text} -> {'met' if met else 'NOT met'} "
              f"(<= {TARGET_RATIO}x; cyclictest: "
              f"{'n/a' if ct is None else ct['late_wakeups']})")
    if comp:
        print()
        print("telemetry (each side against the same loop without telemetry, same rounds):")
        print(telemetry_table(args.load, comp))
    return 0 if ok else 1


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


if __name__ == "__main__":
    raise SystemExit(main())
