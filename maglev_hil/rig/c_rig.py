"""`maglev-hil rig --pty --firmware c`: the rig process built on the C state machine of
firmware_protocol/c/ (the code a firmware author flashes), with the Python model's plant.

Builds `rig/c/c_rig.c` with firmware_protocol's C files (gcc, C99, cached by the sources'
hash), then runs it with the plant server (`rig.plant_pipe`) on two pipes: the C harness owns
the pty, the 1 kHz clock and every protocol decision; the plant only integrates, measures
and records. Prints what the Python rig prints (the pty path; the JSON summary at exit);
`--log` is the plant's per-cycle record (`rig_*`, the same columns as the Python rig's).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from types import FrameType
from typing import Any

import firmware_protocol
from firmware_protocol import OVERVOLTAGE_NONE

HERE = Path(__file__).resolve().parent
PROTOCOL_C = Path(firmware_protocol.__file__).resolve().parent / "c"
SOURCES = (HERE / "c" / "c_rig.c", PROTOCOL_C / "maglev_protocol.c", PROTOCOL_C / "mp_rig.c")
HEADERS = (PROTOCOL_C / "maglev_protocol.h", PROTOCOL_C / "mp_rig.h")
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic")
#: How long the C rig, then its plant, may take to end once asked (then SIGKILL, said).
STOP_S = 10.0


class CRigError(RuntimeError):
    """The C rig could not be built or started (one line)."""


def build(cache: Path | None = None) -> Path:
    """The C rig's executable, compiled unless a build of these very sources exists."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        raise CRigError("the C rig needs a C compiler (gcc or cc on PATH)")
    missing = [str(p) for p in (*SOURCES, *HEADERS) if not p.is_file()]
    if missing:
        raise CRigError(f"the C rig's sources are missing: {', '.join(missing)}")
    digest = hashlib.sha256()
    for p in (*SOURCES, *HEADERS):
        digest.update(p.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    root = cache or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    exe = root / "maglev-hil" / f"c_rig-{digest.hexdigest()[:16]}"
    if exe.is_file():
        return exe
    exe.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=exe.parent) as tmp:
        out = Path(tmp) / "c_rig"
        proc = subprocess.run([gcc, *CFLAGS, f"-I{PROTOCOL_C}", *map(str, SOURCES), "-o",
                               str(out)], capture_output=True, text=True)
        if proc.returncode != 0:
            first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), "failed")
            raise CRigError(f"building the C rig failed: {first[:200]}")
        out.replace(exe)
    return exe


def _kill(proc: subprocess.Popen[Any], what: str) -> None:
    if proc.poll() is None:
        print(f"maglev-hil rig: {what} did not end within {STOP_S:g} s of being asked; "
              "killed", file=sys.stderr, flush=True)
        with contextlib.suppress(ProcessLookupError):
            proc.kill()


def run(args: Any, period_s: float, watchdog_ms: int, cpu: int | None) -> int:
    """Run the C rig for the `maglev-hil rig` arguments; its exit status."""
    exe = build()
    to_plant_r, to_plant_w = os.pipe()
    from_plant_r, from_plant_w = os.pipe()
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "plant.npz"
        plant_argv = [sys.executable, "-m", "maglev_hil.rig.plant_pipe", "--plant",
                      str(args.plant), "--seed", str(args.seed)]
        if args.log is not None:  # a record kept only when asked for: the run is open-ended
            plant_argv += ["--log", str(log)]
        if args.rt:  # applied by the plant itself, before it starts its log writer
            plant_argv += ["--rt-priority", str(max(1, args.rt_priority - 1))]
            plant_argv += [] if cpu is None else ["--cpu", str(cpu)]
        if args.noise_std is not None:
            plant_argv += ["--noise-std", repr(args.noise_std)]
        plant = subprocess.Popen(plant_argv, stdin=to_plant_r, stdout=from_plant_w)
        duration_ms = 0 if args.duration is None else max(1, round(args.duration * 1e3))
        ov = getattr(args, "overvoltage_v", None)
        crig = subprocess.Popen(
            [str(exe), str(round(period_s * 1e6)), str(watchdog_ms), str(args.boot_epoch),
             str(duration_ms), str(to_plant_w), str(from_plant_r),
             str(OVERVOLTAGE_NONE if ov is None else round(ov * 1e3)),
             # the C rig's own real-time set-up (mlockall cannot be done from outside)
             str(args.rt_priority if args.rt else 0), str(-1 if cpu is None else cpu)],
            pass_fds=(to_plant_w, from_plant_r), stdout=subprocess.PIPE, text=True)
        for fd in (to_plant_r, to_plant_w, from_plant_r, from_plant_w):
            os.close(fd)

        killer: list[threading.Timer] = []

        def forward(signum: int, frame: FrameType | None) -> None:
            with contextlib.suppress(ProcessLookupError):
                crig.send_signal(signal.SIGTERM)
            if not killer:  # the end is bounded, whatever the C rig or its plant waits on
                killer.append(threading.Timer(STOP_S, _kill, (crig, "the C rig")))
                killer[0].start()

        old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            assert crig.stdout is not None
            path = crig.stdout.readline().strip()
            if not path.startswith("/dev/"):
                crig.wait(10)
                plant.wait(10)
                raise CRigError(f"the C rig did not start (exit {crig.returncode})")
            print(path, flush=True)
            out = crig.stdout.read()
            crig.wait()
            try:
                plant.wait(STOP_S)  # it ends at the end of its input
            except subprocess.TimeoutExpired:
                _kill(plant, "its plant")
                plant.wait()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            for t in killer:
                t.cancel()
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        summary = json.loads(lines[-1]) if lines else {}
        if args.log is not None and log.is_file():
            shutil.copyfile(log, args.log if str(args.log).endswith(".npz")
                            else f"{args.log}.npz")
            print(f"maglev-hil rig: log written to {args.log}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0 if crig.returncode == 0 else 4
