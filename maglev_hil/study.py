"""Seeded sweeps of sampled-data runs on rigs that differ from the model, run on Dask.

A study file (YAML, strict schema like every config) names the controller's model, the
controllers, a base point (sensor noise, quantisation, delay, period, gap sign, estimator
settings) and the sweeps: one parameter at a time through a list of values, every other at
the base. An optional `family:` is a random family of rigs drawn inside a box (the issue's
must-show family by default), run for every controller on both gap signs.

Work is split into tasks, each one vectorised batch (`sim.simulate_family`): a rig-parameter
sweep is one task per controller (its values x seeds are the columns); a sensor, period,
estimator or discretization sweep is one task per value and controller; the family is one
task per controller and gap sign. Every task carries its own seeds, so the numbers do not
depend on which worker runs it or how many there are. Tasks go to Dask: an in-process
cluster by default, a local cluster of worker processes (`--workers N`), both bound to
127.0.0.1 only with no dashboard unless `--dashboard` asks, or any scheduler
(`--scheduler ADDRESS`). A progress bar on stderr.

Results: `study.md` (Table III style: the mean and spread over seeds), `study.json`, and one
PNG per sweep (matplotlib, imported only for the plots).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.config import (
    REQUIRED,
    ConfigError,
    ControllerConfig,
    PlantConfig,
    Schema,
    SensorConfig,
    _validate,
    load_controller,
    load_plant,
    non_negative,
    one_of,
    positive,
    read_yaml,
    resolve_config,
)
from maglev_hil.files import save_figure, write_text

#: The issue's must-show family: relative half-widths of the uniform box (coil lag: [0, max]).
MUST_SHOW_BOX = {"m_rel": 0.10, "a_rel": 0.20, "mu_rel": 0.30, "gap_rel": 0.05,
                 "force_rel": 0.01, "coil_tau_s": 1.0e-3}
#: ... and its sensor: 4.32e-6 m noise, 1 um quantisation, one sample of delay
MUST_SHOW_SENSOR = SensorConfig(noise_std_m=4.32e-6, quantization_m=1.0e-6, delay_samples=1)

#: rig parameters a sweep can vary inside one batch (RigFamily fields, plus l_scale: the
#: rig's input gain l over the model's, through a)
RIG_PARAMS = ("m_scale", "a_scale", "mu_scale", "gap_scale", "force_rel", "coil_tau_s",
              "l_scale")
#: everything else a sweep can vary (one task per value)
POINT_PARAMS = ("noise_std_m", "quantization_m", "delay_samples", "model_delay_samples",
                "period_s", "gap_sign", "discretization", "estimator", "accel_std",
                "bias_std", "feed_bias", "gain_scale")
PARAMS = RIG_PARAMS + POINT_PARAMS

STUDY_SCHEMA: Schema = {
    "name": (str, None, REQUIRED),
    "plant": (str, None, "paper"),
    "controllers": (list, None, REQUIRED),
    "duration_s": (float, positive, 10.0),
    "seeds": (int, lambda v: None if 1 <= v <= 1000 else "must be in 1..1000", 10),
    "seed": (int, non_negative, 0),
    "x0_m": (float, None, -5.0e-3),
    "base": {
        "noise_std_m": (float, non_negative, 4.32e-6),
        "quantization_m": (float, non_negative, 1.0e-6),
        "delay_samples": (int, lambda v: None if v in (0, 1) else "must be 0 or 1", 1),
        "period_s": (float, positive, 1.0e-3),
        "gap_sign": (str, one_of("paper", "attracting"), "paper"),
        "coil_tau_s": (float, non_negative, 0.0),
    },
    "sweeps": (list, None, []),
    "family": (dict, None, None),
}
CONTROLLER_ENTRY: Schema = {"config": (str, None, REQUIRED),
                            "name": ((str, type(None)), None, None),
                            "feed_bias": (bool, None, None)}
SWEEP_SCHEMA = {"param": (str, one_of(*PARAMS), REQUIRED), "values": (list, None, REQUIRED),
                "title": (str, None, None)}
FAMILY_SCHEMA = {
    "rigs": (int, lambda v: None if 1 <= v <= 10000 else "must be in 1..10000", 32),
    "seed": (int, non_negative, 1),
    "seeds_per_rig": (int, lambda v: None if 1 <= v <= 100 else "must be in 1..100", 1),
    **{k: (float, non_negative, v) for k, v in MUST_SHOW_BOX.items()},
    "gap_signs": (list, None, ["paper", "attracting"]),
}


@dataclass(frozen=True)
class Point:
    """One operating point of a task: the rig's sensor, the period, the model's knowledge."""

    noise_std_m: float = 4.32e-6
    quantization_m: float = 1.0e-6
    delay_samples: int = 1
    model_delay_samples: int | None = None  # None: the rig's (the model knows the delay)
    period_s: float = 1.0e-3
    gap_sign: str = "paper"
    coil_tau_s: float = 0.0
    discretization: str | None = None
    estimator: str | None = None
    accel_std: float | None = None
    bias_std: float | None = None
    feed_bias: bool | None = None
    gain_scale: float = 1.0


@dataclass(frozen=True)
class Task:
    """One vectorised batch: a controller at a point, on rigs x seeds (the columns)."""

    key: str
    group: str  # the sweep's title or "family"
    controller: ControllerConfig
    plant: PlantConfig
    point: Point
    duration_s: float
    rigs: dict[str, list[float]]  # RigFamily fields -> per-column values
    seeds: list[int]
    labels: list[Any]  # per column: the swept value (or the rig index)
    x0_m: float = -5.0e-3


@dataclass
class Study:
    name: str
    tasks: list[Task]
    sweeps: list[tuple[str, str, list[Any]]]  # (title, param, values)
    controllers: list[str]
    seeds: int
    duration_s: float
    base: Point
    family: dict[str, Any] | None = None
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)


# -- rig families ----------------------------------------------------------------------------------
def draw_family(n: int, seed: int,
                box: Mapping[str, float] = MUST_SHOW_BOX) -> dict[str, np.ndarray]:
    """n rigs drawn uniformly in a box around the model: {RigFamily field: array}.

    m, a, mu and the gap b - xi* within +-m_rel, a_rel, mu_rel, gap_rel of the model's; a
    constant force within +-force_rel of m*g0; a coil lag uniform in [0, coil_tau_s]."""
    r = np.random.default_rng(seed)

    def scale(w: float) -> np.ndarray:
        return 1.0 + r.uniform(-w, w, n)

    out = {"m_scale": scale(box["m_rel"]), "a_scale": scale(box["a_rel"]),
           "mu_scale": scale(box["mu_rel"]), "gap_scale": scale(box["gap_rel"])}
    out["force_rel"] = r.uniform(-box["force_rel"], box["force_rel"], n)
    out["coil_tau_s"] = r.uniform(0.0, box["coil_tau_s"], n)
    return out


def model_for(pc: PlantConfig, point: Point) -> PlantConfig:
    """The controller's model at a point: the gap sign and the sensor it knows of."""
    delay = point.delay_samples if point.model_delay_samples is None else \
        point.model_delay_samples
    return dataclasses.replace(
        pc, params=dataclasses.replace(pc.params, gap_sign=point.gap_sign),  # type: ignore
        sensor=SensorConfig(point.noise_std_m, point.quantization_m, delay),
        x0=(pc.x0[0], 0.0))


def controller_at(cc: ControllerConfig, point: Point) -> ControllerConfig:
    """A controller config with a point's overrides (estimator, gains scale...)."""
    e = cc.estimator
    e = dataclasses.replace(
        e, kind=point.estimator or e.kind,
        accel_std=e.accel_std if point.accel_std is None else point.accel_std,
        bias_std=e.bias_std if point.bias_std is None else point.bias_std,
        feed_bias=e.feed_bias if point.feed_bias is None else point.feed_bias)
    g = cc.gains
    if point.gain_scale != 1.0:
        s = point.gain_scale
        g = dataclasses.replace(g, k1=g.k1 * s, k2=g.k2 * s, k3=g.k3 * s)
    return dataclasses.replace(cc, estimator=e, gains=g,
                               discretization=point.discretization or cc.discretization)


def run_task(task: Task) -> dict[str, Any]:
    """Run one task (on a Dask worker or here): per-column metrics as lists."""
    from maglev_hil.sim import RigFamily, RunSpec, simulate_family

    pt = task.point
    model = model_for(task.plant, pt)
    model = dataclasses.replace(model, x0=(task.x0_m, 0.0))
    cc = controller_at(task.controller, pt)
    rig_sensor = SensorConfig(pt.noise_std_m, pt.quantization_m, pt.delay_samples)
    rigs = RigFamily(**{k: np.asarray(v, float) for k, v in task.rigs.items()})
    window = (min(8.0, 0.8 * task.duration_s), task.duration_s)
    spec = RunSpec(duration_s=task.duration_s, period_s=pt.period_s,
                   noise_std_m=pt.noise_std_m, discretization=cc.discretization)
    r = simulate_family(model, cc, rigs, task.seeds, spec, rig_sensor=rig_sensor,
                        window=window)
    out: dict[str, Any] = {"key": task.key}
    for name in r.METRICS:
        out[name] = [None if not math.isfinite(v) else float(v)
                     for v in getattr(r, name).tolist()]
    out["stable"] = [bool(v) for v in r.stable.tolist()]
    return out


# -- loading a study file ------------------------------------------------------------------------
def _resolve_config(name: str, kind: str, base: Path) -> Path:
    """A config by path (relative to the study file first) or by packaged name, as the
    command line takes them (`config.resolve_config`)."""
    if (base / name).is_file():
        return base / name
    try:
        return resolve_config(name, kind)
    except ConfigError as exc:
        raise ConfigError(f"{base}: {kind}: {exc}") from None


def _value(param: str, v: Any, where: str) -> Any:
    if param in ("gap_sign",):
        if v not in ("paper", "attracting"):
            raise ConfigError(f"{where}: gap_sign values must be paper or attracting, got {v!r}")
        return v
    if param == "discretization":
        if v not in ("explicit", "implicit"):
            raise ConfigError(f"{where}: discretization values must be explicit or implicit")
        return v
    if param == "estimator":
        if v not in ("kalman", "dirty"):
            raise ConfigError(f"{where}: estimator values must be kalman or dirty")
        return v
    if param == "feed_bias":
        if not isinstance(v, bool):
            raise ConfigError(f"{where}: feed_bias values must be true or false")
        return v
    if param in ("delay_samples", "model_delay_samples"):
        if v not in (0, 1) or isinstance(v, bool):
            raise ConfigError(f"{where}: {param} values must be 0 or 1")
        return int(v)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where}: {param} values must be numbers, got {v!r}")
    v = float(v)
    if param in ("noise_std_m", "quantization_m", "coil_tau_s", "accel_std", "bias_std") \
            and v < 0.0:
        raise ConfigError(f"{where}: {param} values must be >= 0, got {v}")
    if param in ("period_s", "m_scale", "a_scale", "mu_scale", "gap_scale", "l_scale",
                 "gain_scale") and not v > 0.0:
        raise ConfigError(f"{where}: {param} values must be > 0, got {v}")
    if param == "accel_std" and not v > 0.0:
        raise ConfigError(f"{where}: accel_std values must be > 0, got {v}")
    return v


def load_study(path: str | Path, seeds: int | None = None,
               duration_s: float | None = None) -> Study:
    """A study file -> its tasks (every value checked; one-line ConfigError otherwise)."""
    where = str(path)
    base_dir = Path(path).resolve().parent
    d = _validate(read_yaml(path), STUDY_SCHEMA, where)
    pc = load_plant(_resolve_config(d["plant"], "plant", base_dir))
    if not d["controllers"]:
        raise ConfigError(f"{where}: controllers: expected a non-empty list of names or paths")
    ccs = []
    for i, c in enumerate(d["controllers"]):
        if isinstance(c, str):
            ccs.append(load_controller(_resolve_config(c, "controllers", base_dir)))
            continue
        # {config: NAME, name: SHOWN AS, feed_bias: BOOL}: a config with an override
        c = _validate(c, CONTROLLER_ENTRY, where, f"controllers[{i}].")
        cc = load_controller(_resolve_config(c["config"], "controllers", base_dir))
        if c["feed_bias"] is not None:
            cc = dataclasses.replace(cc, estimator=dataclasses.replace(
                cc.estimator, feed_bias=c["feed_bias"]))
        ccs.append(dataclasses.replace(cc, name=c["name"] or cc.name))
    names = [c.name for c in ccs]
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: controllers: two configs share the name "
                          f"{next(n for n in names if names.count(n) > 1)!r}")
    n_seeds = seeds or d["seeds"]
    dur = duration_s or d["duration_s"]
    first = d["seed"]
    seed_list = list(range(first, first + n_seeds))
    b = d["base"]
    base = Point(noise_std_m=b["noise_std_m"], quantization_m=b["quantization_m"],
                 delay_samples=b["delay_samples"], period_s=b["period_s"],
                 gap_sign=b["gap_sign"], coil_tau_s=b["coil_tau_s"])
    x0 = d["x0_m"]
    if not 0.0 < abs(x0) < pc.envelope.x1_m:
        raise ConfigError(f"{where}: x0_m: must be non-zero and inside the envelope")
    tasks: list[Task] = []
    sweeps: list[tuple[str, str, list[Any]]] = []
    nominal = {"coil_tau_s": base.coil_tau_s}
    for i, sw in enumerate(d["sweeps"]):
        sw = _validate(sw, SWEEP_SCHEMA, where, f"sweeps[{i}].")
        param = sw["param"]
        vals = [_value(param, v, f"{where}: sweeps[{i}].values") for v in sw["values"]]
        if not vals:
            raise ConfigError(f"{where}: sweeps[{i}].values: empty")
        title = sw["title"] or param
        sweeps.append((title, param, vals))
        for cc in ccs:
            if param in RIG_PARAMS:
                cols: dict[str, list[float]] = {}
                labels: list[Any] = []
                for v in vals:
                    rig = dict(nominal)
                    if param == "l_scale":
                        rig["a_scale"] = 1.0 / v
                    else:
                        rig[param] = v
                    for _ in seed_list:
                        for f in ("m_scale", "a_scale", "mu_scale", "gap_scale", "force_rel",
                                  "coil_tau_s"):
                            cols.setdefault(f, []).append(
                                rig.get(f, 0.0 if f in ("force_rel", "coil_tau_s") else 1.0))
                        labels.append(v)
                tasks.append(Task(f"{title}|{cc.name}", title, cc, pc, base, dur, cols,
                                  seed_list * len(vals), labels, x0))
            else:
                for v in vals:
                    pt = dataclasses.replace(base, **{param: v})
                    cols = {"coil_tau_s": [base.coil_tau_s] * n_seeds}
                    tasks.append(Task(f"{title}|{v}|{cc.name}", title, cc, pc, pt, dur, cols,
                                      seed_list, [v] * n_seeds, x0))
    fam = d["family"]
    if fam is not None:
        fam = _validate(fam, FAMILY_SCHEMA, where, "family.")
        for s in fam["gap_signs"]:
            _value("gap_sign", s, f"{where}: family.gap_signs")
        box = {k: fam[k] for k in MUST_SHOW_BOX}
        for si, sign in enumerate(fam["gap_signs"]):
            rigs = draw_family(fam["rigs"], fam["seed"] + 1000 * si, box)
            per = fam["seeds_per_rig"]
            cols = {k: np.repeat(v, per).tolist() for k, v in rigs.items()}
            fseeds = [first + 7919 * si + 101 * r + j for r in range(fam["rigs"])
                      for j in range(per)]
            labels = [r for r in range(fam["rigs"]) for _ in range(per)]
            for cc in ccs:
                pt = dataclasses.replace(base, gap_sign=sign)
                tasks.append(Task(f"family|{sign}|{cc.name}", "family", cc, pc, pt, dur, cols,
                                  fseeds, labels, x0))
    return Study(d["name"], tasks, sweeps, names, n_seeds, dur, base, fam, where)


# -- running on Dask -----------------------------------------------------------------------------
def _progress(total: int, enabled: bool):  # noqa: ANN202
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, file=sys.stderr, unit="task", desc="study", dynamic_ncols=True)


def _quiet_worker_shutdown() -> None:
    """Run on each worker of a cluster of ours just before it closes: a worker's heartbeat
    in flight while the scheduler drops its connection is logged by Dask as an ERROR with a
    traceback (dask/distributed#7192), after a study that succeeded."""
    logging.getLogger("distributed.worker").setLevel(logging.CRITICAL)


#: Routes of the HTTP servers a Dask scheduler and its workers start whatever they are
#: told (distributed starts one even without a dashboard): none, unless a dashboard is asked
#: for. They also listen on loopback only (below), on a port the system picks.
LOOPBACK = "127.0.0.1"


def local_cluster(workers: int, dashboard: str | None = None) -> Any:
    """A Dask cluster of ours, every socket on 127.0.0.1 (TCP, ports the system picks): one
    worker thread in this process (workers = 0) or `workers` processes. The HTTP servers
    distributed always starts serve nothing; `dashboard` (HOST:PORT) asks for the
    scheduler's dashboard there (and its pages: /status, /metrics, /info ...)."""
    import dask
    from dask.distributed import LocalCluster

    routes: dict[str, list] = {"distributed.worker.http.routes": []}
    if dashboard is None:
        routes["distributed.scheduler.http.routes"] = []
    with dask.config.set(routes):
        return LocalCluster(n_workers=max(workers, 1), threads_per_worker=1,
                            processes=workers > 0, host=LOOPBACK, protocol="tcp://",
                            dashboard_address=dashboard or f"{LOOPBACK}:0",
                            worker_dashboard_address=None,
                            scheduler_kwargs={"dashboard": dashboard is not None})


def run_tasks(tasks: Sequence[Task], scheduler: str | None = None, workers: int = 0,
              progress: bool = True,
              on_done: Callable[[int, int], None] | None = None,
              dashboard: str | None = None) -> dict[str, dict[str, Any]]:
    """Every task on Dask; results by task key (the order of completion does not matter).

    scheduler: an address (tcp://127.0.0.1:8786) of a running scheduler; otherwise a
    `local_cluster` of `workers` processes (0: a worker thread in this process)."""
    from dask.distributed import Client, as_completed

    cluster = None
    if scheduler is not None:
        client = Client(scheduler, timeout=30)
    else:
        cluster = local_cluster(workers, dashboard)
        client = Client(cluster)
        if dashboard is not None:
            print(f"study: the Dask dashboard: {cluster.dashboard_link}", file=sys.stderr,
                  flush=True)
    bar = _progress(len(tasks), progress)
    results: dict[str, dict[str, Any]] = {}
    try:
        futures = [client.submit(run_task, t, key=f"maglev-study-{i}-{t.key}", pure=False)
                   for i, t in enumerate(tasks)]
        for done, fut in enumerate(as_completed(futures), 1):
            r = fut.result()
            results[r["key"]] = r
            if bar is not None:
                bar.update(1)
            if on_done is not None:
                on_done(done, len(tasks))
    finally:
        if bar is not None:
            bar.close()
        if cluster is not None:
            with contextlib.suppress(Exception):  # only quieter: never in the way of close
                client.run(_quiet_worker_shutdown)
        client.close()
        if cluster is not None:
            cluster.close()
    return results


# -- tables --------------------------------------------------------------------------------------
def _stats(vals: Sequence[float | None]) -> tuple[float, float, int]:
    a = np.array([np.nan if v is None else v for v in vals], float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return math.nan, math.nan, 0
    return float(np.mean(a)), float(np.std(a, ddof=1)) if a.size > 1 else 0.0, int(a.size)


def summarise(study: Study, results: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Per sweep value (or family) and controller: the mean and spread over seeds."""
    rows: list[dict[str, Any]] = []
    for t in study.tasks:
        r = results[t.key]
        labels = t.labels
        groups: dict[Any, list[int]] = {}
        if t.group == "family":
            groups[t.point.gap_sign] = list(range(len(labels)))
        else:
            for i, v in enumerate(labels):
                groups.setdefault(v, []).append(i)
        for value, idx in groups.items():
            def pick(name: str, idx: list[int] = idx, r: Mapping = r) -> list[Any]:
                return [r[name][i] for i in idx]

            st = pick("stable")
            row = {"group": t.group, "value": value, "controller": t.controller.name,
                   "runs": len(idx), "stable": int(sum(st)),
                   "diverged": int(sum(v is not None for v in pick("diverged_at_s")))}
            mres = pick("mean_residual_m")
            row["abs_mean_residual_m"] = _stats([None if v is None else abs(v)
                                                 for v in mres])[0]
            for name in ("settling_time_s", "mean_residual_m", "std_residual_m", "energy_j",
                         "overshoot_m"):
                mean, sd, _ = _stats(pick(name))
                row[name] = mean
                row[name + "_spread"] = sd
            sett = [v for v in pick("settling_time_s") if v is not None]
            row["worst_settling_s"] = max(sett) if sett and all(st) else math.nan
            rows.append(row)
    return {"name": study.name, "seeds": study.seeds, "duration_s": study.duration_s,
            "controllers": study.controllers, "base": dataclasses.asdict(study.base),
            "family": study.family, "rows": rows}


def _f(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}g}"


def markdown(summary: Mapping[str, Any]) -> str:
    """The study's tables (Table III style: mean +- spread over seeds)."""
    b = summary["base"]
    lines = [f"# Study: {summary['name']}", "",
             f"{summary['seeds']} seeds per point, {summary['duration_s']:g} s from x0 = "
             f"(-5 mm, 0), metrics on the measured position (residuals over the last 20 %: "
             f"8-10 s for 10 s runs). Base point: sensor noise {b['noise_std_m']:g} m, "
             f"quantisation {b['quantization_m']:g} m, delay {b['delay_samples']} sample(s), "
             f"T = {b['period_s'] * 1e3:g} ms, gap sign {b['gap_sign']}, coil lag "
             f"{b['coil_tau_s'] * 1e3:g} ms; the model is Table I.", "",
             "Columns: stable runs / runs; settling time mean +- spread (s); |mean "
             "residual| averaged over runs (m); mean residual mean +- spread (m); deviation "
             "(std of the error) mean +- spread (m); energy (16) (J); overshoot (m).", ""]
    rows = summary["rows"]
    groups: list[str] = []
    for r in rows:
        if r["group"] not in groups:
            groups.append(r["group"])
    for g in groups:
        lines += [f"## {g}", "",
                  "| value | controller | stable | settling [s] | worst settling [s] | "
                  "\\|mean residual\\| [m] | mean residual [m] | deviation [m] | energy [J] | "
                  "overshoot [m] |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if r["group"] != g:
                continue
            lines.append(
                f"| {r['value']} | {r['controller']} | {r['stable']}/{r['runs']} | "
                f"{_f(r['settling_time_s'])} +- {_f(r['settling_time_s_spread'], 2)} | "
                f"{_f(r['worst_settling_s'])} | {_f(r['abs_mean_residual_m'])} | "
                f"{_f(r['mean_residual_m'])} +- {_f(r['mean_residual_m_spread'], 2)} | "
                f"{_f(r['std_residual_m'])} +- {_f(r['std_residual_m_spread'], 2)} | "
                f"{_f(r['energy_j'])} | {_f(r['overshoot_m'])} |")
        lines.append("")
    return "\n".join(lines)


def plots(summary: Mapping[str, Any], study: Study, out: Path) -> list[Path]:
    """One PNG per sweep: settling, |mean residual| and deviation against the swept value."""
    from maglev_hil.deps import pyplot

    plt = pyplot()

    written = []
    rows = summary["rows"]
    for title, param, values in study.sweeps:
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
        for name in summary["controllers"]:
            rs = [r for r in rows if r["group"] == title and r["controller"] == name]
            xs = [r["value"] for r in rs] if numeric else list(range(len(rs)))
            for ax, key, spread in ((axes[0], "settling_time_s", "settling_time_s_spread"),
                                    (axes[1], "abs_mean_residual_m", None),
                                    (axes[2], "std_residual_m", "std_residual_m_spread")):
                ys = np.array([np.nan if r[key] is None else r[key] for r in rs], float)
                es = None if spread is None else np.array(
                    [np.nan if r[spread] is None else r[spread] for r in rs], float)
                ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=name)
        for ax, lab in zip(axes, ("settling time [s]", "|mean residual| [m]",
                                  "deviation [m]"), strict=True):
            ax.set_xlabel(param)
            ax.set_ylabel(lab)
            ax.grid(alpha=0.3)
            if not numeric:
                ax.set_xticks(range(len(values)), [str(v) for v in values])
        axes[1].set_yscale("log")
        axes[0].legend(fontsize=7)
        fig.suptitle(f"{summary['name']}: {title} ({summary['seeds']} seeds per point)")
        fig.tight_layout()
        safe = "".join(c if c.isalnum() else "_" for c in title).strip("_")
        p = out / f"{safe}.png"
        save_figure(fig, p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written


def write(summary: Mapping[str, Any], study: Study, out: Path,
          with_plots: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    md = write_text(out / "study.md", markdown(summary))
    js = write_text(out / "study.json", json.dumps(summary, indent=1, allow_nan=True,
                                                   default=str))
    files = [md, js]
    if with_plots:
        files += plots(summary, study, out)
    return files
