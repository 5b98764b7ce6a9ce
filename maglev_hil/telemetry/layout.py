"""Where a run's record goes in a Rerun recording: entity paths, timelines, derived series and
the event log. Pure numpy (no Rerun import): the writer and the reader share it.

The whole record, verbatim in its own dtypes and SI units, is the `RECORD` entity (one
`rr.AnyValues` component per field but ``cycle``, which is the cycle timeline): what the
readers use. The plots are a view of it in engineering units (`telemetry.plots`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from maglev_hil.records import FLAG_FINAL, FLAG_FRAME, NAMES

#: Timelines: the rig's time (a duration, from `t_s`) and the cycle index (a sequence).
RIG_TIME = "rig_time"
CYCLE = "cycle"
#: The wall clock (a timestamp) of each cycle's wake-up: real-time runs only.
WALL_TIME = "wall_time"

#: The record, verbatim: every field but `cycle` (the timeline) as an AnyValues component.
RECORD = "record"
RECORD_FIELDS: tuple[str, ...] = tuple(n for n in NAMES if n != CYCLE)
#: How the recording was made: one static JSON TextDocument (see `telemetry.meta`).
CONFIG = "config"
#: Whole-run figures known only at the end (timing counters, link statistics, the fault).
SUMMARY = "summary"
#: Whole-run arrays sent once at the end, by the prefix of their extra's name: the loop's
#: per-cycle timing record (`loop.TimingRecord`, ``timing_*``, on the cycle timeline) and the
#: virtual rig's own record (``rig_*``, on its row index and its rig time).
EXTRA_PREFIXES = ("timing", "rig")
TIMING_RECORD = "timing_record"

def extra_entity(prefix: str) -> str:
    return f"{prefix}_record"


def extra_row_timeline(prefix: str) -> str:
    return CYCLE if prefix == "timing" else f"{prefix}_row"
#: Faults, state changes, deadline misses and missing samples as `rr.TextLog`.
EVENTS = "events"

#: Where the event markers are (`rr.Scalars` points at 0 on the time plots), by kind.
MARKERS = {"fault": "markers/fault", "disarm": "markers/disarm",
           "deadline": "markers/deadline"}
#: The rig's own record (virtual rig: what the coil really got), in the plots' units.
RIG_PLOTS = {"upper_v": ("plots/rig_voltage", 1e3, "on the coil (rig)"),
             "x1_m": ("plots/rig_position", 1e6, "true x1 (rig)")}


def rig_time_ns(t_s: np.ndarray | list[float]) -> np.ndarray:
    """The rig-time timeline [ns]: t_s rounded to the nearest nanosecond, not truncated (a
    float t_s is a hair below the rig's integer ns about a quarter of the time, and a
    truncated timeline then misses the rig's own rows by 1 ns). NaN is 0."""
    return np.rint(np.nan_to_num(np.asarray(t_s, np.float64)) * 1e9).astype(np.int64)


@dataclass
class Event:
    cycle: int
    t_s: float
    level: str  # Rerun's TextLog levels: INFO, WARN, ERROR
    text: str
    marker: str | None = None  # a MARKERS kind: drawn on the time plots too


@dataclass
class Deriver:
    """Derived series and events of consecutive blocks (state carried across blocks).

    `period_ns` is the loop's period; `free_run` runs have no wall-clock period, so no
    period error is derived for them."""

    period_ns: int
    free_run: bool = False
    fault_names: dict[int, str] = field(default_factory=dict)
    #: the last row seen: cycle, slot, wake latency, enable, fault, had a sample (or final)
    _prev: tuple[int, int, int, bool, int, bool] | None = None

    def period_error(self, block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mask of rows that have one, period error [ns]) for the block's cycles."""
        cyc = block["cycle"].astype(np.int64)
        slot = block["slot"].astype(np.int64)
        lat = block["wake_latency_ns"].astype(np.int64)
        final = (block["flags"] & FLAG_FINAL) != 0
        if self._prev is not None:
            pc, ps, pl = self._prev[0], self._prev[1], self._prev[2]
        else:
            pc, ps, pl = -2, 0, 0
        prev_c = np.concatenate(([pc], cyc[:-1]))
        prev_s = np.concatenate(([ps], slot[:-1]))
        prev_l = np.concatenate(([pl], lat[:-1]))
        ok = (cyc == prev_c + 1) & ~final & (cyc > 0)
        if self.free_run:
            ok[:] = False
        # wake = t0 + slot * T + latency: the interval follows from the record alone
        err = (slot - prev_s) * self.period_ns + (lat - prev_l) - self.period_ns
        return ok, err[ok]

    def events(self, block: np.ndarray) -> list[Event]:
        """Coils enabled / disabled, a fault's first cycle, skipped slots, every late
        wake-up (later than one period after its deadline), samples missing and resumed,
        the final safe command."""
        out: list[Event] = []
        prev = self._prev
        for r in _interesting(block, self.period_ns):
            cyc, slot, t_s = int(r[0]), int(r[1]), float(r[2])
            en, fault, flags = bool(r[-3]), int(r[-2]), int(r[-1])
            frame = bool(flags & FLAG_FRAME)
            final = bool(flags & FLAG_FINAL)
            t = t_s if math.isfinite(t_s) else 0.0
            if (prev is None or en != prev[3]) and not final:
                out.append(Event(cyc, t, "INFO", f"coils {'enabled' if en else 'disabled'}"
                                 f" (cycle {cyc})", None if en else "disarm"))
            p_fault = 0 if prev is None else prev[4]
            if fault and fault != p_fault:
                name = self.fault_names.get(fault, str(fault))
                out.append(Event(cyc, t, "ERROR", f"fault {name} at cycle {cyc}, "
                                 f"t = {t:.6f} s", "fault"))
            lat = int(r[NAMES.index("wake_latency_ns")])
            if lat > self.period_ns and not final and not self.free_run:
                out.append(Event(cyc, t, "WARN", f"late wake-up: {lat / 1e6:.3f} ms after "
                                 f"its deadline (cycle {cyc})", "deadline"))
            if prev is not None and not final:
                skipped = (slot - prev[1] - 1) if cyc == prev[0] + 1 else 0
                if skipped > 0 and not self.free_run:
                    out.append(Event(cyc, t, "WARN", f"deadline missed: {skipped} slot(s) "
                                     f"skipped before cycle {cyc}", "deadline"))
                if prev[5] and not frame:
                    out.append(Event(cyc, t, "WARN", f"no new sensor sample in cycle {cyc}"))
                elif frame and not prev[5]:
                    out.append(Event(cyc, t, "INFO", f"sensor samples resumed at cycle {cyc}"))
            if final:
                out.append(Event(cyc, t, "INFO", f"run ended after {cyc} cycles: safe "
                                 "command written (0 V, disabled)", "disarm"))
            prev = (cyc, slot, lat, en, fault, frame or final)
        return out

    def advance(self, block: np.ndarray) -> None:
        """Carry the block's last row into the next block's derivations."""
        if block.size:
            r = block[-1]
            self._prev = (int(r["cycle"]), int(r["slot"]), int(r["wake_latency_ns"]),
                          bool(r["enable"]), int(r["fault"]),
                          bool(int(r["flags"]) & (FLAG_FRAME | FLAG_FINAL)))


def _interesting(block: np.ndarray, period_ns: int) -> list:
    """The rows where an event can start, each with the row before it (the state it is
    compared with), as tuples: `Deriver.events` costs O(events), not O(rows). Replaying the
    row before a marked one adds no event: nothing changed since the last replayed row."""
    n = block.size
    en = block["enable"].astype(bool)
    fault = block["fault"].astype(np.int64)
    flags = block["flags"].astype(np.int64)
    frame = (flags & (FLAG_FRAME | FLAG_FINAL)) != 0
    cyc = block["cycle"].astype(np.int64)
    slot = block["slot"].astype(np.int64)
    mark = np.zeros(n, bool)
    mark[0] = True
    mark[1:] |= (en[1:] != en[:-1]) | (fault[1:] != fault[:-1]) | (frame[1:] != frame[:-1])
    mark[1:] |= (slot[1:] - slot[:-1] > 1) & (cyc[1:] == cyc[:-1] + 1)
    mark |= (flags & FLAG_FINAL) != 0
    mark |= block["wake_latency_ns"].astype(np.int64) > period_ns  # a late wake-up
    idx = np.flatnonzero(mark)
    keep = np.unique(np.concatenate((idx - 1, idx)))
    return block[keep[keep >= 0]].tolist()
