"""A recording's scores with the code that scored it live: the main job's metrics
(`metrics.record_metrics`) and timing (`loop.TimingRecord.summary`), or `simulate`'s metrics
(`sim_metrics`), from the configuration the recording carries. Same inputs, same code: the
same figures, digit for digit."""

from __future__ import annotations

from typing import Any

import numpy as np

from maglev_hil.config import ConfigError, PlantConfig, load_plant, load_rig_plant
from maglev_hil.metrics import compute_metrics, record_metrics
from maglev_hil.plant import (
    DEFAULT_SUBSTEPS,
    PlantParams,
    coil_force,
    hold_input,
    rig_coil_force,
)
from maglev_hil.records import FLAG_FINAL
from maglev_hil.telemetry.meta import ConfigTexts
from maglev_hil.telemetry.reader import Recording, RecordingError


def sim_metrics(rows: np.ndarray, params: PlantParams, ideal: bool,
                rig: PlantConfig | None = None, period_s: float | None = None,
                substeps: int = DEFAULT_SUBSTEPS) -> dict[str, Any]:
    """`simulate`'s metrics from its record rows (`commands.simulate.to_records`): the
    true trajectory, the measured residual unless the sensor is ideal (continuous mode).
    The energy's coil force is the model's (`params`) on the commands, or with `rig` (the
    `--rig-plant` the disc obeyed, run at period_s with `substeps`) the rig's own on its
    effective input (`plant.rig_coil_force`), as `sim.simulate_family` scores it."""
    x1 = rows["x1_true_m"]
    if rig is None:
        f_u = coil_force(x1, rows["u_cmd_v"], params)
    else:
        if period_s is None:
            raise ValueError("the rig's coil force needs the run's period")
        f_u = rig_coil_force(x1, rows["u_cmd_v"], rig.params, rig.coil_tau_s, period_s,
                             substeps)
    return compute_metrics(rows["t_s"], x1, None if ideal else rows["y_m"], f_u).to_dict()


def plant_of(rec: Recording, name: str = "plant") -> Any:
    """The plant config the recording carries (RecordingError if it carries none); name
    "rig_plant": its `--rig-plant`, or None if it carries none."""
    with ConfigTexts(rec.meta) as paths:
        if name not in paths:
            if name == "rig_plant":
                return None
            raise RecordingError(f"{rec.path}: the recording carries no plant config")
        try:
            return (load_plant if name == "plant" else load_rig_plant)(paths[name])
        except ConfigError as exc:
            raise RecordingError(f"{rec.path}: its {name.replace('_', ' ')} config: "
                                 f"{str(exc).split(': ', 1)[-1]}") from None


def timing_of(rec: Recording) -> dict[str, Any] | None:
    """The run's timing block, rebuilt from its timing record (None: a simulation, or a
    recording without one)."""
    from maglev_hil.loop import TimingRecord

    t = rec.timing
    if "timing_interval_ns" not in t:
        return None
    n = int(t["timing_interval_ns"].size)
    period_ns = int(rec.summary.get("period_ns") or round(float(rec.run["period_s"]) * 1e9))
    tr = TimingRecord(n, period_ns)
    for f in TimingRecord.FIELDS:
        if f"timing_{f}" in t:
            getattr(tr, f)[:] = t[f"timing_{f}"][:n]
    tr.n = n
    return tr.summary(int(rec.summary.get("deadline_misses", 0)),
                      int(rec.summary.get("skipped_cycles", 0)),
                      bool(rec.summary.get("free_run", rec.run.get("free_run", False))))


def score(rec: Recording) -> dict[str, Any]:
    """{"file", "kind", "cycles", "metrics", "timing", "run", "fault"} of one recording
    (and, for the report's figures, "_hold_v": the plant's hold input, "_noise_m": the
    sensor's noise σ)."""
    pc = plant_of(rec)
    run = rec.run
    metrics: dict[str, Any] | None  # None: no cycle used a sample (`record_metrics`)
    if rec.kind == "simulate":
        rig = plant_of(rec, "rig_plant")
        metrics = sim_metrics(rec.rows, pc.params, run.get("mode") == "continuous", rig,
                              run.get("period_s"), int(run.get("substeps") or DEFAULT_SUBSTEPS))
        timing = None
    else:
        metrics = record_metrics(rec.rows, pc.params, pc.x0[0], float(run["period_s"]))
        timing = timing_of(rec)
    cycles = int(np.count_nonzero((rec.rows["flags"] & FLAG_FINAL) == 0))  # final: no cycle
    noise = run.get("noise_std_m", getattr(pc, "noise_std_m", None))
    return {"file": str(rec.path), "kind": rec.kind, "cycles": cycles, "metrics": metrics,
            "timing": timing, "run": run, "fault": fault_of(rec),
            "_hold_v": hold_input(pc.params), "_noise_m": noise}


def fault_of(rec: Recording) -> str | None:
    """Why the run did not complete (one line), or None: a safety fault (the summary's fault
    line, or the record's first faulted cycle) or a simulation that diverged. Such a run is
    flagged and kept out of means (`metrics`, `report`)."""
    line = rec.summary.get("fault_line")
    if isinstance(line, str) and line:
        return line
    hit = np.flatnonzero(rec.rows["fault"] != 0)
    if hit.size:
        r = rec.rows[hit[0]]
        return f"safety fault (kind {int(r['fault'])}) at cycle {int(r['cycle'])}"
    if rec.summary.get("diverged"):
        at = rec.summary.get("diverged_at_s")
        return "diverged" + (f" at t = {at:.4g} s" if isinstance(at, float) else "")
    return None
