"""`maglev-hil hub [--port PORT] [--relay-port PORT]`: Rerun's web viewer and a relay for a lab
session, outliving the runs that stream to it (`--rerun connect`).

The hub is the `rerun` executable the SDK ships, run as `rerun --serve-web --bind 127.0.0.1`
(a web server for the page and a gRPC relay, both on loopback only), in this process's
foreground: it ends with Ctrl-C or SIGTERM (exit 0), and a hub that cannot start (a taken
port, no executable, one that exits at start) is one line, exit 2. A relay that dies
mid-session is one line, exit 4: the runs streaming to it lose their telemetry, never their
loop.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import subprocess
import sys
import tempfile
import time
from types import FrameType

from maglev_hil import exitcodes
from maglev_hil.argtypes import bounded_int
from maglev_hil.commands._common import fail

DESCRIPTION = ("Serve the web viewer and a relay for a lab session. Rerun's web viewer on "
               "127.0.0.1:--port and a relay on 127.0.0.1:--relay-port that successive runs "
               "stream to with --rerun connect=RELAY_PORT; it keeps their recordings (up to "
               "--memory-limit) until Ctrl-C. Prints the page's URL.")
EXIT_STATUSES = (exitcodes.OK, exitcodes.BAD_INPUT, exitcodes.TRANSPORT_ERROR)
START_WAIT_S = 20.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    from maglev_hil.telemetry.options import DEFAULT_PORT, DEFAULT_WEB_PORT

    port = bounded_int(1, 65535)
    p.add_argument("--port", type=port, default=DEFAULT_WEB_PORT, metavar="PORT",
                   help=f"the web viewer's port on 127.0.0.1 (default {DEFAULT_WEB_PORT})")
    p.add_argument("--relay-port", type=port, default=DEFAULT_PORT, metavar="PORT",
                   help=f"the relay's port on 127.0.0.1, what runs give --rerun connect= "
                        f"(default {DEFAULT_PORT}: plain --rerun connect)")
    p.add_argument("--memory-limit", default="1GiB", metavar="SIZE",
                   help="how much of the session's recordings the relay keeps for pages "
                        "opened late, oldest dropped first (default 1GiB; e.g. 512MiB)")


def hub_command(exe: list[str], port: int, relay_port: int, memory_limit: str) -> list[str]:
    """The rerun command line of a hub: both servers bound to loopback."""
    from maglev_hil.telemetry.options import LOOPBACK

    return [*exe, "--serve-web", "--bind", LOOPBACK, "--port", str(relay_port),
            "--web-viewer-port", str(port), "--server-memory-limit", memory_limit]


def main(args: argparse.Namespace) -> int:
    from maglev_hil.telemetry.options import ENDPOINT, LOOPBACK, try_bind
    from maglev_hil.telemetry.viewer import _last_line, listeners, port_open, viewer_command
    from maglev_hil.telemetry.web import page_url

    if args.port == args.relay_port:
        return fail(f"--port and --relay-port are both {args.port}; give two ports")
    for what, port in (("--port", args.port), ("--relay-port", args.relay_port)):
        try:
            try_bind(LOOPBACK, port)
        except OSError as exc:
            return fail(f"{what} {port}: cannot listen on {LOOPBACK}:{port}: "
                        f"{exc.strerror or exc}")
    exe = viewer_command()
    if exe is None:
        return fail("no Rerun executable found (pip install rerun-sdk, or set "
                    "$MAGLEV_HIL_VIEWER)")
    stop = _on_signals()
    with tempfile.TemporaryFile() as err:
        cmd = hub_command(exe, args.port, args.relay_port, args.memory_limit)
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=err, env=_quiet_env())
        except OSError as exc:
            return fail(f"{exe[0]}: {exc.strerror or exc}")
        try:
            end = time.monotonic() + START_WAIT_S
            while not (port_open(LOOPBACK, args.port) and port_open(LOOPBACK, args.relay_port)
                       and proc.pid in listeners(args.relay_port)):
                if proc.poll() is not None:
                    err.seek(0)
                    return fail(f"the hub's rerun exited at start ({proc.returncode}): "
                                f"{_last_line(err.read())}")
                if stop.is_set() or time.monotonic() > end:
                    return (exitcodes.OK if stop.is_set() else
                            fail(f"the hub did not listen within {START_WAIT_S:g} s"))
                time.sleep(0.05)
            relay = f"rerun+http://{LOOPBACK}:{args.relay_port}{ENDPOINT}"
            print(f"maglev-hil hub: the web viewer: {page_url(LOOPBACK, args.port, relay)}",
                  file=sys.stderr)
            print(f"maglev-hil hub: runs stream to it with --rerun connect={args.relay_port}"
                  " (Ctrl-C ends the hub)", file=sys.stderr, flush=True)
            while not stop.wait(0.2):
                if proc.poll() is not None:
                    err.seek(0)
                    return fail(f"the hub's relay exited ({proc.returncode}): "
                                f"{_last_line(err.read())}", exitcodes.TRANSPORT_ERROR)
            return exitcodes.OK
        finally:
            _end(proc)


class _Flag:
    """Set by SIGINT / SIGTERM; waited on with a timeout (a plain Event's wait would not
    wake for a signal handler on the main thread)."""

    def __init__(self) -> None:
        self.value = False

    def set(self) -> None:
        self.value = True

    def is_set(self) -> bool:
        return self.value

    def wait(self, timeout_s: float) -> bool:
        time.sleep(timeout_s)
        return self.value


def _on_signals() -> _Flag:
    flag = _Flag()

    def handler(signum: int, frame: FrameType | None) -> None:
        flag.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return flag


def _quiet_env() -> dict[str, str]:
    import os

    return {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "off")}


def _end(proc: subprocess.Popen[bytes]) -> None:
    """Stop the hub's rerun: SIGTERM, then SIGKILL after 5 s."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(OSError):
                proc.kill()
            proc.wait()
