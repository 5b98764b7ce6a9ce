"""Numbers in configs (issue 17): every numeric key has a physically meaningful range, stated in
the schema and in the one-line error; NaN and +-inf are refused; the estimator's Riccati solve
is bounded; YAML numbers are read 1.2-style (`1:30` is not 90); a controller's period_s drives
the main job's loop.

Before: 1e300 for b_m, noise_std_m, accel_std, bias_std, max_frame_age_s gave tracebacks;
bias_std 0 cost 30 s, 1e-300 104 s, mu 1e+-300 70-85 s; k3 1e300 was accepted after 59 s; a
1e-12 kg disc, g0 1e-300, input bounds +-1e9, slew 1e-300 V/s and stuck_tolerance 1e300 were
accepted. The time bounds below are behaviour bounds sized for a loaded 2-CPU machine (the
figures measured are in the commit messages), not benchmarks.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from maglev_hil import exitcodes
from maglev_hil.config import (
    CONFIG_DIR,
    CONTROLLER_SCHEMA,
    DEFAULT_CONTROLLER,
    DEFAULT_PLANT,
    PLANT_SCHEMA,
    RIG_SCHEMA,
    ConfigError,
    load_controller,
    load_plant,
    load_rig_plant,
    read_yaml,
)
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.control.estimators import KalmanEstimator
from maglev_hil.control.implicit import Predictor
from maglev_hil.safety import DEFAULT_SAFETY, SAFETY_SCHEMA, check_safety_fits, load_safety

LOAD_S = 1.0  # the issue's bound: any config loads and is checked in under 1 s
SAFETY_FILES = sorted((CONFIG_DIR / "safety").glob("*.yaml"))


def numeric_keys(schema: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted key, check) of every int or float key of a schema."""
    out = []
    for key, spec in schema.items():
        if isinstance(spec, dict):
            out += numeric_keys(spec, f"{prefix}{key}.")
            continue
        typ, check, _ = spec
        types = typ if isinstance(typ, tuple) else (typ,)
        if float in types or int in types:
            out.append((f"{prefix}{key}", check))
    return out


def put(d: dict, dotted: str, value: Any) -> dict:
    cur = d
    *head, last = dotted.split(".")
    for k in head:
        cur = cur.setdefault(k, {})
    cur[last] = value
    return d


def write(tmp_path: Path, base: Path, dotted: str, value: Any) -> Path:
    d = put(yaml.safe_load(base.read_text(encoding="utf-8")) or {}, dotted, value)
    p = tmp_path / f"{base.stem}-{dotted}.yaml"
    p.write_text(yaml.safe_dump(d), encoding="utf-8")
    return p


def test_every_numeric_key_states_its_range():
    for schema in (PLANT_SCHEMA, RIG_SCHEMA, CONTROLLER_SCHEMA, SAFETY_SCHEMA):
        for key, check in numeric_keys(schema):
            assert check is not None, f"{key}: no range"
            assert check(1e300) is not None and check(-1e300) is not None, key


@pytest.mark.parametrize("kind, base, dotted, value, words", [
    ("plant", DEFAULT_PLANT, "model.b_m", 1e300, "must be in (0, 10] m"),
    ("plant", DEFAULT_PLANT, "sensor.noise_std_m", 1e300, "must be in [0, 0.01] m"),
    ("plant", DEFAULT_PLANT, "model.m_kg", 1e-12, "must be in [0.001, 1000] kg"),
    ("plant", DEFAULT_PLANT, "model.g0_mps2", 1e-300, "must be in [0.1, 100] m/s^2"),
    ("plant", DEFAULT_PLANT, "input.u_max", 1e9, "must be in [-1000, 1000] V"),
    ("plant", DEFAULT_PLANT, "input.u_min", -1e9, "must be in [-1000, 1000] V"),
    ("plant", DEFAULT_PLANT, "model.mu", 1e300, "must be in [0, 10000] 1/s"),
    ("controller", DEFAULT_CONTROLLER, "estimator.accel_std", 1e300, "must be in [1e-09"),
    ("controller", DEFAULT_CONTROLLER, "estimator.bias_std", 1e300, "must be in [1e-09"),
    ("controller", DEFAULT_CONTROLLER, "estimator.bias_std", 0.0, "must be in [1e-09"),
    ("controller", DEFAULT_CONTROLLER, "estimator.bias_std", 1e-300, "must be in [1e-09"),
    ("controller", DEFAULT_CONTROLLER, "gains.k3", 1e300, "must be in (0, 1e+06]"),
    ("controller", DEFAULT_CONTROLLER, "period_s", -1e-3, "must be in [1e-05, 1] s"),
    ("safety", DEFAULT_SAFETY, "sensor.max_frame_age_s", 1e300, "must be in [1e-05, 10] s"),
    ("safety", DEFAULT_SAFETY, "voltage.slew_v_per_s", 1e-300, "must be in [1, 1e+09] V/s"),
    ("safety", DEFAULT_SAFETY, "sensor.stuck_tolerance_m", 1e300, "must be in [0, 0.001] m"),
    ("safety", DEFAULT_SAFETY, "voltage.max_v", 1e6, "must be in [-1000, 1000] V"),
])
def test_the_issues_numbers_are_one_line_naming_the_range(tmp_path: Path, kind: str,
                                                          base: Path, dotted: str,
                                                          value: float, words: str):
    loader = {"plant": load_plant, "controller": load_controller, "safety": load_safety}[kind]
    path = write(tmp_path, base, dotted, value)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as exc:
        loader(path)
    assert time.perf_counter() - t0 < LOAD_S
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{path}: {dotted}: ") and words in msg, msg


@pytest.mark.parametrize("text", [".nan", ".inf", "-.inf"])
def test_nan_and_infinity_are_refused_for_every_numeric_key(tmp_path: Path, text: str):
    for base, loader, schema in ((DEFAULT_PLANT, load_plant, PLANT_SCHEMA),
                                 (DEFAULT_CONTROLLER, load_controller, CONTROLLER_SCHEMA),
                                 (DEFAULT_SAFETY, load_safety, SAFETY_SCHEMA)):
        for dotted, _ in numeric_keys(schema):
            path = write(tmp_path, base, dotted, "X")
            path.write_text(path.read_text(encoding="utf-8").replace("X", text),
                            encoding="utf-8")
            with pytest.raises(ConfigError) as exc:
                loader(path)
            assert f": {dotted}: " in str(exc.value) and "\n" not in str(exc.value)


def test_every_shipped_config_lies_inside_the_ranges():
    plants = sorted((CONFIG_DIR / "plant").glob("*.yaml"))
    for p in plants:
        pc = load_plant(p)
        for c in sorted((CONFIG_DIR / "controllers").glob("*.yaml")):
            cc = load_controller(c)
            build_estimator(cc, pc)
            build_controller(cc, pc)
    for r in sorted((CONFIG_DIR / "rigs").glob("*.yaml")):
        load_rig_plant(r)
    for s in SAFETY_FILES:
        check_safety_fits(load_safety(s), load_plant(DEFAULT_PLANT), 1e-3, 0.25)


def test_yaml_numbers_are_read_as_yaml_1_2(tmp_path: Path):
    p = tmp_path / "numbers.yaml"
    p.write_text("a: 1:30\nb: 190:20:30.15\nc: 1.5\nd: 0x1f\ne: -3\nf: 1_000\ng: yes\n",
                 encoding="utf-8")
    assert read_yaml(p) == {"a": "1:30", "b": "190:20:30.15", "c": 1.5, "d": 31, "e": -3,
                            "f": 1000, "g": True}
    path = write(tmp_path, DEFAULT_PLANT, "model.m_kg", "X")
    path.write_text(path.read_text(encoding="utf-8").replace("X", "1:30"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"model\.m_kg: expected float, got str '1:30'"):
        load_plant(path)


@pytest.mark.parametrize("accel_std, bias_std", [
    (0.05, 1e-9), (1e-9, 1e-9), (1e4, 1e4), (1e-9, 1e4), (1e4, 1e-9)])
def test_the_riccati_solve_ends_fast_or_refuses_in_one_line(accel_std: float, bias_std: float):
    pc = load_plant(DEFAULT_PLANT)
    cc = load_controller(DEFAULT_CONTROLLER)
    cc = dataclasses.replace(cc, estimator=dataclasses.replace(
        cc.estimator, accel_std=accel_std, bias_std=bias_std))
    for noise in (0.0, 4.32e-6, 1e-2):
        t0 = time.perf_counter()
        try:
            est = build_estimator(cc, pc, noise_std_m=noise)
        except ConfigError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(f"{cc.source}: estimator: ")
        else:
            assert isinstance(est, KalmanEstimator)
            assert all(g == g and abs(g) < float("inf") for g in est.gain)
        assert time.perf_counter() - t0 < LOAD_S


def test_the_shipped_gain_is_the_iterations_own():
    """The bounded iteration still converges on the shipped configs (130-280 iterations), so
    their figures are the ones published; a slow case falls back to the DARE solve."""
    from maglev_hil.control.estimators import _dare_gain, steady_state_gain

    est = build_estimator(load_controller(DEFAULT_CONTROLLER), load_plant(DEFAULT_PLANT))
    assert isinstance(est, KalmanEstimator)
    pr = Predictor.for_period(1e-3, 4.5)
    import numpy as np

    a = np.array([[1.0, pr.phi, pr.psi], [0.0, pr.decay, pr.phi], [0.0, 0.0, 1.0]])
    g = np.array([pr.psi, pr.phi, 0.0])
    q = np.outer(g, g) * 0.05**2 + np.diag([0.0, 0.0, 0.01**2])
    h = np.array([1.0, 0.0, 0.0])
    k_iter, k_dare = steady_state_gain(a, h, q, 4.32e-6**2), _dare_gain(a, h, q, 4.32e-6**2)
    assert np.allclose(k_iter, k_dare, rtol=1e-8, atol=0.0)


@pytest.mark.parametrize("mu", [0.0, 1e-300, 1e-8, 4.5, 1e4])
def test_the_predictor_is_finite_and_continuous_in_mu(mu: float):
    pr = Predictor.for_period(1e-3, mu)
    assert 0.0 < pr.phi <= 1e-3 and 0.0 < pr.psi <= 0.5e-6 and 0.0 < pr.decay <= 1.0
    if mu < 1e-3:
        assert pr.phi == pytest.approx(1e-3, rel=1e-9) and pr.psi == pytest.approx(0.5e-6,
                                                                                  rel=1e-9)


def _cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "maglev_hil", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_the_main_job_refuses_the_issues_plant_in_one_line_and_fast(tmp_path: Path):
    for dotted, value in (("model.b_m", 1e300), ("model.mu", 1e300)):
        path = write(tmp_path, DEFAULT_PLANT, dotted, value)
        r = _cli("--transport", "virtual", "--free-run", "--duration", "0.01", "--plant", path)
        assert r.returncode == exitcodes.BAD_INPUT, r.stderr
        assert r.stderr.count("\n") == 1 and f"{dotted}: must be in" in r.stderr


def test_a_controllers_period_drives_the_main_jobs_loop(tmp_path: Path):
    path = write(tmp_path, DEFAULT_CONTROLLER, "period_s", 2e-3)
    safety = write(tmp_path, DEFAULT_SAFETY, "sensor.timeout_s", 0.004)  # 4 ms < 5 ms
    r = _cli("--transport", "virtual", "--free-run", "--duration", "0.1", "--controller",
             path, "--safety", safety, "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    out = json.loads(r.stdout)
    assert out["run"]["rate_hz"] == 500.0 and out["timing"]["cycles"] == 50
    r = _cli("--transport", "virtual", "--free-run", "--duration", "0.1", "--controller",
             path, "--safety", safety, "--rate-hz", "1000", "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    assert json.loads(r.stdout)["run"]["rate_hz"] == 1000.0
