"""The closed loop through QEMU's UART: the main job over a pty against the firmware on the
emulated Cortex-M4 (`maglev-hil rig --qemu`), beside the same run against the Python rig
(`maglev-hil rig --pty`), at each rate, interleaved; per run the exit status, the
controller's metrics and how many armed cycles the rig spent without a fresh command
(Status page 0's missed_commands). docs/firmware.md has the figures.

    python tools/bench_qemu_loop.py [--rates 1000,500] [--rounds 2] [--duration 10]
    python tools/bench_qemu_loop.py --byte-time      # QEMU's UART, host to firmware

--byte-time measures the receive path alone: N bytes of idle fill (0x00, which SPEC §4
allows between frames) and a GetVersion sent at once, the time to its ControlReply, per
byte; a CoilCommand is 12 bytes, so a rate holds only while 12 of these fit in a period
with the host's own time beside them.

The shared machine's settings (docs/rig.md): the rig's watchdog 250 ms, the host's safety
config `shared-machine` (a sensor timeout of 200 ms at any rate). At 250 Hz the tuned
controllers are refused by the pre-arm check (they declare their uncertainty at 1 ms): pass
--controller ft_ppi_experiment.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tool_args import OneLineParser, positive

ROOT = Path(__file__).resolve().parents[1]
RIGS = {"qemu": ["--qemu"], "python": ["--pty"]}


def one_run(rig: str, rate_hz: float, duration_s: float, seed: int, where: Path,
            controller: str | None = None) -> dict[str, Any]:
    """One host run against one rig (its sensor noise seeded by `seed`): the host's JSON
    summary's figures."""
    cmd = [sys.executable, "-m", "maglev_hil", "rig", *RIGS[rig], "--rate-hz", f"{rate_hz:g}",
           "--watchdog-ms", "250", "--seed", str(seed)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)
    try:
        assert proc.stdout is not None
        port = proc.stdout.readline().strip()
        if not port:
            why = proc.stderr.read() if proc.stderr else ""
            raise RuntimeError(f"{rig} rig gave no port: {why}")
        host = [sys.executable, "-m", "maglev_hil", "--transport", "serial", "--port", port,
                "--watchdog-ms", "250", "--reply-timeout-ms", "200", "--safety", "shared-machine",
                "--rate-hz", f"{rate_hz:g}", "--duration", f"{duration_s:g}", "--json"]
        if controller:
            host += ["--controller", controller]
        t0 = time.monotonic()
        h = subprocess.run(host, capture_output=True, text=True, cwd=ROOT,
                           timeout=duration_s + 60)
        wall = time.monotonic() - t0
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    errors = [ln for ln in h.stderr.splitlines() if ln.startswith("maglev-hil: error")]
    out: dict[str, Any] = {"rig": rig, "rate_hz": rate_hz, "seed": seed, "status": h.returncode,
                           "error": errors[0] if errors else None, "wall_s": round(wall, 1)}
    try:
        s = json.loads(h.stdout)
    except json.JSONDecodeError:
        return out
    m, t, status = s["metrics"], s["timing"], (s.get("rig") or {}).get("status") or {}
    armed = t["cycles"]
    out.update(settling_s=m["settling_time_s"], rise_s=m["rise_time_s"],
               overshoot_um=m["overshoot_m"] * 1e6, iae_um_s=m["iae_m_s"] * 1e6,
               final_abs_x1_um=m["final_abs_x1_m"] * 1e6,
               std_residual_um=None if m["std_residual_m"] is None
               else m["std_residual_m"] * 1e6, cycles=armed,
               deadline_misses=t["deadline_misses"],
               missed_commands=status.get("missed_commands"),
               missed_share=None if not armed or status.get("missed_commands") is None
               else status["missed_commands"] / armed,
               rtt_p50_us=s["link"]["rtt_us"]["p50"], rtt_p99_us=s["link"]["rtt_us"]["p99"])
    return out


def byte_time_us(port: str, fill: int = 600, rounds: int = 7) -> dict[str, Any]:
    """The receive path's time per byte: `fill` zero bytes and a GetVersion at once, then
    the time until the firmware's ControlReply, over fill + 12 bytes; median of `rounds`."""
    import termios
    import tty

    import firmware_protocol as fp
    from firmware_protocol.serial_mapping import encode_serial

    fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd, termios.TCSANOW)
    per_byte = []
    try:
        for k in range(rounds + 1):  # the first one also drains what queued before the open
            termios.tcflush(fd, termios.TCIFLUSH)
            frame = encode_serial(fp.Control(k & 0xF, fp.Opcode.GET_VERSION, 0x200))
            dec = fp.serial_mapping.StreamDecoder(check_counters=False)
            t0 = time.monotonic_ns()
            os.write(fd, bytes(fill) + frame)
            got = None
            while got is None and time.monotonic_ns() - t0 < 5e9:
                select.select([fd], [], [], 0.1)
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    continue
                for m in dec.feed(data, 0):
                    if isinstance(m, fp.ControlReply) and m.counter == k & 0xF:
                        got = time.monotonic_ns()
            if got is None:
                raise RuntimeError("no reply to GetVersion within 5 s")
            if k:
                per_byte.append((got - t0) / 1e3 / (fill + len(frame)))
            time.sleep(0.05)
    finally:
        os.close(fd)
    med = statistics.median(per_byte)
    return {"fill_bytes": fill, "us_per_byte": [round(x, 2) for x in per_byte],
            "median_us_per_byte": round(med, 2), "command_us": round(12 * med, 1),
            "max_rate_hz": round(1e6 / (12 * med))}


def _rates(text: str) -> list[float]:
    try:
        rates = [float(r) for r in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of rates: {text!r}") from None
    if not all(1.0 <= r <= 10_000.0 for r in rates):
        raise argparse.ArgumentTypeError(f"rates must be in [1, 10000] Hz: {text!r}")
    return rates


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=_rates, default="1000,500",
                    help="comma-separated rates [Hz] (default: 1000,500)")
    ap.add_argument("--rounds", type=int, choices=range(1, 101), metavar="N", default=2)
    ap.add_argument("--duration", type=positive, metavar="S", default=10.0)
    ap.add_argument("--controller", default=None)
    ap.add_argument("--json", action="store_true", help="one JSON list on stdout")
    ap.add_argument("--byte-time", action="store_true",
                    help="measure the firmware's receive path through QEMU's UART instead")
    args = ap.parse_args(argv)
    if args.byte_time:
        proc = subprocess.Popen([sys.executable, "-m", "maglev_hil", "rig", "--qemu"],
                                stdout=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            assert proc.stdout is not None
            print(json.dumps(byte_time_us(proc.stdout.readline().strip())))
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(15)
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rnd in range(args.rounds):
            for rate in args.rates:
                for name in RIGS:
                    row = one_run(name, rate, args.duration, rnd, Path(tmp), args.controller)
                    rows.append(row)
                    if not args.json:
                        print(json.dumps(row), flush=True)
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
