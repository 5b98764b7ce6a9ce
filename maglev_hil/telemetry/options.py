"""The telemetry options every command that runs a loop shares (`--rerun`, `--record`), and the
sinks they make. Light: nothing here imports Rerun.

    add_telemetry_arguments(parser)         # once, in the command's add_arguments
    sinks = telemetry_sinks(args, meta)     # list[Sink]; TelemetryOptionError: one line, exit 2

`--rerun MODE` (repeatable): ``spawn[=PORT]`` starts a viewer (on 127.0.0.1:PORT, default
9876) and streams to it; ``connect[=URL]`` streams to a viewer or server at URL (default
rerun+http://127.0.0.1:9876/relay; a bare PORT or HOST:PORT is accepted, and the older
/proxy path too); ``serve[=ADDR]`` runs a Rerun relay (a gRPC server) in the logging
process that viewers connect to, bound to 127.0.0.1:9876 unless ADDR (PORT, HOST:PORT or
[V6]:PORT) says otherwise (an address beyond loopback: one warning line); ``web[=PORT]``
serves Rerun's web viewer on 127.0.0.1:PORT (default 9090) and its data from a relay on
127.0.0.1:PORT+1, and prints the page's URL (`telemetry.web`). `spawn` reuses a
viewer on its port only if maglev-hil started it (anything else listening there is refused,
exit 2). `--record FILE.rrd` writes the recording to a private temporary, renamed onto
FILE.rrd only when complete. Several at once, each its own stream: a slow one never holds
up another.
"""

from __future__ import annotations

import argparse
import ipaddress
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

DEFAULT_PORT = 9876
#: `--rerun web`'s page (Rerun's own default web-viewer port); its relay is on the next port.
DEFAULT_WEB_PORT = 9090
LOOPBACK = "127.0.0.1"
SCHEMES = ("rerun", "rerun+http", "rerun+https")
#: A viewer's (or relay's) gRPC endpoint: /relay since rerun-sdk 0.47, which still accepts
#: the older /proxy.
ENDPOINT = "/relay"
ENDPOINTS = (ENDPOINT, "/proxy")


class TelemetryOptionError(ValueError):
    """A telemetry option that cannot be honoured: one line for the user, exit 2."""


@dataclass(frozen=True)
class Output:
    """One telemetry output: `kind` is record, spawn, connect, serve or web (`port`: the
    page's; its relay listens on `relay_port`)."""

    kind: str
    target: str  # the file, the URL, or HOST:PORT
    host: str = ""
    port: int = 0

    @property
    def label(self) -> str:
        """How the user asked for it (for warnings and the summary)."""
        if self.kind == "record":
            return f"--record {self.target}"
        return f"--rerun {self.kind}={self.target}"

    @property
    def live(self) -> bool:
        return self.kind != "record"

    @property
    def relay_port(self) -> int:
        """The port of the gRPC server a viewer reads from (web: the page's port + 1)."""
        return self.port + 1 if self.kind == "web" else self.port

    @property
    def relay_url(self) -> str:
        """The gRPC endpoint a viewer reads from (connect: the target)."""
        if self.kind == "connect":
            return self.target
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"rerun+http://{host}:{self.relay_port}{ENDPOINT}"

    @property
    def url(self) -> str:
        """Where a viewer finds it: the web page for web, else the gRPC endpoint."""
        if self.kind == "web":
            from maglev_hil.telemetry.web import page_url

            return page_url(self.host, self.port, self.relay_url)
        return self.relay_url


def _port(text: str, what: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: not a port number: {text!r}") from None
    if not 1 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"{what}: port must be in 1..65535, got {p}")
    return p


def _host_port(text: str, what: str, default_host: str) -> tuple[str, int]:
    """PORT, HOST:PORT, [V6]:PORT or HOST (an IP address literal, or localhost)."""
    host, port = default_host, DEFAULT_PORT
    if text.startswith("["):
        inner, sep, rest = text[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            raise argparse.ArgumentTypeError(f"{what}: expected [ADDR]:PORT, got {text!r}")
        host = inner
        if rest:
            port = _port(rest[1:], what)
    elif text.isdigit():
        port = _port(text, what)
    elif text.count(":") == 1:
        h, p = text.split(":")
        host = h or default_host
        port = _port(p, what)
    elif text:
        host = text
    if host == "localhost":
        host = LOOPBACK
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{what}: {host!r} is not an IP address (give 127.0.0.1, ::1 or an interface's "
            "address)") from None
    return host, port


def _connect_url(text: str) -> str:
    if not text:
        return f"rerun+http://{LOOPBACK}:{DEFAULT_PORT}{ENDPOINT}"
    if "://" not in text:  # PORT or HOST:PORT
        host, port = _host_port(text, "connect", LOOPBACK)
        host = f"[{host}]" if ":" in host else host
        return f"rerun+http://{host}:{port}{ENDPOINT}"
    u = urlsplit(text)
    if u.scheme not in SCHEMES:
        raise argparse.ArgumentTypeError(
            f"connect: URL scheme must be one of {', '.join(s + '://' for s in SCHEMES)}, "
            f"got {text!r}")
    try:
        u.port  # noqa: B018 - validates the port
    except ValueError:
        raise argparse.ArgumentTypeError(f"connect: bad port in {text!r}") from None
    if not u.hostname:
        raise argparse.ArgumentTypeError(f"connect: no host in {text!r}")
    if u.path not in (*ENDPOINTS, ""):
        raise argparse.ArgumentTypeError(
            f"connect: the path must be {ENDPOINT} (a Rerun viewer's endpoint; /proxy is also "
            f"accepted), got {u.path!r}")
    return text if u.path else text.rstrip("/") + ENDPOINT


def parse_rerun(text: str) -> Output:
    """An argparse type for --rerun: spawn[=PORT], connect[=URL], serve[=ADDR], web[=PORT]."""
    mode, _, value = text.partition("=")
    if mode == "web":
        port = _port(value, "web") if value else DEFAULT_WEB_PORT
        if port == 65535:
            raise argparse.ArgumentTypeError("web: its relay takes PORT+1: give at most 65534")
        return Output("web", f"{LOOPBACK}:{port}", LOOPBACK, port)
    if mode == "spawn":
        port = _port(value, "spawn") if value else DEFAULT_PORT
        return Output("spawn", f"{LOOPBACK}:{port}", LOOPBACK, port)
    if mode == "connect":
        return Output("connect", _connect_url(value))
    if mode == "serve":
        host, port = _host_port(value, "serve", LOOPBACK)
        shown = f"[{host}]" if ":" in host else host
        return Output("serve", f"{shown}:{port}", host, port)
    raise argparse.ArgumentTypeError(
        f"expected spawn[=PORT], connect[=URL], serve[=[HOST:]PORT] or web[=PORT], got "
        f"{text!r}")


def parse_record(text: str) -> Output:
    """An argparse type for --record: a path ending in .rrd."""
    if Path(text).suffix.lower() != ".rrd":
        raise argparse.ArgumentTypeError(f"must end in .rrd (a Rerun recording), got {text!r}")
    return Output("record", text)


def add_telemetry_arguments(parser: argparse.ArgumentParser) -> None:
    """--rerun (repeatable) and --record, in their own help group."""
    g = parser.add_argument_group(
        "telemetry (Rerun; runs in the logging process, never in the loop's; see "
        "docs/telemetry.md)")
    g.add_argument("--rerun", metavar="MODE", type=parse_rerun, action="append", default=[],
                   help="stream to the Rerun viewer, repeatable: spawn[=PORT] (start a "
                        "viewer), connect[=URL] (default rerun+http://127.0.0.1:9876/relay), "
                        "serve[=[HOST:]PORT] (a gRPC server, bound to 127.0.0.1:9876 unless "
                        "given; beyond loopback: a warning), web[=PORT] (Rerun's web viewer "
                        "on 127.0.0.1:PORT, default 9090, its data on PORT+1; prints the "
                        "page's URL). spawn uses a viewer already on "
                        "its port only if maglev-hil started it. A viewer that is missing, "
                        "slow or gone costs dropped telemetry blocks (counted in the "
                        "summary), never the loop")
    g.add_argument("--record", metavar="FILE.rrd", type=parse_record, default=None,
                   help="write the Rerun recording to FILE.rrd: every cycle, the run's "
                        "configuration and timing record ('maglev-hil metrics', 'report' "
                        "and 'simulate --from' read it); renamed into place only complete")
    g.add_argument("--trigger", metavar="EXPR", action="append", default=[],
                   help="single shot, repeatable: on the first cycle that matches EXPR "
                        "(fault, deadline, FIELD>V or FIELD<V: x1, u, x2 or a record field, "
                        "SI units), keep the rows from pre= s before it to post= s after it "
                        "(default 0.5 each) as a recording of its own, out=FILE.rrd or "
                        "beside --record as FILE.trigger.rrd, and mark it on the live "
                        "outputs; e.g. --trigger 'x1>0.0005,pre=0.2,post=0.1'")


def outputs(args: argparse.Namespace) -> list[Output]:
    """The outputs asked for, checked: no duplicate, no two servers on one port."""
    outs: list[Output] = list(getattr(args, "rerun", None) or [])
    if getattr(args, "record", None) is not None:
        outs.append(args.record)
    seen: set[tuple[str, str]] = set()
    ports: dict[int, str] = {}
    for o in outs:
        if (o.kind, o.target) in seen:
            raise TelemetryOptionError(f"{o.label}: given twice")
        seen.add((o.kind, o.target))
        if o.kind in ("spawn", "serve", "web"):
            for port in sorted({o.port, o.relay_port}):
                if port in ports:
                    raise TelemetryOptionError(
                        f"{o.label}: port {port} is also {ports[port]}'s; give one of them "
                        "another port (e.g. serve=9877)")
                ports[port] = o.label
    return outs


def telemetry_sinks(args: argparse.Namespace, meta: dict[str, Any],
                    linger: bool = False) -> list[Any]:
    """The sinks for --rerun / --record (none: Rerun is never imported), one recording id
    for all. The .rrd file is created and a server's address tried now, so a bad path or a
    taken port fails before the run. `meta`: `telemetry.meta.build(...)`, with
    ``run["period_s"]`` and ``run["free_run"]`` for the derived timing series. `linger`:
    servers stay up after close (an offline write; see `logging.offline`); the other
    outputs close as usual."""
    import uuid

    outs = outputs(args)
    triggers = _triggers(args)  # a bad expression fails before anything is made
    if not outs and not triggers:
        return []
    from maglev_hil.files import Staged
    from maglev_hil.telemetry.sink import RerunSink

    rid = str(uuid.uuid4())
    sinks = []
    for o in outs:
        staged = None
        if o.kind == "record":
            try:
                staged = Staged(o.target)
            except OSError as exc:
                raise TelemetryOptionError(
                    f"--record: {o.target}: {exc.strerror or exc}") from None
        elif o.kind == "serve":
            _try_bind(o)
            _warn_if_exposed(o)
        elif o.kind == "web":
            _try_bind(o)
            _try_bind(o, o.relay_port)
        elif o.kind == "spawn":
            _check_spawn_port(o)
        # only a server lingers: a file is closed (its footer written) before its rename
        sinks.append(RerunSink(o, meta, rid, linger=linger and o.kind in ("serve", "web"),
                               staged=staged))
    try:
        return sinks + _trigger_sinks(triggers, meta, [s for s in sinks if s.output.live])
    except TelemetryOptionError:
        for s in sinks:  # the --record temporary made above goes too
            if s.staged is not None:
                s.staged.discard()
        raise


def _triggers(args: argparse.Namespace) -> list[tuple[Any, str]]:
    """--trigger's expressions parsed, each with its file: out= or beside --record."""
    from maglev_hil.telemetry.trigger import default_out, parse_trigger

    record = getattr(args, "record", None)
    taken = {record.target: "--record"} if record is not None else {}
    out = []
    for text in getattr(args, "trigger", None) or []:
        t = parse_trigger(text)
        path = t.out or default_out(None if record is None else record.target)
        if path is None:
            raise TelemetryOptionError(f"--trigger {text}: where to? give out=FILE.rrd, or "
                                       "--record FILE.rrd (the capture goes beside it)")
        if path in taken:
            raise TelemetryOptionError(f"--trigger {text}: {path} is also {taken[path]}'s "
                                       "file; give it out=FILE.rrd")
        taken[path] = f"--trigger {text}"
        out.append((t, path))
    return out


def _trigger_sinks(triggers: list[tuple[Any, str]], meta: dict[str, Any],
                   live: list[Any]) -> list[Any]:
    from maglev_hil.files import Staged
    from maglev_hil.telemetry.trigger import TriggerSink

    sinks = []
    for t, path in triggers:
        try:
            staged = Staged(path)
        except OSError as exc:
            raise TelemetryOptionError(f"--trigger {t.text}: {path}: "
                                       f"{exc.strerror or exc}") from None
        sinks.append(TriggerSink(t, path, meta, staged, live))
    return sinks


def exposed(host: str) -> bool:
    """Whether a server bound to `host` is reachable from beyond this machine."""
    try:
        return not ipaddress.ip_address(host).is_loopback
    except ValueError:
        return True


def _warn_if_exposed(o: Output) -> None:
    import sys

    if exposed(o.host):
        print(f"maglev-hil: warning: {o.label}: listening on {o.target}, beyond loopback: "
              "anyone who can reach it can read the telemetry, unauthenticated",
              file=sys.stderr, flush=True)


def _check_spawn_port(o: Output) -> None:
    """`spawn=PORT` streams only to a viewer maglev-hil started: a port that something else
    listens on is refused now (exit 2), not streamed to."""
    from maglev_hil.telemetry.viewer import listener_is_our_viewer, port_open

    if port_open(o.host, o.port) and not listener_is_our_viewer(o.port):
        raise TelemetryOptionError(
            f"{o.label}: something other than a Rerun viewer started by maglev-hil listens "
            f"on {o.target}; stop it or give spawn another port")


def _try_bind(o: Output, port: int | None = None) -> None:
    """Bind (without listening) and release the server's address: a taken port or an
    address of no interface here is a usage error now rather than a warning later."""
    port = o.port if port is None else port
    try:
        try_bind(o.host, port)
    except OSError as exc:
        shown = f"[{o.host}]" if ":" in o.host else o.host
        raise TelemetryOptionError(f"{o.label}: cannot listen on {shown}:{port}: "
                                   f"{exc.strerror or exc}") from None


def try_bind(host: str, port: int) -> None:
    """OSError if a server could not listen on host:port now (taken, or no such address)."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))


def summary(reports: list[dict[str, Any]], close_s: float | None = None) -> dict[str, Any]:
    """The summary's "telemetry" object from the sinks' reports (see docs/telemetry.md);
    `close_s`: how long the logging process took to finish after the loop."""
    tel = [r for r in reports if r.get("kind") == "telemetry"]
    return {
        "close_s": close_s,
        "rows": max((r["rows"] for r in tel), default=0),
        "blocks": max((r["blocks"] for r in tel), default=0),
        "dropped_blocks": sum(r["dropped_blocks"] for r in tel),
        "dropped_rows": sum(r["dropped_rows"] for r in tel),
        "outputs": [{k: v for k, v in r.items() if k != "kind"} for r in tel],
        "triggers": [{k: v for k, v in r.items() if k != "kind"} for r in reports
                     if r.get("kind") == "trigger"],
    }
