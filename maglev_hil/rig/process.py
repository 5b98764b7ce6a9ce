"""The rig process's loop: the rig model on its own clock behind one port, as its firmware runs.

Cycles on absolute deadlines D_k = t0 + k * period of `time.monotonic_ns` (rig time is
D_k - t0): at each deadline the endpoint's tick (the sample, the SensorFrame, Status pages)
goes out through the port; between deadlines the process waits on the port's descriptors
(`select`, spinning only the last `spin_ns`) and handles each message the moment it
arrives, at the rig time of its arrival, as the firmware's receive interrupt would. Delayed
units of the link faults go out when due.

The process's own stalls are not the rig's time: a firmware on its own microcontroller never
stalls, while this process may lose its CPU on a shared machine. A cycle found a period or
more late therefore pauses the whole emulated rig (plant, firmware, clock) for the whole
periods it lost: rig time resumes where it stopped, the host sees a pause in the frames
(which its sensor timeout judges), and the rig's watchdog never trips for a stall of its
own. Stalls are counted (`stalls`, `stalled_ms`, the longest: `max_stall_ms`).

One thread, no allocation worth mentioning per cycle beyond the model's and the codec's, and
no buffer that grows (the records are fixed-size rings; a `--log` writer thread, not this
loop, takes their rows out). `stop()` (a signal handler may call it) ends the loop after the
current step.
"""

from __future__ import annotations

import os
import select
import signal
import time
from dataclasses import dataclass, field
from typing import Any

from maglev_hil.link.codec import SensorFrame
from maglev_hil.rig.endpoint import RigEndpoint
from maglev_hil.rig.linkfaults import NEVER
from maglev_hil.rig.ports import RigPort

DEFAULT_SPIN_NS = 50_000
_POLL_NS = 200_000  # wait step of a port without a descriptor


@dataclass
class LoopStats:
    cycles: int = 0
    stalls: int = 0  # times the process found a cycle a period or more late
    stalled_ns: int = 0  # the rig time those stalls paused
    stall_at_ms: list[float] = field(default_factory=list)  # rig time of the first 32
    max_stall_ns: int = 0  # the longest: how late the cycle it found was
    late_ticks: int = 0  # ticks sent more than a quarter period after their deadline
    max_tick_lateness_ns: int = 0
    messages_in: int = 0


class RigLoop:
    """`endpoint` behind `port` at `period_s`; `kill_at`: SIGKILL this process at that frame
    after the first Arm (`RigEndpoint.arm_frame`; a drill: the rig dies with no goodbye, no
    log). The link faults' silent window counts its frame from the Arm too."""

    def __init__(self, endpoint: RigEndpoint, port: RigPort, period_s: float,
                 spin_ns: int = DEFAULT_SPIN_NS, kill_at: int = -1) -> None:
        self.endpoint = endpoint
        self.port = port
        self.period_ns = round(period_s * 1e9)
        self.spin_ns = max(0, min(spin_ns, self.period_ns))
        self.kill_at = kill_at
        self.stats = LoopStats()
        self.t0_ns = 0
        self._stop = False
        self._refused = 0

    def stop(self) -> None:
        self._stop = True

    def run(self, duration_s: float | None = None) -> None:
        """Run until `stop()`, or for duration_s of rig time."""
        ep, port, st = self.endpoint, self.port, self.stats
        faults = port.faults
        period, spin = self.period_ns, self.spin_ns
        fds = port.filenos()
        clock = time.monotonic_ns
        t0 = self.t0_ns = clock()
        end = NEVER if duration_s is None else t0 + round(duration_s * 1e9)
        k = 0
        due = t0
        quarter = period // 4
        while not self._stop:
            now = clock()
            if now >= due:
                late = now - due
                if late >= period:  # the process stalled: the emulated rig pauses as long
                    shift = late // period * period
                    t0 += shift
                    self.t0_ns = t0
                    due += shift
                    end += shift if end != NEVER else 0
                    st.stalls += 1
                    st.stalled_ns += shift
                    if late > st.max_stall_ns:
                        st.max_stall_ns = late
                    if len(st.stall_at_ms) < 32:
                        st.stall_at_ms.append((due - t0) / 1e6)
                    late = now - due
                if due >= end:
                    break
                if late > quarter:
                    st.late_ticks += 1
                if late > st.max_tick_lateness_ns:
                    st.max_tick_lateness_ns = late
                since_arm = ep.arm_frame
                if since_arm >= 0:
                    if since_arm == self.kill_at:
                        os.kill(os.getpid(), signal.SIGKILL)
                    faults.frame(since_arm, now)
                msgs = ep.tick(due - t0)
                went = port.send(msgs, clock())
                sent_at = clock()
                for m, ok in zip(msgs, went, strict=True):
                    if ok and isinstance(m, SensorFrame):
                        ep.sent(m.seq, sent_at)
                st.cycles += 1
                k += 1
                due = t0 + k * period
                continue
            nd = faults.next_due()
            if nd <= now:
                port.flush(now)
                continue
            until = due if due < nd else nd
            rem = until - now
            wait = (rem - spin) * 1e-9 if rem > spin else 0.0
            if fds:
                ready = bool(select.select(fds, (), (), wait)[0])
            else:
                if wait:
                    time.sleep(min(wait, _POLL_NS * 1e-9))
                ready = True
            if ready and clock() < due:  # a cycle due first: its tick, then the input
                self._receive(t0)

    def _receive(self, t0: int) -> None:
        ep, port = self.endpoint, self.port
        msgs = port.receive()
        refused = port.errors.total()
        now = time.monotonic_ns()
        t = now - t0
        if refused != self._refused:
            out = ep.refused(refused - self._refused, t)
            self._refused = refused
            if out:
                port.send(out, now)
        if not msgs:
            return
        self.stats.messages_in += len(msgs)
        for m in msgs:
            replies = ep.on_message(m, t, now)
            if replies:
                port.send(replies, now)

    def summary(self) -> dict[str, Any]:
        st = self.stats
        return {"cycles": st.cycles, "stalls": st.stalls, "stalled_ms": st.stalled_ns / 1e6,
                "stall_at_ms": list(st.stall_at_ms), "max_stall_ms": st.max_stall_ns / 1e6,
                "late_ticks": st.late_ticks,
                "max_tick_lateness_us": st.max_tick_lateness_ns / 1e3,
                "messages_in": st.messages_in}
