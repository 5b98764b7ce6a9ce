"""The plant behind the C rig (`maglev_hil/rig/c/c_rig.c`): the rig model's plant, support and
sensor, served over two pipes, and the rig's own record.

Records in (24 bytes, little-endian): kind ``S`` (a sample at t_ns: answered with the
reading) or ``U`` (the firmware drives upper_mv from t_ns on), the firmware's state and
faults, upper_mv (int32), t_ns (int64), the frame index (int64). A sample is answered with
16 bytes: the reading in nm (int64) and whether there is one (uint8, then 7 bytes of 0).

The plant is the same as the Python rig's (`maglev_hil.rig.Rig`): `plant.advance` (RK4, sub-
steps of at most `SUBSTEP_S`) from x0, resting on the support at min(x0, 0), the voltage
clamped to the driver's bounds, the seeded sensor. Each sample writes a record row as the
Python rig does (t_ns, frame, x1, x2, upper_v, state, faults), so the same assertions read
both rigs' records. Ends at end of input; then the record (`rig_*` arrays, .npz) if a path
was given. The record is the Python rig's fixed-size ring: with a path, a writer thread
takes every row out as it comes (`rig.logwriter`), so memory stays bounded however long the
C rig runs, and the plant never stalls on a growing buffer. `--rt-priority`/`--cpu`: the
plant takes the real-time set-up of `realtime.setup_realtime` first (its lines on stderr as
``rt (plant): ...``), so the writer inherits the priority and the CPU.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import struct
import sys
from pathlib import Path

from maglev_hil.config import DEFAULT_PLANT, load_plant
from maglev_hil.plant import advance
from maglev_hil.realtime import setup_realtime
from maglev_hil.rig.logwriter import LogWriter
from maglev_hil.rig.model import SUBSTEP_S
from maglev_hil.rig.record import RigRecord
from maglev_hil.sensor import SimulatedSensor

_IN = struct.Struct("<cBBxiqq")
_OUT = struct.Struct("<qB7x")


class PipePlant:
    """The plant of `Rig` without its firmware: the C state machine decides the voltage."""

    def __init__(self, plant_path: Path = DEFAULT_PLANT, seed: int = 0,
                 noise_std_m: float | None = None) -> None:
        pc = load_plant(plant_path)
        self.params = pc.params
        self.sensor = SimulatedSensor(pc.sensor, seed, noise_std_m)
        self.floor = min(pc.x0[0], 0.0)
        self.x1, self.x2 = pc.x0
        self.u_min, self.u_max = pc.params.u_min, pc.params.u_max
        self.u = 0.0
        self.t_ns = 0
        self.record = RigRecord()

    def to(self, t_ns: int) -> None:
        if t_ns <= self.t_ns:
            return
        dt = (t_ns - self.t_ns) / 1e9
        x1, x2 = advance(self.x1, self.x2, self.u, dt, self.params,
                         max(1, math.ceil(dt / SUBSTEP_S - 1e-9)))
        if x1 < self.floor:
            x1, x2 = self.floor, max(x2, 0.0)
        self.x1, self.x2, self.t_ns = x1, x2, t_ns

    def drive(self, t_ns: int, upper_mv: int) -> None:
        self.to(t_ns)
        self.u = min(self.u_max, max(self.u_min, upper_mv * 1e-3))

    def sample(self, t_ns: int, frame: int, state: int, faults: int) -> float:
        self.to(t_ns)
        self.record.append(t_ns, frame, self.x1, self.x2, self.u, state, faults)
        return self.sensor.measure(self.x1)


def serve(plant: PipePlant, rx: object, tx: object) -> None:
    """Answer records from `rx` (binary file) on `tx` until end of input."""
    read, write, flush = rx.read, tx.write, tx.flush  # type: ignore[attr-defined]
    size = _IN.size
    while True:
        rec = read(size)
        if len(rec) < size:
            return
        kind, state, faults, mv, t_ns, frame = _IN.unpack(rec)
        if kind == b"U":
            plant.drive(t_ns, mv)
            continue
        y = plant.sample(t_ns, frame, state, faults)
        ok = y == y
        nm = round(y * 1e9) if ok and -9e9 < y * 1e9 < 9e9 else 0
        write(_OUT.pack(nm, 1 if ok else 0))
        flush()


def _report(line: str) -> None:
    print(line.replace("rt: ", "rt (plant): ", 1), file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="the C rig's plant (internal)")
    p.add_argument("--plant", type=Path, default=DEFAULT_PLANT)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-std", type=float, default=None)
    p.add_argument("--log", type=Path, default=None)
    p.add_argument("--rt-priority", type=int, default=None)
    p.add_argument("--cpu", type=int, default=None)
    args = p.parse_args(argv)
    if args.rt_priority is not None:  # the rig's set-up (the writer thread inherits it)
        setup_realtime(args.rt_priority, args.cpu, report=_report)
    for sig in (signal.SIGINT, signal.SIGTERM):  # the C rig ends the run: end of input
        signal.signal(sig, signal.SIG_IGN)
    plant = PipePlant(args.plant, args.seed, args.noise_std)
    writer = None if args.log is None else LogWriter(args.log, {"rig": plant.record}).start()
    try:
        with contextlib.suppress(BrokenPipeError):  # the C rig is gone: the record stays
            serve(plant, sys.stdin.buffer, sys.stdout.buffer)
    finally:
        if writer is not None:
            writer.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
