"""What a user's machine does beside a run, for the benchmarks: busy CPU processes and a
writer that saves and syncs a file in a loop (a compile, an editor's save, a package install).

Each load process dies with the process that started it (PR_SET_PDEATHSIG), so a benchmark
killed mid-round leaves nothing spinning. `BackgroundLoad` starts them and stops them on exit:

    with BackgroundLoad(busy=1, writers=1):
        ...  # the timed work
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Sequence
from types import TracebackType

#: A pure CPU spinner; argv[1]: the parent's pid (it exits if that is not its parent).
SPINNER = """\
import ctypes, os, sys
ctypes.CDLL(None).prctl(1, 9, 0, 0, 0)
if os.getppid() != int(sys.argv[1]):
    sys.exit()
while True:
    pass
"""

#: Writes argv[3] MiB to the file argv[2] and fsyncs it, again and again.
WRITER = """\
import ctypes, os, sys
ctypes.CDLL(None).prctl(1, 9, 0, 0, 0)
if os.getppid() != int(sys.argv[1]):
    sys.exit()
path, mib = sys.argv[2], int(sys.argv[3])
block = os.urandom(1 << 20)
while True:
    with open(path, "wb") as f:
        for _ in range(mib):
            f.write(block)
        f.flush()
        os.fsync(f.fileno())
"""

#: The writer's file size, as a user's save or a build's output might be.
WRITER_MIB = 64


def _spawn(code: str, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-I", "-c", code, str(os.getpid()), *args],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def start_load(n: int, cpus: Iterable[int] | None = None) -> list[subprocess.Popen[bytes]]:
    """N spinners (pinned to `cpus` if given); the caller stops them (`stop_load`)."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(n):
            p = _spawn(SPINNER)
            procs.append(p)
            if cpus is not None:
                os.sched_setaffinity(p.pid, set(cpus))
    except BaseException:
        stop_load(procs)
        raise
    return procs


def stop_load(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    """Kill and reap every load process (never raises for one already gone)."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(OSError):
                p.kill()
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=10)


def dead(procs: Sequence[subprocess.Popen[bytes]]) -> list[int]:
    """The pids of load processes that have exited (the load is not what was asked)."""
    return [p.pid for p in procs if p.poll() is not None]


class BackgroundLoad:
    """`busy` spinners and `writers` syncing writers for the length of a `with` block."""

    def __init__(self, busy: int = 1, writers: int = 1, mib: int = WRITER_MIB,
                 cpus: Iterable[int] | None = None) -> None:
        self.busy, self.writers, self.mib, self.cpus = busy, writers, mib, cpus
        self.procs: list[subprocess.Popen[bytes]] = []
        self._dir: tempfile.TemporaryDirectory[str] | None = None

    def __enter__(self) -> BackgroundLoad:
        try:
            self.procs = start_load(self.busy, self.cpus)
            if self.writers:
                self._dir = tempfile.TemporaryDirectory(prefix="maglev-load-")
                for i in range(self.writers):
                    path = os.path.join(self._dir.name, f"save{i}.bin")
                    self.procs.append(_spawn(WRITER, path, str(self.mib)))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        stop_load(self.procs)
        if self._dir is not None:
            self._dir.cleanup()

    def describe(self) -> str:
        parts = []
        if self.busy:
            parts.append(f"{self.busy} busy CPU process{'es' if self.busy != 1 else ''}")
        if self.writers:
            parts.append(f"{self.writers} process{'es' if self.writers != 1 else ''} writing "
                         f"and syncing a {self.mib} MiB file in a loop")
        return " and ".join(parts) or "no load"
