#!/usr/bin/env python3
"""Benchmark: the full control loop on the virtual transport against cyclictest, in one run.

For each controller, runs the real main job (`python -m maglev_hil --transport virtual`,
real time, SCHED_FIFO at --priority, pinned to --cpu) for N cycles, then cyclictest (Debian's
rt-tests) with the same period, priority and CPU for N loops. Prints both distributions, their
ratio, the loop's compute time, and deadline misses against cyclictest's overruns (latency
samples longer than one period). cyclictest's p50/p99/p99.9 come from its 1-us histogram.

    python tools/bench_loop.py                 # 10,000 cycles, ppi and ft_ppi_experiment
    python tools/bench_loop.py --cycles 60000 --json

cyclictest is installed with apt-get if missing and we are root; otherwise the tool says how.
Exit status: 0 when every must-show holds, 1 when one does not, 2 when cyclictest is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ROOT / "configs" / "controllers"


def ensure_cyclictest() -> str | None:
    path = shutil.which("cyclictest")
    if path or os.geteuid() != 0:
        return path
    print("bench: cyclictest not found; installing rt-tests with apt-get", file=sys.stderr)
    subprocess.run(["apt-get", "install", "-y", "rt-tests"], check=False,
                   stdout=subprocess.DEVNULL, env={**os.environ,
                                                  "DEBIAN_FRONTEND": "noninteractive"})
    return shutil.which("cyclictest")


def run_loop(controller: Path, cycles: int, period_us: int, priority: int,
             cpu: int, spin_us: float | None = None) -> dict[str, Any]:
    """The main job for `cycles` periods: its JSON summary and its raw timing arrays."""
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "loop.npz"
        cmd = [sys.executable, "-m", "maglev_hil", "--transport", "virtual",
               "--controller", str(controller), "--duration", f"{cycles * period_us / 1e6}",
               "--rate-hz", f"{1e6 / period_us}", "--rt", "--rt-priority", str(priority),
               "--cpu", str(cpu), "--json", "--no-progress", "--log", str(log)]
        if spin_us is not None:
            cmd += ["--spin-us", str(spin_us)]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if proc.returncode != 0:
            raise SystemExit(f"bench: loop run failed ({proc.returncode}): {proc.stderr}")
        out = json.loads(proc.stdout)
        with np.load(log) as d:
            out["raw"] = {
                "slots": d["slot"][d["flags"] == 1],
                "interval_us": d["timing_interval_ns"][1:] / 1e3,
                "wake_us": d["timing_wake_latency_ns"] / 1e3,
                "compute_us": d["timing_compute_ns"] / 1e3,
                "read_us": d["timing_read_ns"] / 1e3,
            }
    return out


def run_cyclictest(exe: str, loops: int, period_us: int, priority: int,
                   cpu: int) -> dict[str, Any]:
    hist_max = 10 * period_us
    cmd = [exe, "-m", "-q", "-t", "1", "-a", str(cpu), "-p", str(priority),
           "-i", str(period_us), "-l", str(loops), "-h", str(hist_max)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bench: cyclictest failed: {proc.stderr.strip()}")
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
    n = int(counts.sum()) + overflows

    def pct(q: float) -> float:
        target = q / 100.0 * n
        c = np.cumsum(counts)
        i = int(np.searchsorted(c, target))
        return float(i) if i <= hist_max else float("inf")

    bins = np.arange(hist_max + 1)
    return {"counts": counts, "overflows": overflows,
            "max": float(mx) if mx is not None else float(bins[counts > 0].max()),
            "command": " ".join(cmd)}


def cyclictest_summary(parts: list[dict[str, Any]], period_us: int) -> dict[str, Any]:
    """Percentiles of the summed 1-us histograms of several cyclictest runs."""
    counts = np.sum([p["counts"] for p in parts], axis=0)
    overflows = sum(p["overflows"] for p in parts)
    n = int(counts.sum()) + overflows
    cum = np.cumsum(counts)

    def pct(q: float) -> float:
        i = int(np.searchsorted(cum, q / 100.0 * n))
        return float(i) if i < counts.size else float("inf")

    return {"samples": n, "p50": pct(50), "p99": pct(99), "p999": pct(99.9),
            "max": max(p["max"] for p in parts),
            "overruns": int(counts[period_us + 1:].sum()) + overflows,
            "command": parts[0]["command"]}


def loop_summary(parts: list[dict[str, Any]], period_us: int) -> dict[str, Any]:
    """The timing of several loop runs, from their concatenated raw arrays."""
    cat = {k: np.concatenate([p["raw"][k] for p in parts]) for k in parts[0]["raw"]
           if k != "slots"}

    def q(a: np.ndarray, keys=("p50", "p99", "p999", "max")) -> dict[str, float]:
        v = np.percentile(a, [50, 99, 99.9]).tolist() + [float(a.max())]
        return dict(zip(("p50", "p99", "p999", "max"), v, strict=True)) if len(keys) == 4 \
            else {k: dict(zip(("p50", "p99", "p999", "max"), v, strict=True))[k] for k in keys}

    timing = [p["timing"] for p in parts]
    return {
        "period_error_us": q(np.abs(cat["interval_us"] - period_us)),
        "wake_latency_us": q(cat["wake_us"]),
        "compute_us": q(cat["compute_us"], ("p50", "p99", "max")),
        "read_us": q(cat["read_us"], ("p50", "p99", "max")),
        "cycles": sum(t["cycles"] for t in timing),
        "deadline_misses": sum(t["deadline_misses"] for t in timing),
        "skipped_cycles": sum(t["skipped_cycles"] for t in timing),
        "slots_strictly_increasing": all(bool(np.all(np.diff(p["raw"]["slots"]) >= 1))
                                         for p in parts),
        "rt_steps": parts[0].get("realtime", []),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=10_000)
    ap.add_argument("--period-us", type=int, default=1000)
    ap.add_argument("--priority", type=int, default=80)
    ap.add_argument("--cpu", type=int, default=max(os.sched_getaffinity(0)))
    ap.add_argument("--controller", action="append", type=Path, default=None,
                    help="controller YAML (repeatable; default: ppi and ft_ppi_experiment)")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="the loop's spin before each deadline (default: the loop's own)")
    ap.add_argument("--rounds", type=int, default=20,
                    help="slices the cycles are split into, loop and cyclictest taking turns "
                         "(default 20: the VM's stalls come in bursts of seconds)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    exe = ensure_cyclictest()
    if exe is None:
        print("bench: cyclictest not found: install it with `apt-get install rt-tests` "
              "(Debian) and run again", file=sys.stderr)
        return 2
    controllers = args.controller or [CONTROLLERS / "ppi.yaml",
                                      CONTROLLERS / "ft_ppi_experiment.yaml"]
    # The machine's own stalls come and go (a shared VM): the loop and cyclictest take turns
    # in `rounds` slices, so each sees the same weather.
    per = max(1, args.cycles // args.rounds)
    loop_parts: dict[str, list[dict[str, Any]]] = {c.stem: [] for c in controllers}
    ct_parts = []
    for r in range(args.rounds):
        print(f"bench: round {r + 1}/{args.rounds}", file=sys.stderr, flush=True)
        for c in controllers:
            loop_parts[c.stem].append(run_loop(c, per, args.period_us, args.priority, args.cpu,
                                               args.spin_us))
        ct_parts.append(run_cyclictest(exe, per, args.period_us, args.priority, args.cpu))
    ct = cyclictest_summary(ct_parts, args.period_us)
    report: dict[str, Any] = {"cyclictest_us": ct, "loops": {}, "rounds": args.rounds,
                              "cycles_per_round": per}
    ok = True
    for name, parts in loop_parts.items():
        t = loop_summary(parts, args.period_us)
        pe, wl, cu = t["period_error_us"], t["wake_latency_us"], t["compute_us"]
        checks = {
            "p99_period_error_le_cyclictest_p99": pe["p99"] <= ct["p99"],
            "compute_p50_le_50us": cu["p50"] <= 50.0,
            "misses_le_cyclictest_overruns": t["deadline_misses"] <= ct["overruns"],
            "every_miss_skipped_no_burst": t["slots_strictly_increasing"]
            and (t["deadline_misses"] == 0 or t["skipped_cycles"] >= t["deadline_misses"]),
        }
        ok = ok and all(checks.values())
        report["loops"][name] = {
            **{k: t[k] for k in ("period_error_us", "wake_latency_us", "compute_us", "read_us",
                                 "cycles", "deadline_misses", "skipped_cycles", "rt_steps")},
            "ratio_p99_period_error_to_cyclictest": pe["p99"] / ct["p99"] if ct["p99"] else None,
            "ratio_p99_wake_latency_to_cyclictest": wl["p99"] / ct["p99"] if ct["p99"] else None,
            "checks": checks,
        }
    if args.json:
        print(json.dumps(report, default=float))
        return 0 if ok else 1
    print(f"period {args.period_us} us, SCHED_FIFO {args.priority}, CPU {args.cpu}, "
          f"{per * args.rounds} cycles each, in {args.rounds} interleaved rounds")
    print(f"cyclictest latency [us]   p50 {ct['p50']:.0f}  p99 {ct['p99']:.0f}  "
          f"p99.9 {ct['p999']:.0f}  max {ct['max']:.0f}   overruns (> 1 period) "
          f"{ct['overruns']}")
    for name, r in report["loops"].items():
        pe, wl, cu = r["period_error_us"], r["wake_latency_us"], r["compute_us"]
        print(f"loop {name}:")
        print(f"  period error [us]       p50 {pe['p50']:.2f}  p99 {pe['p99']:.2f}  "
              f"p99.9 {pe['p999']:.2f}  max {pe['max']:.2f}")
        print(f"  wake latency [us]       p50 {wl['p50']:.2f}  p99 {wl['p99']:.2f}  "
              f"p99.9 {wl['p999']:.2f}  max {wl['max']:.2f}")
        print(f"  compute [us]            p50 {cu['p50']:.1f}  p99 {cu['p99']:.1f}  "
              f"max {cu['max']:.1f}   (virtual plant read: p50 {r['read_us']['p50']:.1f})")
        print(f"  deadline misses {r['deadline_misses']} (skipped {r['skipped_cycles']}) vs "
              f"cyclictest overruns {ct['overruns']}")
        ratio = r["ratio_p99_period_error_to_cyclictest"]
        print(f"  ratio p99 period error / cyclictest p99 = "
              f"{'n/a' if ratio is None else f'{ratio:.3f}'}")
        for check, passed in r["checks"].items():
            print(f"  {'ok  ' if passed else 'FAIL'} {check}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
