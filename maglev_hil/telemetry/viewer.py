"""Starting a Rerun viewer for `--rerun spawn` (in the logging process, on its telemetry
thread): the viewer the SDK ships (or `rerun` on PATH, or $MAGLEV_HIL_VIEWER), listening on
127.0.0.1 only, in its own session so it outlives the run. Every way it can fail is a
`ViewerUnavailable` with a one-line reason; nothing here waits longer than `wait_s`.

A viewer already on the port is used only if maglev-hil started it: each viewer started is
registered (its pid and start time, in $XDG_RUNTIME_DIR/maglev-hil/viewers/PORT.json, else
~/.cache's), and what listens on the port must be that process. Anything else listening
there is refused: streaming a run to whatever took the port would hand it the telemetry.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from maglev_hil.files import staged
from maglev_hil.telemetry.options import LOOPBACK

VIEWER_ENV = "MAGLEV_HIL_VIEWER"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_SOURCE = re.compile(r" at \S+\.rs:\d+(:\d+)?")


class ViewerUnavailable(RuntimeError):
    """The viewer cannot be started or did not come up; str() is the one-line reason."""


def port_open(host: str, port: int, timeout_s: float = 0.2) -> bool:
    """Whether something accepts TCP connections at host:port."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def _registry(port: int) -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or str(Path.home() / ".cache")
    return Path(base) / "maglev-hil" / "viewers" / f"{port}.json"


def listeners(port: int) -> set[int]:
    """The pids listening on TCP `port` (any address) that this user may see."""
    import psutil

    try:
        conns = psutil.net_connections("tcp")
    except (psutil.Error, OSError):
        return set()
    return {c.pid for c in conns if c.status == psutil.CONN_LISTEN and c.laddr
            and c.laddr.port == port and c.pid is not None}


def _started_at(pid: int) -> float | None:
    import psutil

    try:
        return float(psutil.Process(pid).create_time())
    except (psutil.Error, OSError):
        return None


def _register(port: int, pid: int) -> None:
    """Note the viewer we started on `port` (a later spawn on that port may use it)."""
    path = _registry(port)
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        with staged(path, "w", encoding="utf-8") as fh:
            json.dump({"pid": pid, "started": _started_at(pid)}, fh)


def listener_is_our_viewer(port: int) -> bool:
    """Whether what listens on `port` is the viewer maglev-hil last started there."""
    try:
        note = json.loads(_registry(port).read_text(encoding="utf-8"))
        pid, started = int(note["pid"]), float(note["started"])
    except (OSError, ValueError, KeyError, TypeError):
        return False
    now = _started_at(pid)
    return pid in listeners(port) and now is not None and abs(now - started) < 0.05


def viewer_command() -> list[str] | None:
    """The viewer executable: $MAGLEV_HIL_VIEWER, the SDK's bundled binary, or PATH's."""
    if os.environ.get(VIEWER_ENV):
        return [os.environ[VIEWER_ENV]]
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / "rerun"
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    found = shutil.which("rerun")
    return [found] if found else None


def no_display() -> str | None:
    """Why a native window cannot open here (Linux without X11 or Wayland), or None."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    return None


def spawn_viewer(port: int, wait_s: float = 10.0) -> int | None:
    """Make sure a viewer listens on 127.0.0.1:port: one maglev-hil started there earlier is
    used as it is (None), else one is started (its pid). ViewerUnavailable when it cannot
    be, or when something else holds the port."""
    if port_open(LOOPBACK, port):
        if listener_is_our_viewer(port):
            return None
        raise ViewerUnavailable(f"something other than a viewer started by maglev-hil "
                                f"listens on {LOOPBACK}:{port}")
    if os.environ.get(VIEWER_ENV) is None and (why := no_display()) is not None:
        raise ViewerUnavailable(why)
    cmd = viewer_command()
    if cmd is None:
        raise ViewerUnavailable("no Rerun viewer found (pip install rerun-sdk, or set "
                                f"${VIEWER_ENV})")
    # its stderr goes to an unlinked file: read if it dies at start, never a pipe that
    # would break (and kill it) when this process exits
    with tempfile.TemporaryFile() as err:
        try:
            proc = subprocess.Popen(
                [*cmd, "--port", str(port), "--bind", LOOPBACK, "--hide-welcome-screen",
                 "--expect-data-soon"],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                start_new_session=True)
        except OSError as exc:
            raise ViewerUnavailable(f"{cmd[0]}: {exc.strerror or exc}") from None
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            if port_open(LOOPBACK, port) and proc.pid in listeners(port):
                _register(port, proc.pid)
                return proc.pid
            if proc.poll() is not None:
                err.seek(0)
                raise ViewerUnavailable(f"the viewer exited at start ({proc.returncode}): "
                                        f"{_last_line(err.read())}")
            time.sleep(0.05)
    raise ViewerUnavailable(f"the viewer did not listen on {LOOPBACK}:{port} within "
                            f"{wait_s:g} s")


def _last_line(data: bytes) -> str:
    """The viewer's last error line, without colours and source locations, shortened."""
    lines = [_SOURCE.sub("", _ANSI.sub("", ln)).strip()
             for ln in data.decode("utf-8", "replace").splitlines()]
    lines = [ln for ln in lines if ln]
    errors = [ln for ln in lines if "error" in ln.lower()]
    return ((errors or lines)[-1][:160] if lines else "(no message)")
