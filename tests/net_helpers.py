"""What a command listens on while it runs: every TCP socket in LISTEN state held by the
process or any of its descendants (psutil, which distributed depends on too)."""

from __future__ import annotations

import ipaddress
import subprocess
import time

import psutil


def listening(pid: int) -> set[tuple[int, str, int]]:
    """(pid, address, port) of the listening TCP sockets of `pid` and its descendants."""
    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.Error:
        return set()
    found = set()
    for p in procs:
        try:
            conns = p.net_connections(kind="tcp")
        except psutil.Error:
            continue
        found |= {(p.pid, c.laddr.ip, c.laddr.port) for c in conns
                  if c.status == psutil.CONN_LISTEN}
    return found


def watch(proc: subprocess.Popen, timeout_s: float = 240.0,
          every_s: float = 0.05) -> set[tuple[int, str, int]]:
    """Everything `proc`'s tree listened on, sampled until it exits (it is waited for)."""
    seen: set[tuple[int, str, int]] = set()
    end = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < end:
        seen |= listening(proc.pid)
        time.sleep(every_s)
    return seen


def beyond_loopback(seen: set[tuple[int, str, int]]) -> list[tuple[int, str, int]]:
    """The sockets of `seen` that a machine elsewhere could reach."""
    return sorted(s for s in seen if not ipaddress.ip_address(s[1].split("%")[0]).is_loopback)
