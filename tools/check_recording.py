#!/usr/bin/env python3
"""Check a recorded run end to end: the main job in real time with `--record`, then the
recording read back and scored offline.

Runs `maglev-hil --transport virtual --duration S --record FILE --json` (real time, the
default --rt set-up; extra options after `--` go to the main job), then reads FILE back and
runs `maglev-hil metrics FILE --json`, and checks: every slot of the run is in the file (the
cycles it ran, plus the slots it skipped), the telemetry dropped no block, and the metrics
and timing statistics of the file are the ones the run printed at its end, digit for digit.
A run that a host stall ended (exit 3: the rig's watchdog, on a shared machine) is run again,
at most --tries times.

    python tools/check_recording.py                       # 60 s at 1 kHz
    python tools/check_recording.py --duration 10 -- --controller configs/controllers/ppi.yaml

Exit status: 0 when every check holds, 1 when one does not, 2 for a bad option.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NoReturn

ROOT = Path(__file__).resolve().parent.parent
PROG = "check_recording"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{PROG}: error: {message}\n")


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < v <= 3600:
        raise argparse.ArgumentTypeError(f"must be in (0, 3600], got {text!r}")
    return v


def _tries(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1 <= v <= 10:
        raise argparse.ArgumentTypeError(f"must be in 1..10, got {text!r}")
    return v


def figure(value: float | None, unit: str) -> str:
    """A measured figure for a person: 4 significant digits (a timing statistic's float
    noise, 0.1283199999999997 us, is not information), "n/a" where there is none."""
    if value is None or value != value:  # (NaN)
        return "n/a"
    return f"{value:.4g} {unit}"


def main(argv: list[str] | None = None) -> int:
    ap = _Parser(prog=PROG, description=__doc__,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=_positive, default=60.0,
                    help="the run's length in seconds (default 60)")
    ap.add_argument("--rate-hz", type=_positive, default=1000.0,
                    help="the loop's rate (default 1000)")
    ap.add_argument("--tries", type=_tries, default=3,
                    help="runs at most, while a host stall ends them with exit 3 (default 3)")
    ap.add_argument("--keep", type=Path, default=None, metavar="FILE.rrd",
                    help="keep the recording here (default: a temporary file)")
    ap.add_argument("job_args", nargs="*", help="after --: more options for the main job")
    args = ap.parse_args(argv)
    from maglev_hil.telemetry.reader import RecordingError, read

    with tempfile.TemporaryDirectory() as tmp:
        rrd = args.keep or Path(tmp) / "run.rrd"
        cmd = [sys.executable, "-m", "maglev_hil", "--transport", "virtual", "--duration",
               f"{args.duration:g}", "--rate-hz", f"{args.rate_hz:g}", "--record", str(rrd),
               "--json", "--no-progress", *args.job_args]
        for attempt in range(1, args.tries + 1):
            t0 = time.monotonic()
            run = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            wall = time.monotonic() - t0
            out = json.loads(run.stdout) if run.stdout.strip() else {}
            print(f"run {attempt}: exit {run.returncode}, {wall:.1f} s wall", flush=True)
            if run.returncode != 3:
                break
            print("  " + (run.stderr.strip().splitlines() or ["?"])[-1], flush=True)
        if not out:
            print(f"{PROG}: the run printed no summary: {run.stderr.strip()[-300:]}")
            return 1
        t0 = time.monotonic()
        try:
            rec = read(rrd)
        except RecordingError as exc:
            print(f"{PROG}: {exc}")
            return 1
        read_s = time.monotonic() - t0
        m = subprocess.run([sys.executable, "-m", "maglev_hil", "metrics", str(rrd), "--json"],
                           capture_output=True, text=True, cwd=ROOT)
        scored = json.loads(m.stdout)["runs"][0] if m.returncode == 0 else {}
        size_mb = rrd.stat().st_size / 1e6
    final = rec.rows["flags"] & 2 != 0
    cycles_in_file = int((~final).sum())
    t, tel = out["timing"], out["telemetry"]
    slots = round(args.duration * args.rate_hz)
    checks = {
        "exit status 0": run.returncode == 0,
        f"cycles in the file + skipped slots == {slots}":
            cycles_in_file + t["skipped_cycles"] == slots,
        "cycles in the file == the run's": cycles_in_file == t["cycles"],
        "zero dropped blocks": tel["dropped_blocks"] == 0 and tel["blocks"] > 0,
        "metrics digit for digit": scored.get("metrics") == out["metrics"],
        "timing digit for digit": scored.get("timing") == t,
    }
    print(f"file: {size_mb:.1f} MB, {rec.rows.size} rows ({cycles_in_file} cycles + the final "
          f"row), read back in {read_s:.2f} s; telemetry {tel['blocks']} blocks, "
          f"{tel['dropped_blocks']} dropped, logging closed in {tel['close_s']:.2f} s")
    print(f"run: {t['cycles']} cycles, {t['skipped_cycles']} skipped, period error p99 "
          f"{figure(t['period_error_us']['p99'], 'us')}, compute p50 "
          f"{figure(t['compute_us']['p50'], 'us')}")
    # repr, not figure(): these lines show that the two agree to the last digit
    for k in ("settling_time_s", "mean_residual_m", "std_residual_m", "energy_j"):
        print(f"  {k:<18} run {out['metrics'][k]!r:<24} file {scored.get('metrics', {}).get(k)!r}")
    for name, ok in checks.items():
        print(f"  {'ok  ' if ok else 'FAIL'} {name}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
