#!/usr/bin/env python3
"""Round-trip latency of the rig links beside cyclictest, in one run: from the SensorFrame the
rig sends to the CoilCommand answering it back at the rig, with the main job's real loop
(same controller) on the host side.

  virtual  the in-process virtual transport: the rig model is sampled inside the host's read,
           so the round trip is the host's sample-in-hand to command-written (`compute_us`)
  serial   `maglev-hil rig --pty` and `--transport serial` over the pty, in two processes:
           the rig's own measurement (rig JSON `link.rtt_us`), the first command per frame;
           the rig is the C one (`--firmware c`, the default; needs gcc) or the Python one
  slcan    `maglev-hil rig --slcan-pty` (the Python rig: the C rig runs on a pty only) and
           the CAN transport's slcan interface over a pty

The links and cyclictest (Debian's rt-tests: the machine's own wake-up latency, one thread on
the host loop's CPU at its priority and one on the rig's CPU at the rig's, the period of the
loop) take turns in `--rounds` interleaved rounds, the order rotating each round, so that
each sees the same weather (this VM's stalls come in bursts of seconds). Each link runs
`--duration` seconds in all at `--rate-hz`; the rig gets a 250 ms watchdog and the host the
packaged shared-machine safety file (a 200 ms sensor timeout), so a stall of this machine
costs samples, not the run (the figures still include the stall). The round trips of all
rounds are pooled (1 us histograms). Beside them, how the loop regulated over each link (the
median over rounds of the settling time and the residual's standard deviation, from the
measured position), the load of the machine (load average, CPU steal) and the verdicts:
the pty round trip p99 <= 300 us, or, when cyclictest's own p99 is above that, its ratio to
cyclictest's p99; the slcan round trip p50 <= 300 us.

With `--busy N --writers M` the rounds run beside N busy CPU processes and M processes
writing and syncing a 64 MiB file in a loop (tools/background_load.py), as a user's machine
might be; the default is an idle machine, the targets' condition.

    python tools/bench_link.py [--duration 5] [--rounds 5] [--firmware c|python] [--json]
    python tools/bench_link.py --busy 1 --writers 1

Exit status: 0 when it measured (the verdicts are printed, met or not), 2 for a bad option.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from background_load import BackgroundLoad
from bench_loop import cyclictest_summary, run_cyclictest
from tool_args import SHARED_SAFETY, OneLineParser, add_load_arguments, positive

LINKS = ("virtual", "serial", "slcan")
PY = sys.executable
#: the targets (issue 16): the pty's p99 (or its ratio to cyclictest's), slcan's p50
PTY_P99_US = 300.0
SLCAN_P50_US = 300.0
HOST_PRIORITY, RIG_PRIORITY = 80, 70  # the main job's and `maglev-hil rig`'s defaults


def _links(text: str) -> list[str]:
    names = [s for s in text.split(",") if s]
    bad = [s for s in names if s not in LINKS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"links from {', '.join(LINKS)}, got {text!r}")
    return names


def _host(argv: list[str], duration: float, rate: float, safety: Path) -> dict[str, Any]:
    proc = subprocess.run([PY, "-m", "maglev_hil", *argv, "--duration", f"{duration:g}",
                           "--rate-hz", f"{rate:g}", "--safety", str(safety), "--json"],
                          capture_output=True, text=True, timeout=duration * 4 + 120)
    out = json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}
    out["_status"] = proc.returncode
    out["_error"] = next((ln for ln in proc.stderr.splitlines() if "error:" in ln), None)
    return out


def _rig_pair(rig_args: list[str], host_args: list[str], duration: float, rate: float,
              safety: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    rig = subprocess.Popen([PY, "-m", "maglev_hil", "rig", *rig_args, "--rate-hz", f"{rate:g}",
                            "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert rig.stdout is not None
    path = rig.stdout.readline().strip()
    try:
        if not path.startswith("/dev/"):
            raise RuntimeError(f"the rig did not start: {rig.stderr.read()[-300:]}")  # type: ignore[union-attr]
        host = _host([a.replace("{PTY}", path) for a in host_args], duration, rate, safety)
    finally:
        rig.send_signal(signal.SIGTERM)
        out, _ = rig.communicate(timeout=60)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return host, (json.loads(lines[-1]) if lines else {})


def measure(link: str, duration: float, rate: float, safety: Path,
            firmware: str = "c") -> dict[str, Any]:
    """One run of one link: its round trips (a 1 us histogram, or the virtual link's
    percentiles), how the host's run ended and how it regulated."""
    wd = ["--watchdog-ms", "250"]
    if link == "virtual":
        host = _host(["--transport", "virtual", "--model-latency", "--rig-watchdog-ms", "250"],
                     duration, rate, safety)
        c = host.get("timing", {}).get("compute_us", {})
        return {"link": link, "hist": None,
                "rtt": {"p50": c.get("p50"), "p99": c.get("p99"), "max": c.get("max"),
                        "n": host.get("timing", {}).get("cycles")},
                "host": _end(host), **_regulation(host)}
    if link == "slcan":
        rig_args = ["--slcan-pty"]
        host_args = ["--transport", "can", "--interface", "slcan", "--channel", "{PTY}",
                     "--bus-kwargs", "sleep_after_open=0", *wd]
    else:
        rig_args = ["--pty", "--firmware", firmware]
        host_args = ["--transport", "serial", "--port", "{PTY}", *wd]
    host, rig = _rig_pair(rig_args, host_args, duration, rate, safety)
    r = rig.get("link", {}).get("rtt_us", {})
    return {"link": link, "hist": r.get("hist") or [], "rtt": r, "host": _end(host),
            "host_side_us": host.get("link", {}).get("rtt_us"), **_regulation(host)}


def pooled(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """p50/p99/max and n of the round trips of several runs of one link (their summed 1 us
    histograms: a quantile is its bin's upper edge, as the rigs report it)."""
    if runs[0]["hist"] is None:  # the virtual link: its runs' percentiles, the worst taken
        vals = {k: [r["rtt"].get(k) for r in runs if r["rtt"].get(k) is not None]
                for k in ("p50", "p99", "max")}
        return {"p50": float(np.median(vals["p50"])) if vals["p50"] else None,
                "p99": max(vals["p99"], default=None), "max": max(vals["max"], default=None),
                "n": sum(r["rtt"].get("n") or 0 for r in runs)}
    counts: dict[int, int] = {}
    for r in runs:
        for us, n in r["hist"]:
            counts[int(us)] = counts.get(int(us), 0) + int(n)
    n = sum(counts.values())
    if not n:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    bins = sorted(counts)
    cum = np.cumsum([counts[b] for b in bins])

    def q(p: float) -> float:
        return float(bins[int(np.searchsorted(cum, max(1, math.ceil(p * n))))] + 1)

    mx = max((r["rtt"].get("max") or 0.0) for r in runs)
    return {"p50": q(0.5), "p99": q(0.99), "max": float(mx), "n": n}


def _regulation(host: dict[str, Any]) -> dict[str, Any]:
    m = host.get("metrics") or {}
    return {"settling_s": m.get("settling_time_s"), "std_residual_m": m.get("std_residual_m")}


def _end(host: dict[str, Any]) -> str:
    if host.get("_status") == 0:
        return "completed"
    return f"exit {host.get('_status')}: {host.get('_error')}"


def _cpus() -> tuple[int, int]:
    """(the host loop's CPU, the rig's CPU), as their --rt defaults pick them."""
    from maglev_hil.realtime import default_cpu, rig_cpu

    host, rig = default_cpu(), rig_cpu()
    return (0 if host is None else host), (0 if rig is None else rig)


def cyclictest_round(exe: str, loops: int, period_us: int) -> list[dict[str, Any]]:
    """cyclictest on the host loop's CPU (its priority) and on the rig's (the rig's), both
    at once, as the two processes of a link run."""
    host_cpu, rig_cpu = _cpus()
    sides = [(HOST_PRIORITY, host_cpu)] + ([(RIG_PRIORITY, rig_cpu)]
                                           if rig_cpu != host_cpu else [])
    out: list[dict[str, Any]] = [{}] * len(sides)

    def one(i: int, prio: int, cpu: int) -> None:
        out[i] = run_cyclictest(exe, loops, period_us, prio, cpu)

    threads = [threading.Thread(target=one, args=(i, p, c)) for i, (p, c) in enumerate(sides)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def _steal() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs so far (/proc/stat), (0, 0) where unreadable."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (v[7] if len(v) > 7 else 0), sum(v)


def run(args: argparse.Namespace, exe: str | None) -> dict[str, Any]:
    rounds = max(1, min(args.rounds, math.floor(args.duration)))  # at least 1 s each
    per = args.duration / rounds
    names = [*args.links] + (["cyclictest"] if exe else [])
    parts: dict[str, list[Any]] = {n: [] for n in names}
    load0, steal0 = os.getloadavg(), _steal()
    t0 = time.monotonic()
    for r in range(rounds):
        if not args.json:
            print(f"round {r + 1}/{rounds}", file=sys.stderr, flush=True)
        for i in range(len(names)):  # the order rotates: no side always goes first
            name = names[(r + i) % len(names)]
            if name == "cyclictest":
                assert exe is not None
                parts[name] += cyclictest_round(exe, max(1, round(per * args.rate_hz)),
                                                max(1, round(1e6 / args.rate_hz)))
            else:
                parts[name].append(measure(name, per, args.rate_hz, SHARED_SAFETY,
                                           args.firmware))
    steal1 = _steal()
    total = steal1[1] - steal0[1]
    load = {"loadavg_start": [round(x, 2) for x in load0],
            "loadavg_end": [round(x, 2) for x in os.getloadavg()],
            "steal_pct": (100.0 * (steal1[0] - steal0[0]) / total) if total else None,
            "wall_s": time.monotonic() - t0}
    rows = []
    for link in args.links:
        runs = parts[link]
        settle = [r["settling_s"] for r in runs if r["settling_s"] is not None]
        std = [r["std_residual_m"] for r in runs if r["std_residual_m"] is not None]
        ends = [r["host"] for r in runs]
        rows.append({"link": link + (f" ({args.firmware} rig)" if link == "serial" else ""),
                     "key": link, **pooled(runs),
                     "settling_s": float(np.median(settle)) if settle else None,
                     "std_residual_m": float(np.median(std)) if std else None,
                     "completed": ends.count("completed"), "runs": len(runs),
                     "failures": [e for e in ends if e != "completed"]})
    ct = None
    if exe:
        s = cyclictest_summary(parts["cyclictest"], max(1, round(1e6 / args.rate_hz)))
        s.pop("command", None)
        ct = {"wake_latency_us": s["wake_latency_us"], "cycles": s["cycles"],
              "late_wakeups": s["late_wakeups"],
              "cpus_priorities": f"CPU {_cpus()[0]} at {HOST_PRIORITY}, CPU {_cpus()[1]} at "
                                 f"{RIG_PRIORITY}"}
    return {"rate_hz": args.rate_hz, "duration_s": args.duration, "rounds": rounds,
            "firmware": args.firmware, "machine": f"{platform.node()}, {os.cpu_count()} CPUs",
            "load": load, "links": rows, "cyclictest": ct, "verdicts": verdicts(rows, ct)}


def verdicts(rows: list[dict[str, Any]], ct: dict[str, Any] | None) -> dict[str, Any]:
    """The targets: the pty p99 (its ratio to cyclictest's p99 when the machine's own is
    above the target), slcan's p50."""
    out: dict[str, Any] = {}
    ct_p99 = None if ct is None else ct["wake_latency_us"]["p99"]
    for r in rows:
        if r["key"] == "serial" and r["p99"] is not None:
            ratio = None if not ct_p99 else r["p99"] / ct_p99
            machine_above = ct_p99 is not None and ct_p99 > PTY_P99_US
            out["pty_p99"] = {"p99_us": r["p99"], "target_us": PTY_P99_US,
                              "met": r["p99"] <= PTY_P99_US, "cyclictest_p99_us": ct_p99,
                              "ratio_to_cyclictest_p99": ratio,
                              "machine_latency_above_target": machine_above}
        if r["key"] == "slcan" and r["p50"] is not None:
            out["slcan_p50"] = {"p50_us": r["p50"], "target_us": SLCAN_P50_US,
                                "met": r["p50"] <= SLCAN_P50_US}
    return out


def _fmt(v: Any, prec: str = ".0f") -> str:
    return "n/a" if v is None else ("inf" if isinstance(v, float) and math.isinf(v)
                                    else f"{v:{prec}}")


def table(res: dict[str, Any]) -> str:
    ld = res["load"]
    out = [f"Round trip, rig send to rig receive [us] ({res['rate_hz']:g} Hz, "
           f"{res['duration_s']:g} s per link in {res['rounds']} interleaved rounds, "
           f"{res['machine']}; load average {ld['loadavg_start'][0]:.2f} -> "
           f"{ld['loadavg_end'][0]:.2f}, CPU steal {_fmt(ld['steal_pct'], '.1f')} %; beside "
           f"it: {res.get('beside', 'no load')})", "",
           "| link | p50 | p99 | max | round trips | settling [s] | residual std [um] | "
           "host runs |", "|---|---|---|---|---|---|---|---|"]
    for r in res["links"]:
        std = r["std_residual_m"]
        runs = f"{r['completed']}/{r['runs']} completed"
        if r["failures"]:
            runs += f" ({r['failures'][0]})"
        out.append(f"| {r['link']} | {_fmt(r['p50'])} | {_fmt(r['p99'])} | {_fmt(r['max'])} | "
                   f"{r['n'] if r['n'] is not None else 'n/a'} | "
                   f"{_fmt(r['settling_s'], '.3f')} | "
                   f"{'n/a' if std is None else f'{std * 1e6:.2f}'} | {runs} |")
    ct = res["cyclictest"]
    if ct is not None:
        w = ct["wake_latency_us"]
        out.append(f"| cyclictest ({ct['cpus_priorities']}; wake-up latency) | "
                   f"{_fmt(w['p50'])} | {_fmt(w['p99'])} | {_fmt(w['max'])} | "
                   f"{ct['cycles']} wake-ups | | | |")
    v = res["verdicts"]
    out.append("")
    if "pty_p99" in v:
        p = v["pty_p99"]
        line = (f"pty round trip p99 {_fmt(p['p99_us'])} us: target <= {PTY_P99_US:g} us "
                f"{'met' if p['met'] else 'NOT met'}")
        if p["cyclictest_p99_us"] is not None:
            line += (f"; cyclictest p99 {_fmt(p['cyclictest_p99_us'])} us, ratio "
                     f"{_fmt(p['ratio_to_cyclictest_p99'], '.2f')}"
                     + (" (the machine's own latency is above the target)"
                        if p["machine_latency_above_target"] else ""))
        out.append(line)
    if "slcan_p50" in v:
        s = v["slcan_p50"]
        out.append(f"slcan round trip p50 {_fmt(s['p50_us'])} us: target <= "
                   f"{SLCAN_P50_US:g} us {'met' if s['met'] else 'NOT met'}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=positive, default=5.0,
                   help="seconds per link over all rounds (5)")
    p.add_argument("--rounds", type=int, default=5,
                   help="interleaved rounds (5; fewer when --duration is shorter: each round "
                        "at least 1 s)")
    p.add_argument("--rate-hz", type=positive, default=1000.0, help="loop and frame rate")
    p.add_argument("--links", type=_links, default=list(LINKS),
                   help=f"comma-separated, from {','.join(LINKS)} (default: all)")
    p.add_argument("--firmware", choices=("c", "python"), default="c",
                   help="the rig of the serial link: the C one (default; needs gcc) or the "
                        "Python rig model")
    add_load_arguments(p, "the rounds")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    if "serial" in args.links and args.firmware == "c" and shutil.which("gcc") is None:
        p.error("the C rig needs gcc: give --firmware python")
    exe = shutil.which("cyclictest")
    if exe is None:
        print("bench_link: cyclictest not found (Debian: apt-get install rt-tests); "
              "measuring the links alone", file=sys.stderr)
    with BackgroundLoad(busy=args.busy, writers=args.writers) as beside:
        res = run(args, exe)
    res["beside"] = beside.describe()
    if args.json:
        print(json.dumps(res, default=_plain))
    else:
        print(table(res))
    return 0


def _plain(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


if __name__ == "__main__":
    sys.exit(main())
