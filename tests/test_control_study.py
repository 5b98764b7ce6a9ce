"""Issue 11: control that survives a rig that is not the model.

Zero steady-state error under mismatch (the Kalman bias fed into the implicit prediction),
rig files (--rig-plant), the vectorised family simulator, the pre-arm check, `study` on Dask
(one worker and a two-worker cluster on loopback give the same tables), `tune`, and the
shipped tuned configs against the issue's bounds on a small seeded family.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maglev_hil.cli import main as cli_main
from maglev_hil.config import (
    CONFIG_DIR,
    ConfigError,
    PlantConfig,
    load_controller,
    load_plant,
    load_rig_plant,
)
from maglev_hil.paper import PAPER_TABLE_II
from maglev_hil.prearm import check
from maglev_hil.sim import RigFamily, RunSpec, simulate, simulate_batch, simulate_family
from maglev_hil.study import MUST_SHOW_SENSOR, draw_family

CTRL = CONFIG_DIR / "controllers"
PLANT = CONFIG_DIR / "plant" / "paper.yaml"

#: the issue's bounds: (|mean residual| mean, deviation mean, worst settling), Table II's
BOUNDS = {f"{name}_tuned": (t["mean_residual_m"], t["std_residual_m"], t["settling_time_s"])
          for name, t in (("ft_ppi", PAPER_TABLE_II["ft_ppi_experiment"]),
                          ("ppi", PAPER_TABLE_II["ppi"]))}

RIG_YAML = """\
model: {m_kg: 0.126, mu: 5.4, g0_mps2: 9.80665, a: 24000.0, b_m: 0.0577}
xi_star_m: 0.03
sensor: {noise_std_m: 4.32e-6, quantization_m: 1.0e-6, delay_samples: 1}
coil: {tau_s: 0.8e-3}
disturbance: {force_n: 0.010}
"""


@pytest.fixture(scope="module")
def pc() -> PlantConfig:
    return load_plant(PLANT)


def _with_bias(cc, on: bool = True):  # noqa: ANN001, ANN202
    return dataclasses.replace(cc, estimator=dataclasses.replace(cc.estimator, feed_bias=on))


# -- the offset mechanism ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["ft_ppi_experiment", "ppi"])
def test_fed_bias_removes_the_mismatch_offset(pc, name):
    """l at x1.2 / x0.8 and a force of +-1 % m*g0: the review's offsets, gone with feed_bias."""
    cc = load_controller(CTRL / f"{name}.yaml")
    rigs = RigFamily(a_scale=np.array([1 / 1.2, 1 / 0.8, 1.0, 1.0]),
                     force_rel=np.array([0.0, 0.0, 0.01, -0.01]))
    spec = RunSpec(duration_s=4.0)
    off = simulate_family(pc, cc, rigs, [0] * 4, spec, window=(2.0, 4.0))
    on = simulate_family(pc, _with_bias(cc), rigs, [0] * 4, spec, window=(2.0, 4.0))
    # the review measured +7.33e-6 / -1.24e-5 m for (15), +4.16e-5 / -6.24e-5 m for (14)
    assert np.all(np.abs(off.mean_residual_m[:2]) > 5e-6)
    assert np.all(np.abs(off.mean_residual_m[2:]) > 2e-7)
    assert np.all(np.abs(on.mean_residual_m) < 1e-7)
    assert on.stable.all()


def test_fed_bias_leaves_the_true_state_runs_alone(pc):
    """True-state feedback has no estimator, so no bias: finite-time to 1e-18 m at 1 kHz."""
    cc = _with_bias(load_controller(CTRL / "ft_ppi_experiment.yaml"))
    rec = simulate(pc, cc, RunSpec(duration_s=1.0, feedback="true"))
    assert abs(rec.x1[-1]) <= 1e-18


def test_delay_aware_kalman_predicts_the_present(pc):
    """With the sensor's one-sample delay known to the model, the estimate is of x_k."""
    cc = load_controller(CTRL / "ppi.yaml")
    delayed = dataclasses.replace(pc, sensor=MUST_SHOW_SENSOR)
    rec = simulate(delayed, cc, RunSpec(duration_s=0.3, noise_std_m=0.0))
    err_now = np.max(np.abs(rec.x1_hat[20:] - rec.x1[20:]))
    err_then = np.max(np.abs(rec.x1_hat[20:] - rec.x1[19:-1]))
    assert err_now < 0.2 * err_then


# -- rigs that differ from the model -----------------------------------------------------------
def test_family_columns_equal_batch_on_the_model(pc):
    cc = load_controller(CTRL / "ft_ppi_experiment.yaml")
    spec = RunSpec(duration_s=0.5)
    fam = simulate_family(pc, cc, RigFamily(), [0, 1], spec, keep=2, window=(0.3, 0.5))
    batch = simulate_batch(pc, cc, [0, 1], spec)
    np.testing.assert_allclose(fam.series["x1"], batch.x1, rtol=0, atol=1e-15)


def test_rig_file_single_run_equals_family_column(tmp_path, pc):
    path = tmp_path / "rig.yaml"
    path.write_text(RIG_YAML)
    rig = load_rig_plant(path)
    assert rig.coil_tau_s == 0.8e-3 and rig.force_n == 0.010 and not rig.is_model
    model = dataclasses.replace(pc, sensor=MUST_SHOW_SENSOR)
    cc = load_controller(CTRL / "ft_ppi_experiment.yaml")
    spec = RunSpec(duration_s=0.5, seed=3)
    one = simulate(model, cc, spec, rig)
    p = pc.params
    fam = RigFamily(m_scale=0.126 / p.m_kg, a_scale=24000.0 / p.a, mu_scale=5.4 / p.mu,
                    gap_scale=(0.0577 - 0.03) / p.gap0_m,
                    force_rel=0.010 / (p.m_kg * p.g0_mps2), coil_tau_s=0.8e-3)
    col = simulate_family(model, cc, fam, [3], spec, rig_sensor=rig.sensor, keep=1,
                          window=(0.3, 0.5))
    np.testing.assert_allclose(col.series["x1"][:, 0], one.x1, rtol=0, atol=1e-12)
    assert np.max(np.abs(one.x1 - simulate(model, cc, spec).x1)) > 1e-6  # it is another rig


def test_rig_file_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(RIG_YAML.replace("tau_s: 0.8e-3", "tau_s: -1.0"))
    with pytest.raises(ConfigError, match=r"coil\.tau_s: must be in \[0, 1\] s"):
        load_rig_plant(bad)
    bad.write_text(RIG_YAML + "extra: 1\n")
    with pytest.raises(ConfigError, match="extra: unknown key"):
        load_rig_plant(bad)
    with pytest.raises(ConfigError, match="coil: unknown key"):  # not in a --plant file
        load_plant(tmp_path.joinpath("m.yaml").write_text(RIG_YAML) and tmp_path / "m.yaml")


def test_virtual_transport_rig_plant_matches_simulate(tmp_path, capsys, pc):
    """--rig-plant on the main job (free-run) reproduces simulate --rig-plant."""
    path = tmp_path / "rig.yaml"
    path.write_text(RIG_YAML)
    log = tmp_path / "run.npz"
    model = tmp_path / "model.yaml"
    model.write_text(PLANT.read_text().replace("quantization_m: 0.0 ", "quantization_m: 1.0e-6")
                     .replace("delay_samples: 0 ", "delay_samples: 1 "))
    status = cli_main(["--transport", "virtual", "--free-run", "--duration", "0.5",
                       "--plant", str(model), "--rig-plant", str(path), "--log", str(log),
                       "--controller", str(CTRL / "ft_ppi_experiment.yaml"), "--json"])
    assert status == 0
    out = json.loads(capsys.readouterr().out)
    assert not out["diverged"]
    rows = np.load(log)
    rec = simulate(load_plant(model), load_controller(CTRL / "ft_ppi_experiment.yaml"),
                   RunSpec(duration_s=0.5), load_rig_plant(path))
    n = min(rows["y_m"].size, len(rec)) - 1
    np.testing.assert_allclose(rows["y_m"][:n], rec.y[:n], rtol=0, atol=1e-12)


# -- the shipped tuned configs on a small seeded family -----------------------------------------
@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_tuned_configs_meet_the_issue_bounds(pc, name):
    """The must-show family (8 rigs per gap sign of the rig under the shipped model, seeds of
    ours), 10 s, measured y."""
    cc = load_controller(CTRL / f"{name}.yaml")
    assert cc.tuning and cc.estimator.feed_bias and cc.uncertainty
    res, dev, settle, stable = [], [], [], []
    model = dataclasses.replace(pc, sensor=MUST_SHOW_SENSOR)
    for i, sign_rel in enumerate((1.0, -1.0)):
        rigs = RigFamily(**draw_family(8, 2024 + i), sign_rel=sign_rel)
        r = simulate_family(model, cc, rigs, [100 + 10 * i + k for k in range(8)],
                            RunSpec(duration_s=10.0))
        stable.append(r.stable)
        res.append(np.abs(r.mean_residual_m))
        dev.append(r.std_residual_m)
        settle.append(r.settling_time_s)
    b_res, b_dev, b_settle = BOUNDS[name]
    assert np.concatenate(stable).all()
    assert np.mean(np.concatenate(res)) <= b_res
    assert np.mean(np.concatenate(dev)) <= b_dev
    assert np.max(np.concatenate(settle)) <= b_settle


# -- study on Dask ------------------------------------------------------------------------------
STUDY = """\
name: tiny
plant: paper
controllers: [ppi, {config: ppi, name: ppi+bias, feed_bias: true}]
duration_s: 0.6
seeds: 2
sweeps:
  - {param: l_scale, values: [0.8, 1.25]}
  - {param: noise_std_m, values: [1.0e-6, 1.0e-5]}
family: {rigs: 2, seed: 5}
"""


def test_study_same_tables_in_process_and_on_a_loopback_cluster(tmp_path):
    from dask.distributed import LocalCluster

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(STUDY)
    one = tmp_path / "one"
    assert cli_main(["study", str(cfg), "--out", str(one), "--no-plots", "--no-progress"]) == 0
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, worker_dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        two = tmp_path / "two"
        assert cli_main(["study", str(cfg), "--out", str(two), "--no-plots",
                         "--scheduler", address]) == 0
    assert (one / "study.md").read_text() == (two / "study.md").read_text()
    table = (one / "study.md").read_text()
    assert "| 0.8 | ppi | 2/2 |" in table and "## family" in table


def test_study_writes_plots_and_refuses_bad_files(tmp_path, capsys):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(STUDY.replace("duration_s: 0.6", "duration_s: 0.3").replace(
        "family: {rigs: 2, seed: 5}\n", ""))
    assert cli_main(["study", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    assert (tmp_path / "o" / "l_scale.png").stat().st_size > 1000
    cfg.write_text(STUDY.replace("l_scale", "l_scal"))
    capsys.readouterr()
    assert cli_main(["study", str(cfg), "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sweeps[0].param" in err[0]


def test_tune_writes_a_config_that_records_its_tuning(tmp_path):
    out = tmp_path / "t.yaml"
    r = subprocess.run([sys.executable, "-m", "maglev_hil", "tune", "--controller-type", "ppi",
                        "--out", str(out), "--evaluations", "4", "--popsize", "3", "--rigs",
                        "1", "--duration", "0.4", "--quiet"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    cc = load_controller(out)
    assert cc.tuning["tool"] == "maglev-hil tune" and "CMA-ES" in cc.tuning["optimiser"]
    assert cc.estimator.feed_bias and cc.uncertainty["coil_tau_s"] == 1e-3
    check(cc, load_plant(PLANT), 1e-3)


def test_shipped_study_files_load():
    from maglev_hil.study import load_study

    for p in sorted((CONFIG_DIR / "studies").glob("*.yaml")):
        s = load_study(p)
        assert s.tasks, p
    assert Path(CONFIG_DIR / "studies" / "control-study.yaml").is_file()
