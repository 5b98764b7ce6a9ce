"""`maglev-hil identify`: a rig's parameters from a recording of a closed-loop run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from maglev_hil import exitcodes
from maglev_hil.commands import run as run_command
from maglev_hil.commands._common import fail, positive_float, warn
from maglev_hil.config import CONFIG_DIR, load_plant
from maglev_hil.deps import require
from maglev_hil.files import check_writable, write_text

DESCRIPTION = ("Identify a rig from a recording of a closed-loop run. Fits model (10) with a "
               "first-order coil lag, a constant force and 0 or 1 sample of sensor delay to "
               "the recorded commanded voltage and measured position (multiple shooting, "
               "scipy least_squares), for both gap signs and both delays, and prints each "
               "parameter with its standard deviation: gap sign, coil constant a (the mass "
               "taken as known, weighed: --plant's m_kg or --mass-kg), coil offset b, mu, "
               "coil lag, delay, sensor noise, constant force. --out writes the plant config, "
               "a rig file with the lag and force, and the declared uncertainty range. The "
               "recording: the main job's --log or simulate's --out (.npz or .csv), a .rrd "
               "recording, or an .npz with arrays t, y, u, of a run excited with the main "
               "job's --excite; or, live, --transport and the main job's options: a run "
               "of --duration (default 10 s) under --controller (default: the conservative "
               "ppi_commission) with --excite, its --log then identified (docs/commissioning.md). "
               "--plant is what is known (g0, xi*, the weighed mass; input bounds, initial "
               "state, quantisation and envelope, copied to the output) and the fit's "
               "starting point (a, b, mu).")
#: 2: the recording, a config or an option is bad (one line, no traceback); live (with
#: --transport), the main job's 3, 4 and 5 too.
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT, exitcodes.SAFETY_FAULT,
                 exitcodes.TRANSPORT_ERROR, exitcodes.LOG_INCOMPLETE)
#: the controller a live identification arms by default
LIVE_CONTROLLER = CONFIG_DIR / "controllers" / "ppi_commission.yaml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", type=Path, metavar="RECORDING", nargs="?", default=None,
                   help="the run's record: .npz / .csv of the record schema (--log, "
                        "simulate --out), .rrd (--record), or .npz with arrays t, y, u; "
                        "none with --transport (live)")
    # the main job's options, for the live mode (--transport not required here)
    run_command.add_arguments(p)
    for action in p._actions:
        if action.dest == "transport":
            action.required = False
            action.help = "live: run the main job on this rig link, excited, then identify"
    p.set_defaults(controller=LIVE_CONTROLLER)
    g = p.add_argument_group("identification")
    g.add_argument("--mass-kg", type=positive_float, default=None, metavar="KG",
                   help="the disc's weighed mass (default: --plant's m_kg)")
    g.add_argument("--out", type=Path, default=None, metavar="FILE.yaml",
                   help="write the identified plant config here (maglev-hil --plant), and "
                        "beside it FILE.rig.yaml (with the coil lag and force: --rig-plant) "
                        "and FILE.uncertainty.yaml (a controller config's uncertainty: "
                        "section)")
    g.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def companions(out: Path) -> tuple[Path, Path]:
    """The rig file and the uncertainty file written beside --out."""
    stem = out.with_suffix("")
    return stem.with_name(stem.name + ".rig.yaml"), stem.with_name(stem.name + ".uncertainty.yaml")


def main(args: argparse.Namespace) -> int:
    require("scipy.optimize", "scipy>=1.11")  # DependencyError: one line, before any work
    if args.out is not None:
        if args.out.suffix not in (".yaml", ".yml"):
            return fail(f"--out {args.out}: expected a .yaml file")
        try:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            for path in (args.out, *companions(args.out)):
                check_writable(path)  # fail now; each is written whole after the fit
        except OSError as exc:
            return fail(f"--out {args.out}: {exc.strerror}")
    if (args.recording is None) == (args.transport is None):
        return fail("give a RECORDING, or --transport to record one live (not both)")
    pc = load_plant(args.plant)
    if args.transport is None:
        return _identify(args, pc)
    import shutil

    status, args.recording = _live(args)
    try:
        return status if status != exitcodes.OK else _identify(args, pc)
    finally:
        if args.log is None:  # the record was only a means: --log keeps it
            shutil.rmtree(args.recording.parent, ignore_errors=True)


def _identify(args: argparse.Namespace, pc) -> int:  # noqa: ANN001 - config.PlantConfig
    """Identify args.recording, print the result, write --out."""
    import dataclasses

    from maglev_hil import identify

    try:
        rec = _read(args.recording)
        if args.transport is not None and args.log is None:  # a temporary file: say what
            rec = dataclasses.replace(rec, source=f"a {args.duration:g} s live run on "
                                                  f"--transport {args.transport}")
        log = None if args.quiet else _progress
        result = identify.identify(rec, pc, mass_kg=args.mass_kg, log=log)
    except identify.RecordError as exc:
        return fail(str(exc))
    written = _write(args.out, result, pc) if args.out is not None else []
    if args.json:
        doc = {**result.as_dict(), "uncertainty": identify.uncertainty_set(result),
               "files": [str(p) for p in written]}
        print(json.dumps(doc, allow_nan=False))
    else:
        print(f"identified {result.source}: {result.samples} samples at "
              f"{result.period_s * 1e3:.4g} ms, {result.segments} segments, "
              f"{len(result.fits)} candidates in {result.elapsed_s:.1f} s")
        for line in identify.summary_lines(result):
            print(f"  {line}")
        if written:
            print("wrote " + ", ".join(str(p) for p in written))
    for what in ("gap_sign", "delay"):
        if result.margins[what] < 10.0:
            warn(f"the {what.replace('_', ' ')} is not clear from this record (chi-square "
                 f"margin {result.margins[what]:.3g} < 10): record longer or with more "
                 "excitation")
    return exitcodes.OK


def _live(args: argparse.Namespace) -> tuple[int, Path]:
    """The main job, excited and logged (its summary on stderr: stdout is identify's)."""
    import contextlib
    import tempfile

    log = args.log
    if log is None:
        log = Path(tempfile.mkdtemp(prefix="maglev-identify-")) / "excited.npz"
    run_args = argparse.Namespace(**{**vars(args), "excite": True, "log": log, "json": False})
    if not args.quiet:
        _progress(f"live: {args.duration:g} s on --transport {args.transport} under "
                  f"{Path(args.controller).stem}, excited, logged to {log}")
    with contextlib.redirect_stdout(sys.stderr):
        status = run_command.main(run_args)
    return status, log


def _read(path: Path):  # noqa: ANN202 - identify.Record (imported lazily)
    """The record of a file: .rrd through the telemetry reader, the rest by identify."""
    from maglev_hil import identify

    if path.suffix.lower() != ".rrd":
        return identify.load_record(path)
    from maglev_hil.telemetry.reader import RecordingError, read

    try:
        rec = read(path)
    except RecordingError as exc:
        raise identify.RecordError(str(exc)) from None
    if rec.note:
        warn(rec.note)
    return identify.record_from_rows(rec.rows, str(path))


def _write(out: Path, result, pc) -> list[Path]:  # noqa: ANN001
    from maglev_hil import identify

    rig, unc = companions(out)
    texts = [identify.render_plant(result, pc, companions=f" ({rig.name}, {unc.name})"),
             identify.render_plant(result, pc, rig=True), identify.render_uncertainty(result)]
    for path, text in zip((out, rig, unc), texts, strict=True):
        write_text(path, text)
    return [out, rig, unc]


def _progress(msg: str) -> None:
    print(f"identify: {msg}", file=sys.stderr, flush=True)
