#!/usr/bin/env python3
"""The residual over a wire beside the same run in process, to see whether the estimator
knows what the coil got.

A CoilCommand carries the voltage in 1 mV steps (firmware_protocol/SPEC.md §1), so the
coil gets the command rounded; an estimator told the unrounded command sees the rounding
error as an unexplained acceleration. Per seed, side by side on this machine:

  link        `maglev-hil rig --pty --seed N` and the main job over the pty
              (`--transport serial --watchdog-ms 250 --safety shared-machine`, docs/rig.md),
              10 s in real time: the residual's standard deviation over 8-10 s, from the
              measured position, as the run's summary gives it
  in process  `maglev-hil simulate` of the same controller and plant with the same seed,
              commands in the wire's 1 mV steps (`--command-resolution 0.001`) and the
              position in the wire's 2 um steps (the rig's sensor, `--rig-plant`): what the
              link run should give if the wire costs nothing else
  exact       the same simulation with commands carried exactly (the virtual rig's)
  loop, told  the main job's loop in free-run on a virtual rig that rounds each command to
              1 mV as the wire does, its estimator told the command as the wire carries it
              (`LinkTraits.applied_voltage`, as over the link) or the unrounded command (what
              the loop told it before the fix): the rounding's cost without any timing

and the link's figure as a ratio of the in-process one. `--host-tree DIR[,DIR...]` runs the
rig process and the host from other checkouts too (e.g. the code before a change: `git
worktree add /tmp/before REV`), interleaved with this one's run by run, `--rounds` times;
the simulations always run from this checkout. The link's run is real time on a shared
machine: its deadline misses, skipped slots, late and lost frames and round trips are
printed beside it, and the medians over the rounds after the runs.

    python tools/bench_command_resolution.py [--seeds 0,1] [--rounds 1]
        [--controller ppi_tuned] [--host-tree DIR[,DIR...]] [--json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml
from tool_args import OneLineParser, positive

from maglev_hil.config import DEFAULT_CONTROLLER

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
DURATION_S = 10.0  # the paper's window, 8-10 s, needs 10 s (a shorter run has no residual)


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s]
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated integers, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"seeds >= 0, got {text!r}")
    return seeds


def _env(tree: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(tree)}


def _commit(tree: Path) -> str:
    r = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
                       capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain",
                            "--untracked-files=no"], capture_output=True, text=True).stdout
    return (r.stdout.strip() or "unknown") + ("+changes" if dirty.strip() else "")


def link_run(tree: Path, seed: int, controller: str, duration: float) -> dict[str, Any]:
    """One run of the main job over a pty against the rig process (both from `tree`)."""
    env = _env(tree)
    rig = subprocess.Popen([PY, "-m", "maglev_hil", "rig", "--pty", "--seed", str(seed),
                            "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env=env)
    assert rig.stdout is not None and rig.stderr is not None
    path = rig.stdout.readline().strip()
    try:
        if not path.startswith("/dev/"):
            raise RuntimeError(f"the rig did not start: {rig.stderr.read()[-300:]}")
        proc = subprocess.run([PY, "-m", "maglev_hil", "--transport", "serial", "--port", path,
                               "--watchdog-ms", "250", "--safety", "shared-machine",
                               "--controller", controller, "--duration", f"{duration:g}",
                               "--json"], capture_output=True, text=True, env=env,
                              timeout=duration * 4 + 120)
    finally:
        rig.send_signal(signal.SIGTERM)
        rig.communicate(timeout=60)
    out = json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}
    m, t, link = out.get("metrics") or {}, out.get("timing") or {}, out.get("link") or {}
    error = next((ln for ln in proc.stderr.splitlines() if "error:" in ln), None)
    rtt = link.get("rtt_us") or {}
    return {"status": proc.returncode, "error": error,
            "std_residual_m": m.get("std_residual_m"), "settling_s": m.get("settling_time_s"),
            "deadline_misses": t.get("deadline_misses"),
            "skipped_cycles": t.get("skipped_cycles"),
            "late_frames": link.get("late_frames"), "lost_frames": link.get("lost_frames"),
            "rtt_p50_us": rtt.get("p50"), "rtt_p99_us": rtt.get("p99")}


def wire_sensor_plant(tmp: Path) -> Path:
    """The packaged plant with its sensor's readings in the wire's position steps (SPEC §1):
    the rig the host sees through a SensorFrame."""
    from firmware_protocol import POSITION_RESOLUTION_M
    from maglev_hil.config import DEFAULT_PLANT

    d = yaml.safe_load(DEFAULT_PLANT.read_text())
    d["sensor"]["quantization_m"] = POSITION_RESOLUTION_M
    path = tmp / "wire_sensor.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def simulated(seed: int, controller: str, rig_plant: Path, resolution_v: float,
              duration: float) -> float | None:
    proc = subprocess.run([PY, "-m", "maglev_hil", "simulate", "--controller", controller,
                           "--rig-plant", str(rig_plant), "--seed", str(seed),
                           "--duration", f"{duration:g}",
                           "--command-resolution", f"{resolution_v:g}", "--json"],
                          capture_output=True, text=True, env=_env(ROOT), check=True)
    return json.loads(proc.stdout)["metrics"]["std_residual_m"]


def loop_told(seed: int, controller: str, rig_plant: Path, rounded: bool,
              duration: float) -> float | None:
    """The residual std of the loop in free-run on a virtual rig whose coil gets each
    command rounded to the wire's 1 mV; the estimator told it rounded, or unrounded."""
    import numpy as np

    from maglev_hil.config import (
        DEFAULT_PLANT,
        load_controller,
        load_plant,
        load_rig_plant,
        resolve_config,
    )
    from maglev_hil.control import build_controller, build_estimator
    from maglev_hil.link.codec import volts_on_wire
    from maglev_hil.loop import ControlLoop
    from maglev_hil.metrics import compute_metrics
    from maglev_hil.safety import SafetyConfig, Supervisor
    from maglev_hil.transport.base import DriveCommand
    from maglev_hil.transport.virtual import VirtualTransport

    class WireRig(VirtualTransport):
        def _write(self, cmd: DriveCommand) -> None:
            super()._write(cmd._replace(upper_v=volts_on_wire(cmd.upper_v)))

        def _carried(self, upper_v: float) -> float:
            return volts_on_wire(upper_v) if rounded else upper_v

    pc = load_plant(DEFAULT_PLANT)
    cc = load_controller(resolve_config(controller, "controllers"))
    n = round(duration / 1e-3)
    tr = WireRig(pc, seed=seed, free_run=True, rig_plant=load_rig_plant(rig_plant))
    tr.open()
    tr.arm()
    rows: list[tuple[float, float]] = []

    def push(*row: Any) -> bool:
        rows.append((row[2], row[3]))  # rig time, measured position
        return True

    est = build_estimator(cc, pc, 1e-3)
    loop = ControlLoop(tr, est, build_controller(cc, pc, 1e-3, estimator=est),
                       Supervisor(SafetyConfig()), push, 1e-3, n + 1, free_run=True)
    loop.run()
    tr.close()
    t, y = np.array(rows[:-1]).T
    std = float(compute_metrics(t, None, y).std_residual_m)
    return std if std == std else None


def _um(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e6:.2f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "n/a" if a is None or not b else f"{a / b:.3f}"


def table(res: dict[str, Any]) -> str:
    out = [f"Residual std over 8-10 s [um]: {res['controller']}, simulations "
           f"{res['sim_commit']}; {res['machine']}, {res['date']}", "",
           "| host and rig | seed | round | link (pty) | in process, 1 mV | link / in process | "
           "exact commands | loop, told the wire's / the unrounded | link run | "
           "deadline misses (skipped) | late / lost frames | rtt p50 / p99 [us] |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lk = r["link"]
        ratio = _ratio(lk["std_residual_m"], r["sim_1mv_m"])
        end = "completed" if lk["status"] == 0 else f"exit {lk['status']}: {lk['error']}"
        out.append(f"| {r['tree']} | {r['seed']} | {r['round']} | {_um(lk['std_residual_m'])} | "
                   f"{_um(r['sim_1mv_m'])} | {ratio} | {_um(r['sim_exact_m'])} | "
                   f"{_um(r['loop_rounded_m'])} / {_um(r['loop_unrounded_m'])} | {end} | "
                   f"{lk['deadline_misses']} ({lk['skipped_cycles']}) | {lk['late_frames']} / "
                   f"{lk['lost_frames']} | {lk['rtt_p50_us']} / {lk['rtt_p99_us']} |")
    out += ["", "| host and rig | seed | link, median of rounds | in process, 1 mV | "
            "link / in process |", "|---|---|---|---|---|"]
    for m in res["medians"]:
        ratio = _ratio(m["link_m"], m["sim_1mv_m"])
        out.append(f"| {m['tree']} | {m['seed']} | {_um(m['link_m'])} | {_um(m['sim_1mv_m'])} | "
                   f"{ratio} |")
    return "\n".join(out)


def _trees(text: str) -> list[Path]:
    return [Path(t) for t in text.split(",") if t]


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=_seeds, default=[0, 1], help="noise seeds (0,1)")
    p.add_argument("--rounds", type=int, default=1, help="link runs per seed and tree (1)")
    p.add_argument("--duration", type=positive, default=DURATION_S,
                   help="seconds per run (10: the residual is over 8-10 s; shorter runs "
                        "have none)")
    p.add_argument("--controller", default=DEFAULT_CONTROLLER.stem,
                   help=f"a controller config, by name or path (the main job's default, "
                        f"{DEFAULT_CONTROLLER.stem})")
    p.add_argument("--host-tree", type=_trees, default=[],
                   help="other checkouts the rig process and the host also run from")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))  # this checkout's package, whatever is installed
    trees = [*args.host_tree, ROOT]
    for tree in trees:
        if not (tree / "maglev_hil" / "__main__.py").is_file():
            p.error(f"--host-tree {tree}: not a maglev-hil checkout")
    if not 1 <= args.rounds <= 100:
        p.error("--rounds: 1..100")
    label = {t: f"{_commit(t)} ({t})" for t in trees}
    load0 = os.getloadavg()[0]
    rows: list[dict[str, Any]] = []
    sims: dict[int, tuple[float | None, ...]] = {}
    d = args.duration
    with tempfile.TemporaryDirectory() as tmp:
        rig_plant = wire_sensor_plant(Path(tmp))
        for seed in args.seeds:
            sims[seed] = (simulated(seed, args.controller, rig_plant, 1e-3, d),
                          simulated(seed, args.controller, rig_plant, 0.0, d),
                          loop_told(seed, args.controller, rig_plant, True, d),
                          loop_told(seed, args.controller, rig_plant, False, d))
        for rnd in range(1, args.rounds + 1):
            for seed in args.seeds:
                for tree in trees:  # interleaved: each tree meets the same weather
                    rows.append({"tree": label[tree], "seed": seed, "round": rnd,
                                 "link": link_run(tree, seed, args.controller, d),
                                 "sim_1mv_m": sims[seed][0], "sim_exact_m": sims[seed][1],
                                 "loop_rounded_m": sims[seed][2],
                                 "loop_unrounded_m": sims[seed][3]})
    medians = []
    for tree in trees:
        for seed in args.seeds:
            got = [r["link"]["std_residual_m"] for r in rows
                   if r["tree"] == label[tree] and r["seed"] == seed
                   and r["link"]["std_residual_m"] is not None]
            medians.append({"tree": label[tree], "seed": seed,
                            "link_m": statistics.median(got) if got else None,
                            "sim_1mv_m": sims[seed][0]})
    res = {"controller": args.controller, "sim_commit": _commit(ROOT),
           "machine": f"{platform.node()}, {platform.machine()}, {os.cpu_count()} CPUs, "
                      f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at "
                      "the end",
           "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
           "rows": rows, "medians": medians}
    print(json.dumps(res) if args.json else table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
