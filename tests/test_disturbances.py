"""Issue 15: disturbances that are not constant.

Time-varying forces on the rig family (ramp, sine, pulse) and the rig's own driver bounds;
the Kalman filter's ramp bias model (a bias-rate state) that removes the offset a ramp force
leaves with the constant-bias model; anti-windup "applied", which keeps the offset at zero
when the driver saturates (at the controller's bound, or at a bound only the rig applies,
with the applied input told); and the new fields at zero change nothing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from maglev_hil.config import CONFIG_DIR, ConfigError, PlantConfig, load_controller, load_plant
from maglev_hil.control import build_estimator
from maglev_hil.control.estimators import KalmanEstimator
from maglev_hil.control.ppi import BatchPPI, PPIController
from maglev_hil.plant import PlantParams, advance_rig, hold_input
from maglev_hil.sim import RigFamily, RunSpec, simulate_family

CTRL = CONFIG_DIR / "controllers"
P = PlantParams()
US = hold_input(P)


@pytest.fixture(scope="module")
def pc() -> PlantConfig:
    return load_plant(CONFIG_DIR / "plant" / "paper.yaml")


def _ramp_model(cc, rate_std: float = 0.03):  # noqa: ANN001, ANN202
    return dataclasses.replace(cc, estimator=dataclasses.replace(
        cc.estimator, bias_model="ramp", bias_rate_std=rate_std))


def _ctrl(name: str, **kw):  # noqa: ANN003, ANN202
    """A paper config (gains (14) or (15), which no re-tuning moves) with the bias fed."""
    cc = load_controller(CTRL / f"{name}.yaml")
    cc = dataclasses.replace(cc, estimator=dataclasses.replace(cc.estimator, feed_bias=True))
    return dataclasses.replace(cc, **kw)


# -- the new fields at zero ------------------------------------------------------------------------
def test_advance_rig_with_zero_forces_is_bit_identical():
    rng = np.random.default_rng(3)
    x1, x2 = rng.normal(0, 1e-3, 6), rng.normal(0, 1e-2, 6)
    k = {"inv_ma": np.full(6, 1 / (P.m_kg * P.a)), "gap0": P.gap0_m, "sign": 1.0, "mu": P.mu,
         "g0": P.g0_mps2, "accel": rng.normal(0, 0.05, 6), "tau": np.array([0, 1e-3] * 3)}
    u, ue = np.full(6, US), np.full(6, US * 0.9)
    plain = advance_rig(x1, x2, ue, u, 1e-3, **k)
    zero = advance_rig(x1, x2, ue, u, 1e-3, t=0.7, ramp=np.zeros(6), ramp_t0=0.0,
                       sine=np.zeros(6), sine_w=2 * np.pi * 5, pulse=np.zeros(6),
                       pulse_t0=0.0, pulse_t1=1.0, **k)
    for a, b in zip(plain, zero, strict=True):
        assert np.array_equal(a, b)


def test_family_columns_without_the_new_forces_are_unchanged(pc):
    """A column whose new fields are zero (inf bounds) runs exactly as the family without
    them, beside columns that have them: the varying path adds exact zeros."""
    cc = _ctrl("ppi")
    spec = RunSpec(duration_s=0.4)
    base = simulate_family(pc, cc, RigFamily(force_rel=0.005), [0, 1], spec, window=(0.2, 0.4))
    mixed = RigFamily(force_rel=0.005, ramp_rel_per_s=np.array([0.0, 0.0, 0.02]),
                      sine_rel=np.array([0.0, 0.0, 0.01]), sine_hz=5.0,
                      pulse_rel=np.array([0.0, 0.0, -0.1]), pulse_start_s=0.1, pulse_end_s=0.2,
                      rig_u_min=np.array([-np.inf, -np.inf, 0.0]))
    r = simulate_family(pc, cc, mixed, [0, 1, 2], spec, window=(0.2, 0.4))
    for name in ("mean_residual_m", "std_residual_m", "settling_time_s", "energy_j",
                 "final_abs_x1_m"):
        assert np.array_equal(getattr(r, name)[:2], getattr(base, name)), name
    assert r.mean_residual_m[2] != r.mean_residual_m[0]  # and the forces do act
    assert set(RigFamily().columns(2).FIELDS) >= {"ramp_rel_per_s", "sine_hz", "rig_u_max"}


def test_ramp_model_with_no_rate_noise_is_the_constant_model():
    a = KalmanEstimator(1e-3, P, 4.3e-6, 0.04, 0.002)
    b = KalmanEstimator(1e-3, P, 4.3e-6, 0.04, 0.002, bias_rate_std=0.0)
    assert a.gain == b.gain and b.bias_model == "constant"
    c = KalmanEstimator(1e-3, P, 4.3e-6, 0.04, 0.002, bias_rate_std=0.03)
    assert c.bias_model == "ramp" and len(c.gain) == 4


# -- the ramp bias model ---------------------------------------------------------------------------
def test_ramp_model_removes_the_ramp_offset(pc):
    """A ramp of 1 % m g0 per second from t = 0 on the model rig, the paper's P-PI (14) with
    the bias fed, mean residual over 2..3 s. Measured (seeds 0 and 1): +3.5e-7 / +3.6e-7 m
    with the constant bias, ~+5e-9 / +1.3e-8 m with the ramp model (bias_rate_std 0.02..0.05;
    ratio of the means 0.025; asserted: < 0.1)."""
    cc = _ctrl("ppi")
    spec = RunSpec(duration_s=3.0)
    rigs = RigFamily(ramp_rel_per_s=0.01)
    old = simulate_family(pc, cc, rigs, [0, 1], spec, window=(2.0, 3.0))
    new = simulate_family(pc, _ramp_model(cc), rigs, [0, 1], spec, window=(2.0, 3.0))
    assert old.stable.all() and new.stable.all()
    assert np.all(old.mean_residual_m > 2.5e-7)
    assert np.mean(np.abs(new.mean_residual_m)) < 0.1 * np.mean(old.mean_residual_m)
    # and it costs no deviation worth the name (measured +0.1 %)
    assert np.all(new.std_residual_m < 1.01 * old.std_residual_m)


def test_ramp_model_removes_the_ramp_offset_of_the_finite_time_law(pc):
    """The same for the finite-time law (the paper's gains (15), bias fed), a ramp of 2 % m
    g0 per second, 2 s, mean residual over 1.5..2 s. Measured (seeds 0, 1): +1.7e-7 / +2.0e-7
    m constant, +2.6e-9 / +3.7e-8 m ramp (ratio of the means 0.11; asserted: < 0.25: the
    window is short, its noise floor ~3e-8 m)."""
    cc = _ctrl("ft_ppi_experiment")
    spec = RunSpec(duration_s=2.0)
    rigs = RigFamily(ramp_rel_per_s=0.02)
    old = simulate_family(pc, cc, rigs, [0, 1], spec, window=(1.5, 2.0))
    new = simulate_family(pc, _ramp_model(cc), rigs, [0, 1], spec, window=(1.5, 2.0))
    assert old.stable.all() and new.stable.all()
    assert np.all(old.mean_residual_m > 1.2e-7)
    assert np.mean(np.abs(new.mean_residual_m)) < 0.25 * np.mean(old.mean_residual_m)


def test_a_resonator_removes_a_periodic_force_at_its_frequency(pc):
    """1 % m g0 at 20 Hz, P-PI (14) with the bias, deviation over 1.5..2 s (columns: no force,
    the sine). Measured (seed 0): without a resonator 4.74 / 8.22 um; with periodic_hz 20:
    4.764 / 4.763 um, the sine's penalty gone for +0.5 % of deviation."""
    cc = _ctrl("ppi")
    res = dataclasses.replace(cc, estimator=dataclasses.replace(cc.estimator, periodic_hz=20.0))
    rigs = RigFamily(sine_rel=np.array([0.0, 0.01]), sine_hz=20.0)
    spec = RunSpec(duration_s=2.0)
    old = simulate_family(pc, cc, rigs, [0, 0], spec, window=(1.5, 2.0)).std_residual_m
    new = simulate_family(pc, res, rigs, [0, 0], spec, window=(1.5, 2.0)).std_residual_m
    assert old[1] > 1.2 * old[0]
    assert new[1] < 1.01 * new[0] and new[0] < 1.02 * old[0]


def test_ramp_model_config_is_validated(tmp_path):
    base = (CTRL / "ppi.yaml").read_text().rstrip("\n") + "\n  feed_bias: true\n"
    assert "kind: kalman" in base and "bumpless: false" in base
    good = tmp_path / "good.yaml"
    good.write_text(base.replace("feed_bias: true", "feed_bias: true\n  bias_model: ramp\n"
                                 "  bias_rate_std: 0.05"))
    cc = load_controller(good)
    assert cc.estimator.bias_model == "ramp" and cc.estimator.bias_rate_std == 0.05
    est = build_estimator(cc, load_plant(CONFIG_DIR / "plant" / "paper.yaml"))
    assert isinstance(est, KalmanEstimator) and est.bias_model == "ramp"
    for text, key in [(base.replace("feed_bias: true", "feed_bias: true\n  bias_model: linear"),
                       "bias_model"),
                      (base.replace("kind: kalman", "kind: dirty").replace(
                          "feed_bias: true", "feed_bias: true\n  bias_model: ramp"),
                       "bias_model"),
                      (base.replace("feed_bias: true", "feed_bias: true\n  bias_rate_std: 0"),
                       "bias_rate_std"),
                      (base.replace("bumpless: false", "bumpless: false\nanti_windup: freeze"),
                       "anti_windup"),
                      (base.replace("feed_bias: true", "feed_bias: true\n  periodic_hz: 500"),
                       "periodic_hz"),
                      (base.replace("kind: kalman", "kind: dirty").replace(
                          "feed_bias: true", "feed_bias: true\n  periodic_hz: 5"),
                       "periodic_hz")]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=key):
            load_controller(bad)


# -- anti-windup -----------------------------------------------------------------------------------
def _mean(pc, cc, rigs, tell=False):  # noqa: ANN001, ANN202
    r = simulate_family(pc, cc, rigs, [0, 1], RunSpec(duration_s=2.0), window=(1.0, 2.0),
                        tell_applied=tell)
    assert r.stable.all()
    return r.mean_residual_m


def test_anti_windup_keeps_zero_offset_at_a_bound_noise_touches(pc):
    """The controller's own bound 2 % below the hold input, which the noise in u reaches
    now and then. Measured (1..2 s, seeds 0..3): conditional +6.2e-7 / +8.3e-7 / +5.7e-7 /
    +6.5e-7 m, applied +3.4e-8 / +3.7e-8 / -3.9e-9 / +1.5e-8 m."""
    cc = _ctrl("ppi", u_min=0.98 * US)
    old = _mean(pc, dataclasses.replace(cc, anti_windup="conditional"), RigFamily())
    new = _mean(pc, cc, RigFamily())
    assert np.all(old > 3.0e-7)
    assert np.all(np.abs(new) < 1.5e-7)


def test_a_bound_only_the_rig_applies_needs_the_applied_input_told(pc):
    """The same bound on the rig only, lifted from -5 mm (the lift saturates it): told the
    command, the Kalman bias absorbs what the rig withheld, the command keeps winding (the
    loop is open), and the disc rests where the rig's bound input holds it (open-loop
    stable gap: measured -1.16e-4 m); told the applied input, the offset is the
    controller-bound case's (+4.2e-8 / +4.4e-8 m)."""
    cc = _ctrl("ppi")
    rigs = RigFamily(rig_u_min=0.98 * US)
    untold = _mean(pc, cc, rigs)
    told = _mean(pc, cc, rigs, tell=True)
    assert np.all(untold < -5e-5)
    assert np.all(np.abs(told) < 1.5e-7)


@pytest.mark.parametrize("where", ["controller", "rig"])
def test_offset_returns_to_zero_after_a_saturated_interval(pc, where):
    """A pulse of -100 % m g0 for 40 ms at 0.3 s against u_max = 1.5 u*: the driver
    saturates and the disc falls ~3 mm; 0.7..1.2 s later the offset is back at zero."""
    pulse = {"pulse_rel": -1.0, "pulse_start_s": 0.3, "pulse_end_s": 0.34}
    if where == "controller":
        cc, rigs = _ctrl("ppi", u_max=1.5 * US), RigFamily(**pulse)
    else:
        cc, rigs = _ctrl("ppi"), RigFamily(rig_u_max=1.5 * US, **pulse)
    r = simulate_family(pc, cc, rigs, [0], RunSpec(duration_s=1.5), window=(1.0, 1.5), keep=1,
                        tell_applied=where == "rig")
    x1, t = r.series["x1"][:, 0], r.series["t"]
    assert x1[(t > 0.3) & (t < 0.4)].min() < -1e-3  # it did saturate and fall
    assert r.stable.all() and abs(r.mean_residual_m[0]) < 5e-8


def test_anti_windup_changes_nothing_without_saturation(pc):
    cc = _ctrl("ppi")
    spec = RunSpec(duration_s=0.4)
    a = simulate_family(pc, cc, RigFamily(force_rel=0.005), [0, 1], spec, window=(0.2, 0.4))
    b = simulate_family(pc, dataclasses.replace(cc, anti_windup="conditional"),
                        RigFamily(force_rel=0.005), [0, 1], spec, window=(0.2, 0.4))
    assert cc.anti_windup == "applied"
    for name in ("mean_residual_m", "std_residual_m", "energy_j", "final_abs_x1_m"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_sustained_clamp_holds_the_integral_term_within_it():
    c = PPIController(load_controller(CTRL / "ppi.yaml").gains, 1e-3, P, u_max=0.02)
    for _ in range(60):  # far below the set point: the law asks for volts
        assert c.update(-3e-3, 0.0) == 0.02
    assert -c.gains.k3 * c.z == pytest.approx(0.02, rel=1e-12)


def test_tell_applied_floats_match_the_batch():
    """PPIController.tell_applied and BatchPPI(applied=) redo the last integration at the
    input the rig applied, the same on floats and arrays."""
    g = load_controller(CTRL / "ppi.yaml").gains
    c = PPIController(g, 1e-3, P)
    b = BatchPPI(PPIController(g, 1e-3, P), 1)
    rng = np.random.default_rng(0)
    applied = None
    for k in range(80):
        x1, x2 = float(rng.normal(-1e-5, 5e-6)), float(rng.normal(0.0, 1e-4))
        u = c.update(x1, x2)
        ub = b.update(np.array([x1]), np.array([x2]), None, applied)
        assert ub[0] == pytest.approx(u, rel=1e-9, abs=1e-15)
        ua = min(u, 0.99 * US) if k % 3 else u  # the rig clamps now and then
        c.tell_applied(ua)
        applied = np.array([ua])
    assert b.update(np.array([0.0]), np.array([0.0]), None, applied)[0] == pytest.approx(
        c.update(0.0, 0.0), rel=1e-9)
    assert c.z == pytest.approx(float(b.z[0]), rel=1e-9)
    plain = PPIController(g, 1e-3, P)  # told nothing: another integrator
    for _ in range(3):
        plain.update(-1e-5, 0.0)
    assert plain.z != c.z
