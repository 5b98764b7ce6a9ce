"""Optional real-time set-up of the loop's thread, each step reported and each one optional.

Steps: SCHED_FIFO at a priority, CPU affinity, mlockall (no page faults mid-run), timer slack
of 1 ns (the kernel's default 50 us slack would delay every wake-up of a non-RT thread), and
the garbage collector frozen and disabled (no collection pauses in the loop). Where a step is
not permitted (no CAP_SYS_NICE, RLIMIT_MEMLOCK, a container), it says so in one line and the
run goes on without it. Everything applies to the calling thread (sched_setscheduler(0) and
sched_setaffinity(0) are per-thread on Linux), so threads started before, such as the
recorder's writer, keep normal scheduling. `restore()` undoes it all after the run.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2
PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30


@dataclass(frozen=True)
class Step:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"rt: {self.name}: {'done' if self.ok else 'not permitted'} ({self.detail})"


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name or "libc.so.6", use_errno=True)
    except OSError:
        return None


def default_cpu() -> int | None:
    """The last CPU this process may run on (CPU 0 takes most interrupts)."""
    try:
        return max(os.sched_getaffinity(0))
    except (AttributeError, OSError, ValueError):
        return None


@dataclass
class RealtimeSession:
    steps: list[Step] = field(default_factory=list)
    _undo: list[Callable[[], None]] = field(default_factory=list)

    def restore(self) -> None:
        """Undo every step that was done, newest first (best effort, never raises)."""
        while self._undo:
            with contextlib.suppress(Exception):  # restoring is best effort
                self._undo.pop()()

    def to_dict(self) -> list[dict[str, object]]:
        return [{"step": s.name, "ok": s.ok, "detail": s.detail} for s in self.steps]


def setup_realtime(priority: int = 80, cpu: int | None = None,
                   report: Callable[[str], None] | None = None,
                   helper_tids: tuple[int, ...] = ()) -> RealtimeSession:
    """Apply every real-time step that is permitted; `report` gets one line per step
    (default: stderr). `helper_tids` (the recorder's writer thread) are moved off the loop's
    CPU, so they neither steal it nor evict its caches while the loop sleeps: measured on
    this 2-core VM, a cycle run right after a sleep costs several times one run warm."""
    if report is None:
        def report(line: str) -> None:
            print(line, file=sys.stderr, flush=True)
    s = RealtimeSession()

    def step(name: str, ok: bool, detail: str) -> None:
        st = Step(name, ok, detail)
        s.steps.append(st)
        report(st.line())

    # SCHED_FIFO
    try:
        old_policy = os.sched_getscheduler(0)
        old_param = os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        s._undo.append(lambda: os.sched_setscheduler(0, old_policy, old_param))
        step("SCHED_FIFO", True, f"priority {priority}")
    except (AttributeError, OSError) as exc:
        step("SCHED_FIFO", False, str(exc))
    # CPU affinity
    target = default_cpu() if cpu is None else cpu
    try:
        if target is None:
            raise OSError("no CPU set available")
        old_cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {target})
        s._undo.append(lambda: os.sched_setaffinity(0, old_cpus))
        step("affinity", True, f"CPU {target}")
        others = set(old_cpus) - {target}
        if helper_tids and others:
            for tid in helper_tids:
                os.sched_setaffinity(tid, others)
                s._undo.append(lambda tid=tid: os.sched_setaffinity(tid, old_cpus))
            step("helper threads", True, f"{len(helper_tids)} moved to CPU "
                 f"{','.join(map(str, sorted(others)))}")
    except (AttributeError, OSError, ValueError) as exc:
        step("affinity", False, str(exc))
    libc = _libc()
    # mlockall
    if libc is None:
        step("mlockall", False, "libc not found")
    elif libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        s._undo.append(libc.munlockall)
        step("mlockall", True, "current and future pages")
    else:
        step("mlockall", False, os.strerror(ctypes.get_errno()))
    # timer slack
    if libc is not None:
        old_slack = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
            s._undo.append(lambda: libc.prctl(PR_SET_TIMERSLACK, max(old_slack, 1), 0, 0, 0))
            step("timer slack", True, f"1 ns (was {old_slack} ns)")
        else:
            step("timer slack", False, os.strerror(ctypes.get_errno()))
    # gc
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()

    def gc_restore() -> None:
        gc.unfreeze()
        if was_enabled:
            gc.enable()

    s._undo.append(gc_restore)
    step("gc", True, "collected, frozen and disabled")
    return s
