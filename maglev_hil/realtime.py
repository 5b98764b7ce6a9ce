"""Optional real-time set-up of the loop's thread, each step reported and each one optional.

Steps: SCHED_FIFO at a priority, CPU affinity, mlockall (no page faults mid-run), timer slack
of 1 ns (the kernel's default 50 us slack would delay every wake-up of a non-RT thread), a
CPU idle exit latency of 0 held for the run (the PM QoS request cyclictest makes: an idle
CPU polls instead of halting, so a byte arriving on a link wakes its reader at once), and
the garbage collector frozen and disabled (no collection pauses in the loop). Where a step is
not permitted (no CAP_SYS_NICE, RLIMIT_MEMLOCK, a container), it says so in one line and the
run goes on without it. Everything applies to the calling thread (sched_setscheduler(0) and
sched_setaffinity(0) are per-thread on Linux), so the logging process, forked before, keeps
normal scheduling. `restore()` undoes it all after the run.

The pre-flight check (`preflight_latency`, `preflight_warning`) measures, on the calling
thread and after the set-up, the wake-up latency of the loop's own wait, and turns a worst
case above half the rig's watchdog into one warning line.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import gc
import math
import os
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2
#: The kernel's PM QoS interface: while a descriptor that wrote a latency is open, no CPU
#: enters an idle state slower than that to leave (docs/realtime.md: measured on a VM, where
#: waking a halted vCPU costs tens of us per hop of a round trip).
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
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


def rig_cpu() -> int | None:
    """The CPU a rig process (`maglev-hil rig`, its C harness and plant) takes by default:
    the first one this process may use when there are two or more, so that it never shares
    the host loop's (`default_cpu`, the last): two SCHED_FIFO jobs on one CPU starve each
    other. On one CPU, that one."""
    try:
        return min(os.sched_getaffinity(0))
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
    (default: stderr). `helper_tids` (threads or processes: the logging process) are moved
    off the loop's CPU, so they neither steal it nor evict its caches while it sleeps."""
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
                s._undo.append(functools.partial(os.sched_setaffinity, tid, old_cpus))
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
    # idle exit latency
    try:
        fd = os.open(CPU_DMA_LATENCY, os.O_WRONLY | os.O_CLOEXEC)
        try:
            os.write(fd, struct.pack("i", 0))
        except OSError:
            os.close(fd)
            raise
        s._undo.append(functools.partial(os.close, fd))
        step("cpu_dma_latency", True, "0 us held for the run: idle CPUs poll")
    except OSError as exc:
        step("cpu_dma_latency", False, f"{CPU_DMA_LATENCY}: {exc.strerror or exc}")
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


def preflight_latency(duration_s: float = 0.5, period_s: float = 1e-3,
                      spin_ns: int | None = None, *,
                      clock: Callable[[], int] = time.monotonic_ns,
                      sleep: Callable[[float], None] = time.sleep) -> float:
    """The worst wake-up latency, in seconds, of the loop's own wait over `duration_s`.

    Runs `scheduler.Scheduler` (sleep until `spin_ns` before each deadline, then spin; default:
    the loop's `DEFAULT_SPIN_NS`) on the calling thread for round(duration_s / period_s)
    periods, doing nothing between wake-ups, and returns max(wake - deadline), as the loop
    records it, in seconds (>= 0). Call it after `setup_realtime`, so it is measured under the
    loop's policy and CPU; it blocks for about `duration_s`. `clock` (int ns) and `sleep`
    (seconds) are injectable for tests. ValueError for a non-positive or non-finite duration
    or period, or a negative spin.
    """
    from maglev_hil.scheduler import DEFAULT_SPIN_NS, Scheduler  # the loop's wait, not a copy

    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration_s must be a finite number > 0, got {duration_s}")
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"period_s must be a finite number > 0, got {period_s}")
    spin = DEFAULT_SPIN_NS if spin_ns is None else int(spin_ns)
    if spin < 0:
        raise ValueError(f"spin_ns must be >= 0, got {spin_ns}")
    slots = max(1, round(duration_s / period_s))
    sched = Scheduler(max(1, round(period_s * 1e9)), spin, clock=clock, sleep=sleep)
    sched.start()
    worst = 0
    while sched.slot < slots:
        wake, deadline, _ = sched.wait(slots)
        if wake - deadline > worst:
            worst = wake - deadline
    return worst * 1e-9


def preflight_warning(max_latency_s: float, watchdog_s: float) -> str | None:
    """The one warning line when `max_latency_s` exceeds half of `watchdog_s` (the rig's
    watchdog), else None. ValueError for a NaN or negative latency or a watchdog that is
    not a finite number > 0."""
    if math.isnan(max_latency_s) or max_latency_s < 0.0:
        raise ValueError(f"max_latency_s must be >= 0, got {max_latency_s}")
    if not (math.isfinite(watchdog_s) and watchdog_s > 0.0):
        raise ValueError(f"watchdog_s must be a finite number > 0, got {watchdog_s}")
    if max_latency_s <= watchdog_s / 2:
        return None
    return (f"pre-flight: wake-up latency reached {max_latency_s * 1e3:.2f} ms, more than "
            f"half the rig's {watchdog_s * 1e3:g} ms watchdog: this machine could not drive a "
            f"physical rig with that watchdog now; see docs/realtime.md")


def preflight_line(max_latency_s: float, watchdog_s: float, window_s: float) -> str:
    """The pre-flight's one line: the warning when the latency exceeds half the watchdog,
    else what it saw and what so short a look cannot see (a stall that comes every few
    seconds is seldom in it; the run's own summary counts every one)."""
    warning = preflight_warning(max_latency_s, watchdog_s)
    if warning is not None:
        return warning
    return (f"pre-flight: worst wake-up {max_latency_s * 1e3:.2f} ms in {window_s:g} s, within "
            f"half the rig's {watchdog_s * 1e3:g} ms watchdog: a physical rig could be driven, "
            f"as far as {window_s:g} s shows (a stall that comes every few seconds is seldom "
            f"in so short a look; the summary counts the run's own)")
