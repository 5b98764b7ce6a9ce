"""`maglev-hil simulate`: one offline run of the closed loop, a summary or one JSON object."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from maglev_hil import exitcodes, records
from maglev_hil.commands._common import (
    PROG,
    add_config_arguments,
    bounded_int,
    config_file,
    config_help,
    fail,
    non_negative_float,
    positive_float,
    warn,
)
from maglev_hil.config import (
    DEFAULT_CONTROLLER,
    DEFAULT_PLANT,
    ConfigError,
    load_controller,
    load_plant,
)
from maglev_hil.files import check_writable
from maglev_hil.logging.offline import write_offline
from maglev_hil.plant import DEFAULT_SUBSTEPS
from maglev_hil.telemetry import (
    TelemetryOptionError,
    add_telemetry_arguments,
    outputs,
    telemetry_sinks,
)
from maglev_hil.telemetry import summary as telemetry_summary
from maglev_hil.telemetry.scores import sim_metrics

if TYPE_CHECKING:
    import numpy as np

#: The most samples one simulation may hold (10 series of float64: ~8 GB); beyond this a
#: --duration / --period-s pair is a typo, not a plan.
MAX_SAMPLES = 100_000_000

DESCRIPTION = ("Simulate the closed loop offline. 'continuous' integrates the paper's "
               "continuous-time loop (consistent implicit scheme at a fine step, ideal sensor); "
               "'sampled' runs the controller at period T with zero-order hold, sensor noise "
               "and the velocity estimator, as on the rig.")
#: 1: the state left the envelope; 5: --record could not be written.
EXIT_STATUSES = (exitcodes.OK, exitcodes.DIVERGED, exitcodes.BAD_INPUT,
                 exitcodes.LOG_INCOMPLETE)

def _x0(text: str) -> tuple[float, float]:
    import math

    try:
        x1, x2 = (float(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected X1,X2 in metres and m/s (e.g. -5e-3,0), got {text!r}") from None
    if not (math.isfinite(x1) and math.isfinite(x2)):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return x1, x2

def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--rig-plant", type=config_file("rigs", "plant"), default=None,
                   metavar="CONFIG",
                   help=config_help("the plant the disc obeys, if not --plant (which stays the "
                                    "controller's and estimator's model): a plant config plus "
                                    "optional 'coil: {tau_s}' and 'disturbance: {force_n}'; "
                                    "its sensor section is the rig's", "rigs", "plant"))
    # None: not given (the defaults below, or a recording's with --from)
    p.set_defaults(plant=None, controller=None)
    p.add_argument("--from", dest="from_file", type=Path, default=None, metavar="FILE.rrd",
                   help="re-run a recording (of simulate, or of the main job: sampled, with "
                        "its period, noise and seed) from the configuration it carries; "
                        "options given as well override the recording's")
    p.add_argument("--mode", choices=("continuous", "sampled"), default=None,
                   help="default: sampled")
    p.add_argument("--feedback", choices=("true", "estimated"), default=None,
                   help="feed the controller the true state (ideal sensor) or the noisy "
                        "measured position and the estimated velocity (default: true in "
                        "continuous mode, estimated in sampled mode)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="simulated time in seconds (default: 10)")
    p.add_argument("--period-s", type=positive_float, default=None, metavar="T",
                   help="controller period (sampled; default: the controller config's) or "
                        "integration step (continuous; default: 1e-5)")
    p.add_argument("--discretization", choices=("explicit", "implicit"), default=None,
                   help="default: the controller config's (continuous mode: implicit)")
    p.add_argument("--noise-std", type=non_negative_float, default=None, metavar="M",
                   help="sensor noise standard deviation in metres (default: the plant "
                        "config's)")
    p.add_argument("--command-resolution", type=non_negative_float, default=None,
                   metavar="V", dest="command_resolution",
                   help="the step in which the link carries a command, in volts: each "
                        "command rounded to it (and clamped to the rig's input bounds) is "
                        "what the coil gets and the estimator is told, as the main job does "
                        "(default: 0, exact, the virtual rig; 0.001: a serial or CAN link's "
                        "1 mV)")
    p.add_argument("--seed", type=bounded_int(0), default=None, metavar="N",
                   help="noise seed, >= 0 (default: 0)")
    p.add_argument("--x0", type=_x0, default=None, metavar="X1,X2",
                   help="initial state in m and m/s, e.g. --x0 -5e-3,0 (default: the plant "
                        "config's)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="write the run's record to FILE (.npz or .csv; the same fields as "
                        "the main job's --log)")
    p.add_argument("--json", action="store_true",
                   help="print exactly one JSON object on stdout instead of a summary")
    add_telemetry_arguments(p)


#: The run settings a recording can supply, and their defaults.
_SETTINGS = {"mode": "sampled", "feedback": None, "duration": 10.0, "period_s": None,
             "discretization": None, "noise_std": None, "seed": 0, "x0": None,
             "command_resolution": 0.0}


def _recorded_settings(rec: Any) -> dict[str, Any]:
    """A recording's run settings as simulate's options (a main-job run: sampled, at its
    period, with its noise and seed)."""
    run = rec.run
    if rec.kind == "simulate":
        x0 = run.get("x0")
        return {"mode": run.get("mode"), "feedback": run.get("feedback"),
                "duration": run.get("duration_s"), "period_s": run.get("period_s"),
                "discretization": run.get("discretization"),
                # the noise as an override only if it was one (else: the rig file's own)
                "noise_std": (run.get("noise_std_m") if run.get("noise_std_given", True)
                              else None), "seed": run.get("seed"),
                "x0": x0,
                "command_resolution": run.get("command_resolution_v")}
    return {"mode": "sampled", "duration": run.get("duration_s"),
            "period_s": run.get("period_s"), "noise_std": run.get("noise_std_m"),
            "seed": run.get("seed")}


def _checked_settings(rec: Any) -> dict[str, Any] | str:
    """The recording's settings through the command line's own validators (each option's
    type and choices, as if given as text), or the one-line reason one is refused."""
    probe = argparse.ArgumentParser(add_help=False)
    add_arguments(probe)
    actions = {a.dest: a for a in probe._actions}
    out: dict[str, Any] = {}
    for key, value in _recorded_settings(rec).items():
        if value is None:
            continue
        action = actions[key]
        flag = action.option_strings[0]
        if key == "x0" and isinstance(value, (list, tuple)) and len(value) == 2:
            value = ",".join(map(repr, value))
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            return (f"its stored {flag}: expected a {'pair' if key == 'x0' else 'value'}, "
                    f"got {type(value).__name__} {str(value)[:40]}")
        text = str(value)
        try:
            parsed = action.type(text) if callable(action.type) else text
        except (argparse.ArgumentTypeError, ValueError) as exc:
            return f"its stored {flag}: {exc}"
        if action.choices is not None and parsed not in action.choices:
            return (f"its stored {flag}: {text[:40]!r} is not one of "
                    f"{', '.join(map(str, action.choices))}")
        out[key] = parsed
    return out


def main(args: argparse.Namespace) -> int:
    if args.from_file is None:
        return _main(args)
    from maglev_hil.telemetry.meta import ConfigTexts
    from maglev_hil.telemetry.reader import RecordingError, read

    try:
        rec = read(args.from_file)
    except RecordingError as exc:
        return fail(f"--from: {exc}")
    if rec.note:
        warn(f"--from: {rec.note}")
    if rec.kind not in ("simulate", "run"):
        return fail(f"--from {args.from_file}: a recording of kind {rec.kind!r}; simulate "
                    "re-runs recordings of simulate and of the main job")
    settings = _checked_settings(rec)
    if isinstance(settings, str):
        return fail(f"--from {args.from_file}: {settings}")
    for k, v in settings.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    with ConfigTexts(rec.meta) as paths:
        for name in ("plant", "controller"):
            if getattr(args, name) is None:
                if name not in paths:
                    return fail(f"--from {args.from_file}: the recording carries no {name} "
                                "config")
                setattr(args, name, paths[name])
        if getattr(args, "rig_plant", None) is None and "rig_plant" in paths:
            args.rig_plant = paths["rig_plant"]
        try:
            return _main(args)
        except ConfigError as exc:  # a stored config: named as the recording's, not a temp
            msg = str(exc)
            for name, path in paths.items():
                msg = msg.replace(str(path), f"--from {args.from_file}: its {name} config")
            return fail(msg)


def _main(args: argparse.Namespace) -> int:
    from maglev_hil.sim import RunSpec, simulate

    for k, v in _SETTINGS.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    args.plant = args.plant or DEFAULT_PLANT
    args.controller = args.controller or DEFAULT_CONTROLLER
    if args.out is not None and args.out.suffix.lower() not in (".npz", ".csv"):
        return fail(f"--out {args.out}: unknown format {args.out.suffix!r} (use .npz or .csv)")
    pc = load_plant(args.plant)
    cc = load_controller(args.controller)
    if args.x0 is not None and not (abs(args.x0[0]) < pc.envelope.x1_m
                                    and abs(args.x0[1]) < pc.envelope.x2_mps):
        return fail(f"--x0: {args.x0[0]},{args.x0[1]} lies outside the envelope |x1| < "
                    f"{pc.envelope.x1_m} m, |x2| < {pc.envelope.x2_mps} m/s of {pc.source}")
    spec = RunSpec(mode=args.mode, duration_s=args.duration, period_s=args.period_s,
                   discretization=args.discretization, feedback=args.feedback,
                   noise_std_m=args.noise_std, seed=args.seed, x0=args.x0,
                   command_resolution_v=args.command_resolution)
    resolved = spec.resolved(pc, cc)
    step = resolved.period_s
    if args.duration / step > MAX_SAMPLES:
        return fail(f"--duration {args.duration:g} s at a {step:g} s step is "
                    f"{args.duration / step:.3g} samples (at most {MAX_SAMPLES:.0e})")
    if step > args.duration:
        return fail(f"--period-s {step:g} is longer than --duration {args.duration:g}")
    if args.out is not None:
        try:
            check_writable(args.out)  # fail now, not after the run; written whole after it
        except OSError as exc:
            return fail(f"--out {args.out}: {exc.strerror}")
    try:
        sinks = telemetry_sinks(args, _recording_meta(args, resolved, cc),
                                linger=any(o.kind in ("serve", "web") for o in outputs(args)))
    except TelemetryOptionError as exc:
        return fail(str(exc))
    from maglev_hil.config import load_rig_plant  # --rig-plant: the plant the disc obeys
    rig = None if getattr(args, "rig_plant", None) is None else load_rig_plant(args.rig_plant)
    rec = simulate(pc, cc, spec, rig)
    # continuous mode has an ideal sensor: its residual is the true state's, not a noise floor
    ideal = args.mode == "continuous"
    rows = to_records(rec)
    # the energy: the rig's own coil force on its effective input (simulate_family's)
    metrics = sim_metrics(rows, pc.params, ideal, rig, resolved.period_s,
                          resolved.substeps or DEFAULT_SUBSTEPS)
    extra = {"diverged": rec.diverged,
             "diverged_at_s": float("nan") if rec.diverged_at_s is None else rec.diverged_at_s}
    if args.out is not None:
        try:
            records.save(rows, args.out, extra)
        except OSError as exc:
            return fail(f"--out {args.out}: {exc.strerror}")
    written = write_offline(sinks, rows, extra, linger=any(
        getattr(s, "linger", False) for s in sinks)) if sinks else None
    result = {"diverged": rec.diverged, "diverged_at_s": rec.diverged_at_s,
              "metrics": metrics, "run": {**rec.info, "residual_of": "true" if ideal
                                          else "measured"},
              "out_file": None if args.out is None else str(args.out),
              "telemetry": telemetry_summary(written.reports if written else [])}
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        _print_summary(result, args.out)
    status = exitcodes.DIVERGED if rec.diverged else exitcodes.OK
    if written is not None and written.error is not None:
        status = fail(f"--record: {written.error}", exitcodes.LOG_INCOMPLETE)
    if written is not None and written.process is not None:
        _serve_until_interrupted(written)
    return status


def _recording_meta(args: argparse.Namespace, spec: Any, cc: Any) -> dict[str, Any]:
    from maglev_hil.telemetry import meta

    run = {"mode": spec.mode, "controller": cc.name, "duration_s": spec.duration_s,
           "period_s": spec.period_s, "discretization": spec.discretization,
           "feedback": spec.feedback, "noise_std_m": spec.noise_std_m,
           "noise_std_given": args.noise_std is not None, "seed": spec.seed,
           "x0": list(spec.x0), "substeps": spec.substeps,
           "command_resolution_v": spec.command_resolution_v,
           "free_run": True}  # plant time only: no wall-clock period to err from
    return meta.build("simulate", {"plant": args.plant, "controller": args.controller,
                                   "rig_plant": getattr(args, "rig_plant", None)}, run)


def _serve_until_interrupted(written: Any) -> None:
    """A served simulation stays up (in the writer's child) until Ctrl-C or SIGTERM."""
    import signal

    from maglev_hil.logging.offline import stop

    print(f"{PROG}: serving the recording until Ctrl-C", file=sys.stderr, flush=True)
    old = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt))
    try:
        written.process.join()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        stop(written)


def to_records(rec) -> np.ndarray:  # noqa: ANN001 - sim.SimRecord
    """A simulation as rows of the one record schema (a cycle per controller sample)."""
    import numpy as np

    n = len(rec)
    k = np.arange(n)
    return records.build(n, cycle=k, slot=k, t_s=rec.t, y_m=rec.y, x1_hat_m=rec.x1_hat,
                         x2_hat_mps=rec.x2_hat, z=rec.z, u_ctrl_v=rec.u, u_cmd_v=rec.u,
                         x1_true_m=rec.x1, x2_true_mps=rec.x2, enable=True,
                         flags=records.FLAG_FRAME)

def _fmt(v: object, unit: str) -> str:
    return "n/a" if v is None else f"{v:.4g} {unit}"

def _print_summary(r: dict, out: Path | None) -> None:
    run, m = r["run"], r["metrics"]
    print(f"{run['controller']}: {run['mode']}, {run['discretization']}, "
          f"T = {run['period_s']:g} s, feedback {run['feedback']}, "
          f"noise {run['sensor_noise_std_m']:g} m, seed {run['seed']}, "
          f"{run['duration_s']:g} s")
    if r["diverged"]:
        print(f"DIVERGED at t = {r['diverged_at_s']:.4f} s (state left the envelope)")
    of = run["residual_of"]
    print(f"  settling time (5 %)   {_fmt(m['settling_time_s'], 's')}")
    print(f"  overshoot             {_fmt(m['overshoot_m'], 'm')}")
    print(f"  mean residual 8-10 s  {_fmt(m['mean_residual_m'], 'm')} ({of})")
    print(f"  std residual 8-10 s   {_fmt(m['std_residual_m'], 'm')} ({of})")
    print(f"  energy (16)           {_fmt(m['energy_j'], 'J')}")
    print(f"  final |x1|            {_fmt(m['final_abs_x1_m'], 'm')}")
    if out is not None:
        print(f"  record written to {out}")

PROG_NAME = f"{PROG} simulate"
