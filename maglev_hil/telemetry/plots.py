"""What the plots show: one entity per plot, several series in engineering units in it, so a
block costs one chunk per plot (`rr.Scalars` of shape rows x series, sent with
`rr.send_columns`) rather than one per field. Pure numpy (no Rerun import).

The record itself stays verbatim and in SI in `layout.RECORD`; the plots are a view of it:
position and residual in µm, voltage in mV, velocity in mm/s, timing in µs, with the limits
(the 1 ms deadline, the voltage limits, the position envelope) drawn as constant series. A
live output sends a min/max envelope of the plots (`envelope`: two points per
`LIVE_BUCKET_ROWS` rows), a --record file every row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from maglev_hil.records import FLAG_FINAL, FLAG_FRAME

#: A live output's plots: each bucket of this many rows as its min and its max (100 Hz).
LIVE_BUCKET_ROWS = 10
#: The residual view starts once x1 has stayed within this band of the set point ...
SETTLE_BAND_M = 50e-6
#: ... for this many consecutive rows.
SETTLE_ROWS = 100


@dataclass(frozen=True)
class Plot:
    entity: str
    title: str
    series: tuple[str, ...]


POSITION = Plot("plots/position", "position x1 [µm]",
                ("measured y", "estimate x̂1", "true x1", "set point", "envelope −",
                 "envelope +"))
RESIDUAL = Plot("plots/residual", "residual x1 after settling [µm]",
                ("x1", "mean − σ", "mean + σ", "sensor noise −σ", "sensor noise +σ"))
VOLTAGE = Plot("plots/voltage", "coil voltage [mV]",
               ("controller u", "commanded (after safety)", "limit −", "limit +"))
VELOCITY = Plot("plots/velocity", "velocity x2 [mm/s]", ("estimate x̂2", "true x2"))
TIMING = Plot("plots/timing", "timing [µs]",
              ("wake-up latency", "read", "compute", "period error", "deadline (1 period)"))
LINK = Plot("plots/link", "link and state",
            ("sample used", "slots skipped", "coils enabled", "fault code"))
INTEGRATOR = Plot("plots/integrator", "integrator state z", ("z",))
PLOTS: tuple[Plot, ...] = (POSITION, RESIDUAL, VOLTAGE, VELOCITY, TIMING, LINK, INTEGRATOR)
#: The time plots the event markers are drawn on.
TIME_PLOTS: tuple[Plot, ...] = (POSITION, RESIDUAL, VOLTAGE, TIMING)


@dataclass(frozen=True)
class Limits:
    """The constant lines: the safety supervisor's voltage limits and position envelope, the
    sensor's noise (σ of the run's noise setting), the loop's period."""

    u_min_v: float = math.nan
    u_max_v: float = math.nan
    x1_max_m: float = math.nan
    noise_std_m: float = math.nan
    period_ns: int = 1_000_000


@dataclass
class Settling:
    """Where x1 has settled (`SETTLE_ROWS` rows in `SETTLE_BAND_M`), and the running mean
    and σ of x1 from there on (Welford's), carried across blocks."""

    run: int = 0
    settled: bool = False
    n: int = 0
    mean: float = 0.0
    m2: float = 0.0

    def update(self, x1: np.ndarray) -> np.ndarray:
        """The mask of the rows (of this block) that are after settling."""
        mask = np.zeros(x1.size, bool)
        start = 0
        if not self.settled:
            inside = np.abs(np.nan_to_num(x1, nan=np.inf)) <= SETTLE_BAND_M
            for i, ok in enumerate(inside):
                self.run = self.run + 1 if ok else 0
                if self.run >= SETTLE_ROWS:
                    self.settled, start = True, i + 1
                    break
            else:
                return mask
        mask[start:] = np.isfinite(x1[start:])
        return mask

    def add(self, x: float) -> tuple[float, float]:
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self.m2 += d * (x - self.mean)
        return self.mean, math.sqrt(self.m2 / (self.n - 1)) if self.n > 1 else 0.0


@dataclass
class Plotter:
    """The plots' values of consecutive blocks: `values(block, period_error)` returns, per
    plot entity, (row mask or None for every row, values rows x series)."""

    limits: Limits = field(default_factory=Limits)
    settling: Settling = field(default_factory=Settling)

    def values(self, block: np.ndarray, period_ok: np.ndarray, period_err_ns: np.ndarray
               ) -> dict[str, tuple[np.ndarray | None, np.ndarray]]:
        n = block.size
        lim = self.limits
        f = {name: block[name].astype(np.float64) for name in
             ("y_m", "x1_hat_m", "x1_true_m", "x2_hat_mps", "x2_true_mps", "u_ctrl_v",
              "u_cmd_v", "z", "wake_latency_ns", "read_ns", "compute_ns")}
        flags = block["flags"].astype(np.int64)
        cycles = (flags & FLAG_FINAL) == 0

        def const(v: float) -> np.ndarray:
            return np.full(n, v)

        out: dict[str, tuple[np.ndarray | None, np.ndarray]] = {}
        env = lim.x1_max_m * 1e6
        out[POSITION.entity] = (None, np.column_stack((
            f["y_m"] * 1e6, f["x1_hat_m"] * 1e6, f["x1_true_m"] * 1e6, const(0.0),
            const(-env), const(env))))
        x1 = np.where(np.isfinite(f["x1_true_m"]), f["x1_true_m"], f["y_m"])
        settled = self.settling.update(x1)
        if settled.any():
            xs = x1[settled] * 1e6
            stats = np.array([self.settling.add(float(x)) for x in xs])
            noise = lim.noise_std_m * 1e6
            out[RESIDUAL.entity] = (settled, np.column_stack((
                xs, stats[:, 0] - stats[:, 1], stats[:, 0] + stats[:, 1],
                np.full(xs.size, -noise), np.full(xs.size, noise))))
        out[VOLTAGE.entity] = (None, np.column_stack((
            f["u_ctrl_v"] * 1e3, f["u_cmd_v"] * 1e3, const(lim.u_min_v * 1e3),
            const(lim.u_max_v * 1e3))))
        out[VELOCITY.entity] = (None, np.column_stack((f["x2_hat_mps"] * 1e3,
                                                       f["x2_true_mps"] * 1e3)))
        if cycles.any():
            err = np.full(n, np.nan)
            err[np.flatnonzero(period_ok)] = period_err_ns
            out[TIMING.entity] = (cycles, np.column_stack((
                f["wake_latency_ns"] * 1e-3, f["read_ns"] * 1e-3, f["compute_ns"] * 1e-3,
                err * 1e-3, const(lim.period_ns * 1e-3)))[cycles])
        cyc = block["cycle"].astype(np.int64)
        out[LINK.entity] = (None, np.column_stack((
            ((flags & FLAG_FRAME) != 0).astype(np.float64),
            (block["slot"].astype(np.int64) - cyc).astype(np.float64),
            block["enable"].astype(np.float64), block["fault"].astype(np.float64))))
        out[INTEGRATOR.entity] = (None, f["z"][:, None])
        return out


def envelope(values: np.ndarray, bucket: int = LIVE_BUCKET_ROWS) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """Each bucket of `bucket` rows as two rows, its min then its max (per series, NaN
    ignored), at the bucket's first and last row: (row indices, values). A line through
    them covers every value the rows held, at 2/bucket of the points."""
    n = values.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), values
    starts = np.arange(0, n, bucket)
    ends = np.minimum(starts + bucket, n) - 1
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(values, starts, axis=0)
        hi = np.fmax.reduceat(values, starts, axis=0)
    rows = np.empty(2 * starts.size, np.int64)
    rows[0::2], rows[1::2] = starts, ends
    vals = np.empty((2 * starts.size, values.shape[1]))
    vals[0::2], vals[1::2] = lo, hi
    keep = np.ones(rows.size, bool)
    keep[1::2] = ends > starts  # a one-row bucket is one point
    return rows[keep], vals[keep]
