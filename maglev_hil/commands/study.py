"""`maglev-hil study CONFIG.yaml --out DIR [--scheduler ADDRESS]`: seeded sweeps on Dask."""

from __future__ import annotations

import argparse
import ipaddress
import sys
import time
from pathlib import Path

from maglev_hil import exitcodes
from maglev_hil.commands._common import (
    bounded_int,
    config_file,
    config_help,
    fail,
    positive_float,
    warn,
)
from maglev_hil.deps import pyplot, require
from maglev_hil.telemetry.options import exposed

DESCRIPTION = ("Run a control study: seeded sweeps of simulations, on Dask. Sweeps "
               "sampled-data runs over rig mismatch (each parameter, coil lag, "
               "a constant force), sensor noise, period, delay and quantisation, estimator, "
               "discretization, controller and gains, gap sign, and a random family of "
               "mismatched rigs; Table III-style Markdown and PNG plots. Runs on Dask: an "
               "in-process cluster by default or --workers N local processes (both on 127.0.0.1 "
               "only, no dashboard unless --dashboard), or any scheduler with --scheduler. "
               "The numbers do not depend on the workers.")
#: 4: the --scheduler could not be reached.
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT, exitcodes.TRANSPORT_ERROR)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=config_file("studies"), metavar="STUDY",
                   help=config_help("the study file (docs/control-study.md describes its "
                                    "keys)", "studies"))
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="write study.md, study.json and the plots here")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="a running Dask scheduler, e.g. tcp://127.0.0.1:8786 (default: a "
                        "local cluster)")
    p.add_argument("--workers", type=bounded_int(0, 64), default=0, metavar="N",
                   help="local cluster: N worker processes on 127.0.0.1 (default 0: this "
                        "process)")
    p.add_argument("--dashboard", type=dashboard_address, default=None, metavar="[HOST:]PORT",
                   help="local cluster: serve Dask's scheduler dashboard (unauthenticated "
                        "HTTP) at HOST:PORT (default host 127.0.0.1; another address: a "
                        "warning). Default: none")
    p.add_argument("--seeds", type=bounded_int(1, 1000), default=None, metavar="N",
                   help="seeds per point (default: the study file's)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="run length (default: the study file's)")
    p.add_argument("--no-plots", action="store_true", help="tables only (no matplotlib)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                   help="a progress bar on stderr (default: on)")


def dashboard_address(text: str) -> str:
    """An argparse type: PORT or HOST:PORT ([V6]:PORT), HOST an IP address; 'HOST:PORT'."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    port = port if sep else text
    try:
        ipaddress.ip_address(host)
        ok = port.isdigit() and 0 <= int(port) <= 65535
    except ValueError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(f"expected PORT or HOST:PORT with HOST an IP "
                                         f"address, got {text!r}")
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def main(args: argparse.Namespace) -> int:
    from maglev_hil import study as st

    if args.scheduler is not None and args.workers:
        return fail("--workers starts a local cluster; it does not apply with --scheduler")
    if args.scheduler is not None and args.dashboard is not None:
        return fail("--dashboard is the local cluster's; it does not apply with --scheduler")
    if args.dashboard is not None and exposed(args.dashboard.rpartition(":")[0].strip("[]")):
        warn(f"--dashboard {args.dashboard}: listening beyond loopback: anyone who can "
             "reach it sees the cluster, unauthenticated")
    s = st.load_study(args.config, seeds=args.seeds, duration_s=args.duration)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return fail(f"--out {args.out}: {exc.strerror}")
    require("dask.distributed", "dask[distributed]>=2024.1")  # before any work: one line
    if not args.no_plots:
        pyplot()
    t0 = time.perf_counter()
    try:
        results = st.run_tasks(s.tasks, args.scheduler, args.workers, args.progress,
                               dashboard=args.dashboard)
    except OSError as exc:  # a scheduler that cannot be reached
        return fail(f"--scheduler {args.scheduler}: {exc}", exitcodes.TRANSPORT_ERROR)
    summary = st.summarise(s, results)
    summary["wall_time_s"] = round(time.perf_counter() - t0, 1)
    files = st.write(summary, s, args.out, with_plots=not args.no_plots)
    print(f"{s.name}: {len(s.tasks)} tasks, {sum(len(t.seeds) for t in s.tasks)} runs in "
          f"{summary['wall_time_s']:g} s; wrote {', '.join(str(f) for f in files)}",
          file=sys.stderr)
    return exitcodes.OK
