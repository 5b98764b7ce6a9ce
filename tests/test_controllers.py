"""P-PI (2) and finite-time P-PI (3): the law, its discretizations, saturation and batches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maglev_hil.config import Gains
from maglev_hil.control import build_controller, implicit
from maglev_hil.control.implicit import (
    ARRAYS,
    FLOATS,
    MAX_ITERATIONS,
    NEWTON_ITERATIONS,
    resolution,
)
from maglev_hil.control.ppi import BatchPPI, PPIController, law, spow, spow_array
from maglev_hil.plant import PlantParams, advance, hold_input, input_gain, rhs
from maglev_hil.sim import RunSpec, simulate

P = PlantParams()
FT13 = Gains(12.6, 16.0, 180.0, 0.75)
PPI14 = Gains(40.0, 18.0, 180.0, 1.0)


def test_sgn_of_zero_is_zero():
    assert spow(0.0, 2 / 3) == 0.0 and spow(-0.0, 1 / 3) == 0.0
    assert spow(-8.0, 1 / 3) == pytest.approx(-2.0)
    np.testing.assert_array_equal(spow_array(np.array([-8.0, 0.0, 8.0]), 1 / 3), [-2.0, 0.0, 2.0])
    u0, u, dz = law(0.0, 0.0, 0.25, FT13)
    assert u0 == 0.0 and dz == 0.0 and u == -FT13.k3 * 0.25


@pytest.mark.parametrize("alpha", [0.7, 0.75, 0.9, 1.0])
def test_finite_time_law_is_homogeneous(alpha):
    """(5) is homogeneous with weights (1, alpha, 2 alpha - 1) for (x1, x2, x3): scaling the
    state by the dilation scales u by eps^(2 alpha - 1) and z' by eps^(3 alpha - 2)."""
    g = Gains(12.6, 16.0, 180.0, alpha)
    rng = np.random.default_rng(7)
    for _ in range(50):
        x1, x2, z = rng.normal(size=3) * (1e-3, 1e-2, 1e-3)
        eps = float(rng.uniform(1e-4, 1e2))
        u0, u, dz = law(x1, x2, z, g)
        u0e, ue, dze = law(eps * x1, eps**alpha * x2, eps ** (2 * alpha - 1) * z, g)
        assert u0e == pytest.approx(eps**alpha * u0, rel=1e-11)
        assert ue == pytest.approx(eps ** (2 * alpha - 1) * u, rel=1e-9, abs=1e-300)
        assert dze == pytest.approx(eps ** (3 * alpha - 2) * dz, rel=1e-11)


def test_alpha_one_is_the_traditional_p_pi():
    assert PPI14.exponents == (1.0, 1.0, 1.0)
    u0, u, dz = law(-2e-3, 0.05, 0.01, PPI14)
    assert u0 == pytest.approx(0.05 + 40 * -2e-3)
    assert u == pytest.approx(-18 * u0 - 180 * 0.01)
    assert dz == pytest.approx(u0)


@pytest.mark.parametrize("bad", [{"alpha": 0.66}, {"alpha": 1.01}, {"k2": 0.0}, {"k1": -1.0}])
def test_gains_are_validated(bad):
    kw = {"k1": 1.0, "k2": 1.0, "k3": 1.0, "alpha": 0.75} | bad
    with pytest.raises(ValueError):
        Gains(**kw)


def test_linear_p_pi_closed_loop_poles_match_characteristic_polynomial(plant_cfg, controllers):
    """Linearised at the hold point, (10) + (2) has the characteristic polynomial
    s^3 + (mu + l k2) s^2 + (l (k1 k2 + k3) - c) s + l k1 k3, c the open-loop stiffness.
    A small-signal continuous-time run must be a sum of exponentials at those roots."""
    gain, us, h = input_gain(P), hold_input(P), 1e-7
    c = (rhs(h, 0.0, us, P)[1] - rhs(-h, 0.0, us, P)[1]) / (2 * h)
    k1, k2, k3 = PPI14.k1, PPI14.k2, PPI14.k3
    roots = np.roots([1.0, P.mu + gain * k2, gain * (k1 * k2 + k3) - c, gain * k1 * k3])
    assert np.all(roots.real < 0) and np.all(roots.imag == 0)
    slow = np.sort(roots.real)[1:]  # the fast root (~ -1.4e4 s^-1) has died out after 3 ms
    rec = simulate(plant_cfg, controllers["ppi"],
                   RunSpec(mode="continuous", duration_s=0.5, x0=(-1e-6, 0.0)))
    sel = rec.t >= 3e-3
    basis = np.exp(np.outer(rec.t[sel], slow))
    coef, *_ = np.linalg.lstsq(basis, rec.x1[sel], rcond=None)
    fit = basis @ coef
    rel = np.max(np.abs(fit - rec.x1[sel])) / np.max(np.abs(rec.x1[sel]))
    assert rel < 2e-3
    # and a wrong root set does not fit: the test can tell
    wrong = np.exp(np.outer(rec.t[sel], slow * 1.1))
    coef_w, *_ = np.linalg.lstsq(wrong, rec.x1[sel], rcond=None)
    assert np.max(np.abs(wrong @ coef_w - rec.x1[sel])) / np.max(np.abs(rec.x1[sel])) > 10 * rel


@pytest.mark.parametrize("gains", [FT13, Gains(12.65, 3.45, 8.35, 0.75), Gains(5, 4, 30, 0.8),
                                   Gains(5, 4, 30, 0.7)])
def test_implicit_root_matches_bisection_to_rounding(gains):
    """Newton in (r, v) plus polish agrees with a bracketed Newton-bisection on F(u) itself (the
    fallback, a different method in a different variable) over random states from
    1e-20 m to millimetres, from random starting guesses. Both are limited by F's own rounding
    noise (w is a difference of terms ~1e3 times larger): 55 ulps was the worst measured over
    3000 states for alpha = 0.7, so 64 ulps is the bound; F changes sign across it."""
    rng = np.random.default_rng(3)
    c = PPIController(gains, 1e-3, P, "implicit").solver
    for _ in range(400):
        x1 = rng.normal() * 10.0 ** rng.uniform(-20, -3)
        x2 = rng.normal() * 10.0 ** rng.uniform(-20, -1)
        z = -hold_input(P) / gains.k3 + rng.normal() * 10.0 ** rng.uniform(-8, -3)
        coeffs = c.coefficients(x1, x2)
        u, steps = c.solve(FLOATS, *coeffs, z, rng.normal() * 0.1)
        assert steps <= MAX_ITERATIONS
        if u in (c.u_min, c.u_max):
            continue
        u_bisect, _ = c.bracketed(*coeffs, z, 0.0)
        assert abs(u - u_bisect) <= 64 * math.ulp(u)
        step = 256 * math.ulp(u)
        assert c.residual(u - step, *coeffs, z)[0] < 0.0 < c.residual(u + step, *coeffs, z)[0]


def _random_states(gains, n, seed):
    """States from 1e-20 m to millimetres, integrators near the hold, random guesses."""
    rng = np.random.default_rng(seed)
    x1 = rng.normal(size=n) * 10.0 ** rng.uniform(-20, -3, n)
    x2 = rng.normal(size=n) * 10.0 ** rng.uniform(-20, -1, n)
    z = -hold_input(P) / gains.k3 + rng.normal(size=n) * 10.0 ** rng.uniform(-8, -3, n)
    return x1, x2, z, rng.normal(size=n) * 0.1


@pytest.mark.parametrize("gains", [FT13, Gains(12.65, 3.45, 8.35, 0.75), Gains(5, 4, 30, 0.8),
                                   Gains(5, 4, 30, 0.7), PPI14])
def test_the_solver_on_arrays_is_the_solver_on_floats(gains):
    """One core, two number kinds: each element of the array solve is the float solve's root
    to within the resolution of recovering u (the float path also polishes; measured: a third
    of it at most)."""
    c = PPIController(gains, 1e-3, P, "implicit").solver
    x1, x2, z, guess = _random_states(gains, 300, 5)
    ua, _ = c.solve(ARRAYS, *c.coefficients(x1, x2), z, guess)
    for i in range(x1.size):
        coeffs = c.coefficients(float(x1[i]), float(x2[i]))
        uf, _ = c.solve(FLOATS, *coeffs, float(z[i]), float(guess[i]))
        assert abs(ua[i] - uf) <= resolution(FLOATS, coeffs[0], coeffs[1], uf)


def test_array_elements_that_do_not_converge_fall_back_one_by_one(monkeypatch):
    """An element Newton leaves unconverged gets the bracketed solver's answer, exactly; the
    others keep theirs."""
    c = PPIController(FT13, 1e-3, P, "implicit").solver
    x1, x2, z, guess = _random_states(FT13, 40, 9)
    coeffs = c.coefficients(x1, x2)
    full, _ = c.solve(ARRAYS, *coeffs, z, guess)
    monkeypatch.setattr(implicit, "NEWTON_ITERATIONS", 6)
    with np.errstate(all="ignore"):
        _, failed, _ = c.newton(ARRAYS, *coeffs, z, guess)
    assert 0 < failed.sum() < failed.size
    u, _ = c.solve(ARRAYS, *coeffs, z, guess)
    for i in range(x1.size):
        if failed[i]:
            args = (coeffs[0][i], coeffs[1][i], coeffs[2][i], coeffs[3][i], z[i])
            assert u[i] == min(max(c.bracketed(*args, float(guess[i]))[0], c.u_min), c.u_max)
        else:
            assert abs(u[i] - full[i]) <= resolution(FLOATS, coeffs[0][i], coeffs[1][i], u[i])


def test_newton_solver_needs_few_iterations_on_a_trajectory():
    c = PPIController(FT13, 1e-3, P, "implicit")
    x1, x2, its = -5e-3, 0.0, []
    for _ in range(1000):
        u = c.update(x1, x2)
        its.append(c.iterations)
        x1, x2 = advance(x1, x2, u, 1e-3, P)
    assert np.median(its) <= 4 and max(its) <= NEWTON_ITERATIONS  # never fell back
    assert abs(x1) < 1e-18


def test_implicit_law_holds_at_the_predicted_next_state():
    """With the plant's own one-period prediction, the applied u equals the law evaluated
    at the next state (the definition of the implicit discretization)."""
    c = PPIController(FT13, 1e-3, P, "implicit")
    x1, x2 = -3e-3, 0.01
    z0 = c.z
    u = c.update(x1, x2)
    a1, b1, a2, b2 = c.solver.coefficients(x1, x2)
    x1n, x2n = a1 + b1 * u, a2 + b2 * u
    _, u_law, dz = law(x1n, x2n, z0 + c.period_s * law(x1n, x2n, 0.0, FT13)[2], FT13)
    assert u == pytest.approx(u_law, rel=1e-12)
    # and the model prediction is close to the true plant's next state
    t1, _ = advance(x1, x2, u, 1e-3, P)
    assert abs(t1 - x1n) < 1e-6


@pytest.mark.parametrize("disc", ["explicit", "implicit"])
def test_saturation_and_anti_windup(disc):
    # the first input at -5 mm is ~6 V (explicit) or ~0.13 V (implicit, the law at the
    # predicted next state): a bound of 0.05 V saturates both
    c = PPIController(FT13, 1e-3, P, disc, u_min=-0.05, u_max=0.05, anti_windup="conditional")
    x1, x2 = -5e-3, 0.0
    zs, us = [], []
    for _ in range(5):
        us.append(c.update(x1, x2))
        zs.append(c.z)
    # the law asks for several volts here; the output stays at the bound
    assert all(u == 0.05 for u in us) and c.saturated
    # integrating z' = [u0]^(1/3) < 0 would raise u further: z must not move
    assert all(z == zs[0] for z in zs)
    # anti_windup "applied" (the default): z integrates at the applied input until the clamp
    # has lasted `sustained` samples, then the integral term alone is held at the bound
    a = PPIController(FT13, 1e-3, P, disc, u_min=-0.05, u_max=0.05)
    assert a.anti_windup == "applied" and a.sustained == 20
    za = []
    for _ in range(40):
        assert a.update(x1, x2) == 0.05
        za.append(a.z)
    assert za[5] < za[0] < 0.0  # it integrates while the clamp is young
    assert all(-FT13.k3 * z == pytest.approx(0.05, rel=1e-12) for z in za[19:])
    # unsaturated, the integrator moves
    free = PPIController(FT13, 1e-3, P, disc)
    free.update(x1, x2)
    free.update(x1, x2)
    assert free.z < 0.0


@pytest.mark.parametrize("disc", ["explicit", "implicit"])
@pytest.mark.parametrize("gains", [FT13, PPI14])
def test_bumpless_start_begins_at_the_hold_input(disc, gains):
    c = PPIController(gains, 1e-3, P, disc, bumpless=True)
    assert c.update(-5e-3, 0.0) == pytest.approx(hold_input(P), rel=1e-9)
    plain = PPIController(gains, 1e-3, P, disc)
    # without it, the first input is far from the hold input (0.0122 V)
    assert plain.update(-5e-3, 0.0) > 0.1


def test_nan_in_gives_nan_out():
    c = PPIController(FT13, 1e-3, P, "implicit")
    assert math.isnan(c.update(math.nan, 0.0))


@pytest.mark.parametrize("disc", ["explicit", "implicit"])
@pytest.mark.parametrize("name", ["ft_ppi_sim", "ppi"])
def test_batch_law_equals_scalar_law(plant_cfg, controllers, name, disc):
    rng = np.random.default_rng(11)
    n = 6
    scalars = [build_controller(controllers[name], plant_cfg, 1e-3, disc) for _ in range(n)]
    batch = BatchPPI(build_controller(controllers[name], plant_cfg, 1e-3, disc), n)
    x1 = rng.normal(size=n) * 2e-3
    x2 = rng.normal(size=n) * 1e-2
    for _ in range(20):
        ub = batch.update(x1, x2)
        us = np.array([c.update(a, b) for c, a, b in zip(scalars, x1, x2, strict=True)])
        # both solvers stop within rounding of the root, by different tests (the batch runs
        # every run until all are done and does not polish: <= 2e-13 relative in u); z' =
        # T*[w]^(1/3) next to w = 0 amplifies that ~1e5-fold, so z is compared by what it
        # contributes to the input, k3*z: 9.6e-11 V worst measured, bound 1e-9 V
        np.testing.assert_allclose(ub, us, rtol=1e-10, atol=1e-15)
        k3 = controllers[name].gains.k3
        np.testing.assert_allclose(k3 * batch.z, [k3 * c.z for c in scalars], rtol=0, atol=1e-9)
        x1, x2 = advance(x1, x2, ub, 1e-3, P)
