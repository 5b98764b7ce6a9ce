#!/usr/bin/env python3
"""The rig process's memory over a long armed run: `maglev-hil rig --pty`, with `--log` and
without, driven armed at 1 kHz by the main job over the pty for N minutes, its resident set
sampled every few seconds.

The rig's records are fixed-size rings (a `--log` writer thread takes every row out as it
comes), so its memory must not grow with the run: the target is at most 5 MB of growth over
10 minutes armed. Per side it prints the rig's RSS when it was ready, at the start (the first
sample `--warmup-s` after the host's first start, when the link's buffers and the first
allocations are in place), at the end and the largest, the growth (end minus start), the
rig's stalls (cycles it found a period or more late) and the longest, its largest tick
lateness, and with `--log` the rows in the file against the rows the rig counted.

Shared-machine settings, as tools/bench_link.py: the rig's watchdog 250 ms (asked for by the
host, `--watchdog-ms 250`) and the packaged shared-machine safety file (a host sensor
timeout of 200 cycles), so a stall of this
machine costs frames, not the run. The rig's disc is, by default, too heavy for its coil to
lift (the packaged plant with m_kg 1000: it rests on its support while the host's controller
drives the coil at its bound), so that a stall of a shared machine cannot throw it and end
the host's run: the rig stays armed, obeying a command every cycle, for the whole time, and
its work per cycle is the same (the plant integrated, the frame sent, the command obeyed,
the rows recorded). `--levitate` runs the packaged plant instead (the disc levitates; a
stall that throws it ends the host's run). A host run that ends early is started again for
the time left; the runs and the armed time are counted.

    python tools/bench_rig_memory.py [--minutes 10] [--sample-s 5] [--sides log,nolog]
                                     [--levitate] [--json]
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from tool_args import SHARED_SAFETY, OneLineParser, positive

from maglev_hil.config import DEFAULT_PLANT

PY = sys.executable
SIDES = ("log", "nolog")
WATCHDOG = ["--watchdog-ms", "250"]
#: Host runs per side at most (each one that ends early is started again for the time left).
MAX_HOST_RUNS = 200
#: The pause before a host run is started again: the disc, at 0 V, falls back onto its
#: support within ~1.5 s of rig time from wherever the ended run left it.
RESTART_PAUSE_S = 3.0


def _sides(text: str) -> list[str]:
    names = [s for s in text.split(",") if s]
    if not names or any(s not in SIDES for s in names):
        raise argparse.ArgumentTypeError(f"sides from {', '.join(SIDES)}, got {text!r}")
    return names


def rss_mb(pid: int) -> float | None:
    """The process's resident set [MB] (VmRSS), None once it is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Sampler:
    """RSS of one process every `every_s`, in a thread, as (seconds since start, MB)."""

    def __init__(self, pid: int, every_s: float) -> None:
        self.pid, self.every_s = pid, every_s
        self.t0 = time.monotonic()
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            mb = rss_mb(self.pid)
            if mb is not None:
                self.samples.append((time.monotonic() - self.t0, mb))
            if self._stop.wait(self.every_s):
                return

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def _host(port: str, duration_s: float, safety: Path) -> dict[str, Any]:
    """One run of the main job on the rig's pty; its JSON summary, exit status, error line."""
    proc = subprocess.run([PY, "-m", "maglev_hil", "--transport", "serial", "--port", port,
                           *WATCHDOG, "--safety", str(safety), "--duration",
                           f"{duration_s:.3f}", "--json"],
                          capture_output=True, text=True, timeout=duration_s * 2 + 120)
    out = json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}
    return {"status": proc.returncode,
            "cycles": out.get("timing", {}).get("cycles", 0),
            "error": next((ln for ln in proc.stderr.splitlines() if "error:" in ln), None)}


def _drive(port: str, seconds: float, safety: Path) -> list[dict[str, Any]]:
    """Host runs until `seconds` have passed (each early end started again)."""
    end = time.monotonic() + seconds
    runs: list[dict[str, Any]] = []
    while len(runs) < MAX_HOST_RUNS:
        left = end - time.monotonic()
        if left < 1.0:
            break
        run = _host(port, left, safety)
        runs.append(run)
        print(f"  host run {len(runs)}: exit {run['status']}, {run['cycles']} cycles"
              + (f" ({run['error']})" if run["error"] else ""), file=sys.stderr, flush=True)
        if run["status"] == 4 and run["cycles"] == 0:  # the rig refuses (faulted): no use
            break
        time.sleep(RESTART_PAUSE_S)
    return runs


def _log_check(path: Path, rig: dict[str, Any]) -> dict[str, Any]:
    """Rows in the rig's --log file against the rows it counted, and whether every frame is
    there in order (tx_seq 0, 1, 2, ...). `rig_time_reversals`: cycle rows whose rig time
    is not after the previous row's (for information: a message the rig process handles
    late, across one of its own stalls, can run the model's cycles ahead of the frame that
    follows; see README)."""
    with np.load(path) as d:
        rows = {p: int(d[f"{p}_{c}"].size) for p, c in (("rig", "t_ns"), ("tx", "seq"),
                                                        ("rx", "t_ns"))}
        frames_in_order = bool(np.array_equal(d["tx_seq"], np.arange(rows["tx"])))
        reversals = int(np.sum(np.diff(d["rig_t_ns"]) <= 0))
    counted = rig.get("record", {}).get("rows", {})
    return {"rows": rows, "counted": counted, "all_rows": rows == counted,
            "in_order": frames_in_order, "rig_time_reversals": reversals,
            "file_mb": path.stat().st_size / 1e6}


def heavy_plant(path: Path) -> Path:
    """The packaged plant with a disc its coil cannot lift (1000 kg: at 10 V the coil's
    acceleration is ~2 m/s^2 against g), written to `path`."""
    text = DEFAULT_PLANT.read_text(encoding="utf-8")
    heavy = re.sub(r"(?m)^(\s*m_kg:\s*)[0-9.eE+-]+", r"\g<1>1000.0", text, count=1)
    if heavy == text:
        raise SystemExit(f"bench_rig_memory: no m_kg in {DEFAULT_PLANT}")
    path.write_text(heavy, encoding="utf-8")
    return path


def side(name: str, minutes: float, sample_s: float, warmup_s: float, tmp: Path,
         safety: Path, plant: Path) -> dict[str, Any]:
    """One side: the rig (with --log or without) driven for `minutes`; its figures."""
    log = tmp / f"rig-{name}.npz"
    argv = [PY, "-m", "maglev_hil", "rig", "--pty", *WATCHDOG, "--plant", str(plant), "--json"]
    if name == "log":
        argv += ["--log", str(log)]
    err_path = tmp / f"rig-{name}.stderr"
    with open(err_path, "w", encoding="utf-8") as err_file:  # never a full pipe
        rig = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err_file, text=True)
    assert rig.stdout is not None
    port = rig.stdout.readline().strip()
    if not port.startswith("/dev/"):
        rig.kill()
        raise SystemExit(f"bench_rig_memory: the rig did not start: "
                         f"{err_path.read_text()[-300:]}")
    sampler = Sampler(rig.pid, sample_s)
    print(f"{name}: rig pid {rig.pid} on {port}, {minutes:g} min", file=sys.stderr, flush=True)
    try:
        t_host = time.monotonic() - sampler.t0
        runs = _drive(port, minutes * 60.0, safety)
    finally:
        sampler.stop()
        rig.send_signal(signal.SIGTERM)
        out, _ = rig.communicate(timeout=300)
    err = err_path.read_text()
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    summary = json.loads(lines[-1]) if lines else {}
    samples = sampler.samples
    after = [mb for t, mb in samples if t >= t_host + warmup_s] or [samples[-1][1]]
    loop = summary.get("loop", {})
    res: dict[str, Any] = {
        "side": name, "minutes": minutes, "host_runs": len(runs),
        "armed_s": sum(r["cycles"] for r in runs) / 1000.0,
        "host_ends": [r["error"] or f"exit {r['status']}" for r in runs],
        "rss_mb": {"ready": samples[0][1], "start": after[0], "end": after[-1],
                   "max": max(mb for _, mb in samples), "growth": after[-1] - after[0]},
        "samples": len(samples),
        "rig_stalls": loop.get("stalls"), "rig_longest_stall_ms": loop.get("max_stall_ms"),
        "rig_max_tick_lateness_us": loop.get("max_tick_lateness_us"),
        "rig_cycles": loop.get("cycles"), "record": summary.get("record"),
        "rig_exit": rig.returncode,
    }
    if name == "log":
        res["log"] = _log_check(log, summary) if log.is_file() else {"error": err[-300:]}
    return res


def _f(v: Any, fmt: str = ".1f") -> str:
    return "n/a" if v is None else format(v, fmt)


def table(rows: list[dict[str, Any]]) -> str:
    out = ["| rig | minutes | host runs | armed [s] | RSS ready / start / end / max [MB] | "
           "growth [MB] | rig stalls | longest stall [ms] | max tick lateness [us] | "
           "--log rows |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        m = r["rss_mb"]
        log = r.get("log")
        logs = ("—" if log is None else "error" if "error" in log else
                f"{log['rows']['rig']} cycles, {log['rows']['rx']} commands "
                f"({'all, in order' if log['all_rows'] and log['in_order'] else 'MISSING'})")
        out.append(f"| {'--log' if r['side'] == 'log' else 'no --log'} | {r['minutes']:g} | "
                   f"{r['host_runs']} | {r['armed_s']:.0f} | {m['ready']:.1f} / "
                   f"{m['start']:.1f} / {m['end']:.1f} / {m['max']:.1f} | {m['growth']:+.2f} | "
                   f"{_f(r['rig_stalls'], 'd')} | {_f(r['rig_longest_stall_ms'])} | "
                   f"{_f(r['rig_max_tick_lateness_us'], '.0f')} | {logs} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=positive, default=10.0,
                   help="armed minutes per side (default: 10)")
    p.add_argument("--sample-s", type=positive, default=5.0,
                   help="RSS sampling interval [s] (default: 5)")
    p.add_argument("--warmup-s", type=positive, default=10.0,
                   help="the start sample: this long after the host's first start (default: 10)")
    p.add_argument("--sides", type=_sides, default=list(SIDES),
                   help="comma-separated, from log,nolog (default: both)")
    p.add_argument("--levitate", action="store_true",
                   help="the packaged plant (default: a disc too heavy to lift, see above)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = p.parse_args(argv)
    if args.warmup_s >= args.minutes * 60.0:
        p.error("--warmup-s must be shorter than the run")
    with tempfile.TemporaryDirectory() as tmp:
        safety = SHARED_SAFETY
        plant = DEFAULT_PLANT if args.levitate else heavy_plant(Path(tmp) / "heavy.yaml")
        rows = [side(s, args.minutes, args.sample_s, args.warmup_s, Path(tmp), safety, plant)
                for s in args.sides]
    if args.json:
        print(json.dumps({"plant": "levitating" if args.levitate else "heavy", "rows": rows}))
    else:
        print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
