"""Rigs of both gap signs under one model: the family a controller for a physical rig must hold.

The shipped model keeps the paper's printed gap sign; a physical rig's upper coil attracts
(docs/paper/errata.md). A controller is given one model and meets whichever rig it is
connected to, so its family is drawn once per *rig* sign with the model unchanged
(`RigFamily.sign_rel`): n rigs drawn in the box plus the box's four hardest corners, each
run with several noise seeds, on the sensor of the issue's family (noise, 1 um quantisation,
one sample of delay).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from maglev_hil.config import ControllerConfig, PlantConfig, SensorConfig
from maglev_hil.sim import FamilyResult, RigFamily, RunSpec, simulate_family
from maglev_hil.study import MUST_SHOW_BOX, MUST_SHOW_SENSOR
from maglev_hil.tuning import drawn_with_corners

RIG_SIGNS = (("the model's", 1.0), ("the other", -1.0))


@dataclass(frozen=True)
class SignRow:
    """One controller on the rigs of one gap sign (relative to its model)."""

    sign: str
    runs: int
    stable: int
    worst_settling_s: float  # nan if some run did not settle
    mean_settling_s: float
    mean_std_residual_m: float
    mean_abs_mean_residual_m: float
    first_diverged_s: float  # nan if none diverged

    @classmethod
    def of(cls, sign: str, r: FamilyResult) -> SignRow:
        ok = r.stable
        div = r.diverged_at_s[np.isfinite(r.diverged_at_s)]
        st = r.settling_time_s

        def mean(v: np.ndarray) -> float:
            return float(np.mean(v[ok])) if ok.any() else float("nan")

        return cls(sign, int(ok.size), int(ok.sum()),
                   float(np.max(st)) if ok.all() else float("nan"), mean(st),
                   mean(r.std_residual_m), mean(np.abs(r.mean_residual_m)),
                   float(np.min(div)) if div.size else float("nan"))


def run_both_signs(pc: PlantConfig, cc: ControllerConfig, rigs_per_sign: int = 12,
                   seeds: int = 2, seed: int = 7, duration_s: float = 3.0,
                   sensor: SensorConfig = MUST_SHOW_SENSOR,
                   box: Mapping[str, float] = MUST_SHOW_BOX) -> list[SignRow]:
    """`cc` with its model `pc` on rigs of each gap sign (rigs_per_sign drawn + 4 corners,
    x seeds); residuals over the second half of each run."""
    rows = []
    model = dataclasses.replace(pc, sensor=sensor)
    for i, (name, sign) in enumerate(RIG_SIGNS):
        cols = {k: np.repeat(v, seeds)
                for k, v in drawn_with_corners(rigs_per_sign, seed + 1000 * i, box).items()}
        n = cols["m_scale"].size
        cols["sign_rel"] = np.full(n, sign)
        r = simulate_family(model, cc, RigFamily(**cols), np.arange(n) + 10_000 * i,
                            RunSpec(duration_s=duration_s, period_s=cc.period_s),
                            rig_sensor=sensor, window=(0.5 * duration_s, duration_s))
        rows.append(SignRow.of(name, r))
    return rows
