"""The simulator against the paper's simulation claims and NOTES.md's 1 ms measurements."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from maglev_hil.config import PlantConfig, SensorConfig
from maglev_hil.metrics import settling_time
from maglev_hil.sim import RunSpec, simulate, simulate_batch


def test_continuous_finite_time_reaches_1e20_by_0_1_s(plant_cfg, controllers):
    rec = simulate(plant_cfg, controllers["ft_ppi_sim"],
                   RunSpec(mode="continuous", duration_s=0.15))
    after = rec.t >= 0.1
    assert np.max(np.abs(rec.x1[after])) <= 1e-20  # the paper: +-4.435e-21 m after 0.092 s
    assert settling_time(rec.t, rec.x1) == pytest.approx(0.045, rel=0.10)


def test_continuous_p_pi_decays_exponentially(plant_cfg, controllers):
    rec = simulate(plant_cfg, controllers["ppi"], RunSpec(mode="continuous", duration_s=1.0))
    assert settling_time(rec.t, rec.x1) == pytest.approx(0.076, rel=0.10)
    assert abs(rec.x1[-1]) < 1e-6
    # Fig. 8: still converging, exponentially, between 0.8 s and 1 s (not finite-time)
    late = (rec.t >= 0.8)
    logs = np.log(np.abs(rec.x1[late]))
    slope = np.polyfit(rec.t[late], logs, 1)[0]
    assert -40.0 < slope < -5.0
    assert abs(rec.x1[-1]) > 1e-12


@pytest.mark.parametrize("name", ["ft_ppi_sim", "ft_ppi_experiment", "ppi"])
def test_explicit_discretization_diverges_at_1ms(plant_cfg, controllers, name):
    rec = simulate(plant_cfg, controllers[name],
                   RunSpec(duration_s=1.0, feedback="true", discretization="explicit"))
    assert rec.diverged
    assert 0.0 < rec.diverged_at_s <= 0.01  # NOTES.md: within 2..6 ms
    for series in rec.SERIES:  # reported, never as overflow or NaN
        assert np.all(np.isfinite(getattr(rec, series)))


@pytest.mark.parametrize("name, bound", [("ft_ppi_sim", 1e-18), ("ft_ppi_experiment", 1e-18),
                                         ("ppi", 1e-6)])
def test_implicit_discretization_is_stable_at_1ms(plant_cfg, controllers, name, bound):
    rec = simulate(plant_cfg, controllers[name],
                   RunSpec(duration_s=1.0, feedback="true", discretization="implicit"))
    assert not rec.diverged
    assert abs(rec.x1[-1]) <= bound
    assert len(rec) == 1001


def test_batch_columns_equal_single_runs(plant_cfg, controllers):
    cc = controllers["ft_ppi_experiment"]
    spec = RunSpec(duration_s=0.5)
    batch = simulate_batch(plant_cfg, cc, [0, 1, 2], spec)
    for i, seed in enumerate([0, 1, 2]):
        single = simulate(plant_cfg, cc, dataclasses.replace(spec, seed=seed))
        np.testing.assert_allclose(batch.x1[:, i], single.x1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(batch.u[:, i], single.u, rtol=1e-8, atol=1e-12)
    assert not np.array_equal(batch.y[:, 0], batch.y[:, 1])  # seeds differ


def test_batch_reports_divergence_per_run(plant_cfg, controllers):
    batch = simulate_batch(plant_cfg, controllers["ppi"], [0, 1],
                           RunSpec(duration_s=0.2, discretization="explicit"))
    assert np.all(np.isfinite(batch.diverged_at_s))
    assert np.all(np.isfinite(batch.x1)) and np.all(np.isfinite(batch.u))
    assert batch.run(0)["t"].size == round(batch.diverged_at_s[0] / 1e-3)


def test_noise_is_seeded_and_sized(plant_cfg, controllers):
    cc = controllers["ppi"]
    a = simulate(plant_cfg, cc, RunSpec(duration_s=0.3, seed=5, noise_std_m=1e-5))
    b = simulate(plant_cfg, cc, RunSpec(duration_s=0.3, seed=5, noise_std_m=1e-5))
    np.testing.assert_array_equal(a.y, b.y)
    resid = a.y - a.x1
    assert np.std(resid) == pytest.approx(1e-5, rel=0.1)


def test_quantisation_and_delay(plant_cfg, controllers):
    q = 1e-6
    pc = PlantConfig(plant_cfg.params, plant_cfg.x0,
                     SensorConfig(noise_std_m=0.0, quantization_m=q, delay_samples=1),
                     plant_cfg.envelope)
    rec = simulate(pc, controllers["ppi"], RunSpec(duration_s=0.2))
    np.testing.assert_allclose(rec.y / q, np.round(rec.y / q), atol=1e-9)
    # one sample late: y_k is the quantised x1_{k-1}
    np.testing.assert_allclose(rec.y[1:], q * np.round(rec.x1[:-1] / q), atol=1e-15)
    assert not rec.diverged


def test_record_saves_and_reads_back(tmp_path, plant_cfg, controllers):
    rec = simulate(plant_cfg, controllers["ppi"], RunSpec(duration_s=0.05))
    npz = np.load(rec.save(tmp_path / "r.npz"))
    np.testing.assert_array_equal(npz["u"], rec.u)
    csv = np.genfromtxt(rec.save(tmp_path / "r.csv"), delimiter=",", names=True)
    np.testing.assert_allclose(csv["x1"], rec.x1, rtol=1e-15)
    assert csv.dtype.names == rec.SERIES
    with pytest.raises(ValueError, match="unknown output format"):
        rec.save(tmp_path / "r.txt")


# -- the command as the rig's coil gets it ---------------------------------------------------------
def test_applied_command_at_1_mv_is_the_codecs_encoding_to_the_bit():
    """The simulator's rounding at 1 mV is the wire's own (`codec.volts_on_wire`): the two
    cannot drift apart unnoticed."""
    import numpy as np

    from maglev_hil.link.codec import VOLTAGE_STEP_V, volts_on_wire
    from maglev_hil.sim import applied_command

    rng = np.random.default_rng(7)
    u = np.concatenate([rng.uniform(-10.0, 10.0, 20_000), rng.normal(0.0122, 1e-3, 20_000),
                        (np.arange(-2000, 2000) + 0.5) * 1e-3])  # ties, too
    wire = np.array([volts_on_wire(v) for v in u.tolist()])
    assert np.array_equal(applied_command(u, VOLTAGE_STEP_V, -10.0, 10.0), wire)
    assert [applied_command(v, VOLTAGE_STEP_V, -10.0, 10.0) for v in u[:500].tolist()] == \
        wire[:500].tolist()
    assert applied_command(12.3456, 1e-3, -10.0, 10.0) == 10.0
    assert applied_command(np.array([-11.0, 0.0123456]), 0.0, -10.0, 10.0).tolist() == \
        [-10.0, 0.0123456]


def test_command_resolution_in_every_simulator(plant_cfg, controllers):
    """simulate, simulate_batch and simulate_family hold the same rounded command."""
    import numpy as np

    from maglev_hil.sim import RigFamily, RunSpec, simulate, simulate_batch, simulate_family

    cc = controllers["ft_ppi_experiment"]
    spec = RunSpec(duration_s=0.4, seed=3, command_resolution_v=1e-3)
    one = simulate(plant_cfg, cc, spec)
    assert np.array_equal(one.u, np.round(one.u * 1000.0) * 1e-3)
    batch = simulate_batch(plant_cfg, cc, [3], spec)
    fam = simulate_family(plant_cfg, cc, RigFamily(), [3], spec, keep=1, window=(0.2, 0.4))
    np.testing.assert_allclose(batch.u[:, 0], one.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fam.series["u"][:, 0], one.u, rtol=0, atol=1e-12)
    exact = simulate(plant_cfg, cc, RunSpec(duration_s=0.4, seed=3))
    assert not np.array_equal(exact.u, one.u)
