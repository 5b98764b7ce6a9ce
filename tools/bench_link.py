#!/usr/bin/env python3
"""Round-trip latency of the rig links, in one run: from the SensorFrame the rig sends to the
CoilCommand answering it back at the rig, with the main job's real loop (same controller) on
the host side.

  virtual  the in-process virtual transport: the rig model is sampled inside the host's read,
           so the round trip is the host's sample-in-hand to command-written (`compute_us`)
  serial   `maglev-hil rig --pty` and `--transport serial` over the pty, in two processes:
           the rig's own measurement (rig JSON `link.rtt_us`), the first command per frame
  slcan    `maglev-hil rig --slcan-pty` and python-can's slcan interface over a pty
  c        the C rig (`maglev-hil rig --pty --firmware c`), when gcc is there

Each link runs `--duration` seconds at `--rate-hz`; the rig gets a 250 ms watchdog and the host
the packaged shared-machine safety file (a 200-cycle sensor timeout) so that a stall of this
machine costs samples, not the run (the figures still include the stall). Beside the round
trips, how the loop regulated over each link: the settling time and the residual's standard
deviation of the host's run (from the measured position; the tests check only that it
settled). Prints a Markdown table (p50 / p99 / max, microseconds, the round trips counted,
the two metrics) and, with --json, one JSON object.

    python tools/bench_link.py [--duration 5] [--rate-hz 1000] [--links virtual,serial,slcan]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from tool_args import SHARED_SAFETY, OneLineParser, positive

LINKS = ("virtual", "serial", "slcan", "c")
PY = sys.executable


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


def measure(link: str, duration: float, rate: float, safety: Path) -> dict[str, Any]:
    """One link's round trips: p50/p99/max [us], n, and how the host's run ended."""
    wd = ["--watchdog-ms", "250"]
    if link == "virtual":
        host = _host(["--transport", "virtual", "--model-latency", "--rig-watchdog-ms", "250"],
                     duration, rate, safety)
        c = host.get("timing", {}).get("compute_us", {})
        rtt = {"p50": c.get("p50"), "p99": c.get("p99"), "max": c.get("max"),
               "n": host.get("timing", {}).get("cycles")}
        return {"link": link, **rtt, "host": _end(host), **_regulation(host)}
    if link == "slcan":
        rig_args = ["--slcan-pty"]
        host_args = ["--transport", "can", "--interface", "slcan", "--channel", "{PTY}",
                     "--bus-kwargs", "sleep_after_open=0", *wd]
    else:
        rig_args = ["--pty"] + (["--firmware", "c"] if link == "c" else [])
        host_args = ["--transport", "serial", "--port", "{PTY}", *wd]
    host, rig = _rig_pair(rig_args, host_args, duration, rate, safety)
    r = rig.get("link", {}).get("rtt_us", {})
    return {"link": link, "p50": r.get("p50"), "p99": r.get("p99"), "max": r.get("max"),
            "n": r.get("n"), "host": _end(host),
            "host_side_us": host.get("link", {}).get("rtt_us"), **_regulation(host)}


def _regulation(host: dict[str, Any]) -> dict[str, Any]:
    m = host.get("metrics") or {}
    return {"settling_s": m.get("settling_time_s"), "std_residual_m": m.get("std_residual_m")}


def _end(host: dict[str, Any]) -> str:
    if host.get("_status") == 0:
        return "completed"
    return f"exit {host.get('_status')}: {host.get('_error')}"


def _fmt(v: Any) -> str:
    return "n/a" if v is None else f"{v:.0f}"


def table(rows: list[dict[str, Any]], rate: float, duration: float) -> str:
    out = [f"Round trip, rig send to rig receive [us] ({rate:g} Hz, {duration:g} s per link, "
           f"{platform.node()}, {os.cpu_count()} CPUs)", "",
           "| link | p50 | p99 | max | round trips | settling [s] | residual std [um] | "
           "host run |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        settle, std = r["settling_s"], r["std_residual_m"]
        out.append(f"| {r['link']} | {_fmt(r['p50'])} | {_fmt(r['p99'])} | {_fmt(r['max'])} | "
                   f"{r['n'] if r['n'] is not None else 'n/a'} | "
                   f"{'n/a' if settle is None else f'{settle:.3f}'} | "
                   f"{'n/a' if std is None else f'{std * 1e6:.2f}'} | {r['host']} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=positive, default=5.0, help="seconds per link (5)")
    p.add_argument("--rate-hz", type=positive, default=1000.0, help="loop and frame rate")
    p.add_argument("--links", type=_links, default=["virtual", "serial", "slcan"],
                   help=f"comma-separated, from {','.join(LINKS)} (default: "
                        "virtual,serial,slcan)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = p.parse_args(argv)
    if "c" in args.links and shutil.which("gcc") is None:
        p.error("--links c needs gcc")
    rows = [measure(link, args.duration, args.rate_hz, SHARED_SAFETY) for link in args.links]
    if args.json:
        print(json.dumps({"rate_hz": args.rate_hz, "duration_s": args.duration,
                          "links": rows}))
    else:
        print(table(rows, args.rate_hz, args.duration))
    return 0


if __name__ == "__main__":
    sys.exit(main())
