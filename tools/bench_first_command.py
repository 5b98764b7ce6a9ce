#!/usr/bin/env python3
"""Benchmark: the README's first command, as a new user runs it, on this machine under load.

Runs `maglev-hil --transport virtual --json` (10 s, real time, the default controller) --runs
times in a row beside what a user's machine does (`--busy` CPU spinners and `--writers`
processes writing and syncing a 64 MiB file in a loop; tools/background_load.py), then the
same runs with `--rig-watchdog enforce` (the virtual rig acting as the firmware does), and
prints per run: the exit status, the host stalls the rig counted (how many, the longest),
the worst wake-up, the deadline misses, the settling time and residual; then the counts and,
beside them, the settling time and residual of seeded `maglev-hil simulate` runs of the same
controller (how close real time comes to the sampled-data simulation on this machine).

    python tools/bench_first_command.py                    # 10 + 10 runs, 1 busy, 1 writer
    python tools/bench_first_command.py --runs 3 --busy 0 --writers 0 --json

Exit status: 0 when at least --need of the observing runs exit 0, 1 otherwise, 2 for a
bad option.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

from background_load import BackgroundLoad, dead

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_once(extra: list[str], duration_s: float) -> dict[str, Any]:
    """One run of the main job; its exit status and the figures of its JSON summary."""
    argv = [sys.executable, "-m", "maglev_hil", "--transport", "virtual", "--json",
            "--duration", f"{duration_s:g}", *extra]
    t0 = time.monotonic()
    p = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT,
                       timeout=duration_s + 120)
    wall = time.monotonic() - t0
    try:
        out = json.loads(p.stdout)
    except json.JSONDecodeError:
        return {"rc": p.returncode, "error": p.stderr.strip().splitlines()[-1:], "wall_s": wall}
    rig, timing, m = out["rig"], out["timing"], out["metrics"] or {}
    faults = out["safety"]["faults"]
    stalls = rig["host_stalls"]
    return {"rc": p.returncode, "wall_s": wall,
            "stalls": stalls["count"], "longest_stall_ms": stalls["longest_ms"],
            "worst_wake_ms": (timing["wake_latency_us"]["max"] or 0.0) / 1e3,
            "deadline_misses": timing["deadline_misses"],
            "settling_s": m.get("settling_time_s"), "std_residual_m": m.get("std_residual_m"),
            "fault": faults[0]["message"] if faults else None}


def simulated(n: int, duration_s: float, controller: str | None) -> list[dict[str, Any]]:
    """`maglev-hil simulate --mode sampled` of the same controller, seeds 0..n-1."""
    out = []
    ctl = [] if controller is None else ["--controller", controller]
    for seed in range(n):
        p = subprocess.run([sys.executable, "-m", "maglev_hil", "simulate", "--mode", "sampled",
                            "--duration", f"{duration_s:g}", "--seed", str(seed), "--json",
                            *ctl],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
        m = json.loads(p.stdout)["metrics"]
        out.append({"settling_s": m["settling_time_s"], "std_residual_m": m["std_residual_m"]})
    return out


def _fmt(v: Any, scale: float = 1.0, spec: str = ".3g") -> str:
    return "—" if v is None else f"{v * scale:{spec}}"


def table(title: str, runs: list[dict[str, Any]]) -> str:
    rows = [f"{title}", "| run | exit | host stalls > 5 ms (longest ms) | worst wake-up [ms] | "
            "deadline misses | settling [s] | residual std [um] | fault |",
            "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(runs, 1):
        if "error" in r:
            rows.append(f"| {i} | {r['rc']} | — | — | — | — | — | {r['error']} |")
            continue
        rows.append(f"| {i} | {r['rc']} | {r['stalls']} "
                    f"({_fmt(r['longest_stall_ms'], spec='.1f')}) | "
                    f"{_fmt(r['worst_wake_ms'], spec='.2f')} | {r['deadline_misses']} | "
                    f"{_fmt(r['settling_s'], spec='.4f')} | "
                    f"{_fmt(r['std_residual_m'], 1e6, '.2f')} | {r['fault'] or ''} |")
    ok = sum(r["rc"] == 0 for r in runs)
    rows.append(f"\n{ok} of {len(runs)} exit 0")
    return "\n".join(rows)


def spread(label: str, runs: list[dict[str, Any]]) -> str:
    def mm(key: str, scale: float) -> str:
        v = [r[key] * scale for r in runs if r.get(key) is not None]
        return (f"{min(v):.4g} .. {max(v):.4g} (median {statistics.median(v):.4g})"
                if v else "—")
    return (f"{label}: settling {mm('settling_s', 1.0)} s, residual std "
            f"{mm('std_residual_m', 1e6)} um")


def main() -> int:
    ap = argparse.ArgumentParser(prog="bench_first_command", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=10, help="runs per watchdog mode (default 10)")
    ap.add_argument("--duration", type=float, default=10.0,
                    help="each run's --duration in seconds (default 10, the README's)")
    ap.add_argument("--busy", type=int, default=1, help="busy CPU processes (default 1)")
    ap.add_argument("--writers", type=int, default=1,
                    help="processes writing and syncing a 64 MiB file in a loop (default 1)")
    ap.add_argument("--need", type=int, default=None,
                    help="observing runs that must exit 0 (default: 9 of 10, scaled)")
    ap.add_argument("--seeds", type=int, default=10,
                    help="seeded simulate runs to compare with (default 10; 0: none)")
    ap.add_argument("--controller", default=None,
                    help="the main job's --controller (default: its own default)")
    ap.add_argument("--json", action="store_true", help="one JSON object instead of tables")
    a = ap.parse_args()
    if a.runs < 1 or a.duration <= 0 or a.busy < 0 or a.writers < 0 or a.seeds < 0:
        ap.error("--runs and --duration must be positive, --busy, --writers, --seeds >= 0")
    need = a.need if a.need is not None else -(-9 * a.runs // 10)
    load = BackgroundLoad(busy=a.busy, writers=a.writers)
    observe: list[dict[str, Any]] = []
    enforce: list[dict[str, Any]] = []
    with load:
        for mode, runs in (("observe", observe), ("enforce", enforce)):
            for i in range(a.runs):
                ctl = [] if a.controller is None else ["--controller", a.controller]
                runs.append(run_once(["--rig-watchdog", mode, *ctl], a.duration))
                print(f"{mode} run {i + 1}/{a.runs}: exit {runs[-1]['rc']}", file=sys.stderr,
                      flush=True)
                if gone := dead(load.procs):
                    print(f"bench_first_command: load process(es) {gone} exited", file=sys.stderr)
                    return 1
    sims = simulated(a.seeds, a.duration, a.controller) if a.seeds else []
    ok = sum(r["rc"] == 0 for r in observe)
    if a.json:
        print(json.dumps({"load": load.describe(), "observe": observe, "enforce": enforce,
                          "simulate": sims, "observe_ok": ok, "need": need}))
    else:
        print(f"{a.controller or 'the default controller'}, beside {load.describe()}; "
              f"{os.cpu_count()} CPUs\n")
        print(table("--rig-watchdog observe (the default)", observe) + "\n")
        print(table("--rig-watchdog enforce", enforce) + "\n")
        done = [r for r in observe if r["rc"] == 0]
        print(spread("real time, observing, exit 0", done))
        if sims:
            print(spread(f"simulate --mode sampled, seeds 0..{a.seeds - 1}", sims))
    return 0 if ok >= need else 1


if __name__ == "__main__":
    raise SystemExit(main())
