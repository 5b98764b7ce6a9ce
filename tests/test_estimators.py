"""Velocity estimators: closed-form checks of the dirty derivative, the Kalman filter on the plant.

Figures quoted in comments were measured with the code under test (T = 1 ms, PlantParams
defaults) when these tests were written.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from maglev_hil.control.estimators import DirtyDerivative, KalmanEstimator, make_estimator
from maglev_hil.control.ppi import Predictor
from maglev_hil.plant import PlantParams, advance, hold_input, input_gain_at

P = PlantParams()
T = 1e-3
SIGMA = 4.32e-6  # NOTES.md reading (b)


# -- dirty derivative ----------------------------------------------------------------------
@pytest.mark.parametrize("tau", [0.003, 0.01])
@pytest.mark.parametrize("v", [0.02, -1.5])
def test_dirty_derivative_of_a_ramp(tau, v):
    d = DirtyDerivative(T, tau)
    c = tau / (tau + T)
    n10 = round(10 * tau / T)  # samples in 10 tau
    n = 4 * n10
    out = []
    for k in range(n + 1):
        x1h, x2h = d.update(v * k * T, 0.0)
        assert x1h == v * k * T  # the position passes through unfiltered
        out.append(x2h)
    out = np.array(out)
    assert out[0] == 0.0  # no difference on the first sample
    # backward Euler of s/(tau s + 1) from rest: x2_k = v (1 - c^k), exactly
    k = np.arange(n + 1)
    np.testing.assert_allclose(out, v * (1.0 - c**k), rtol=1e-9, atol=1e-15)
    # A first-order lag started at rest is still e^-10 ~ 4.5e-5 (relative) short of v
    # after 10 tau (c^30 = 1.8e-4 here for tau = 3 ms), so 1e-9 takes ~24 tau at T/tau = 1/3;
    # it must be monotone and reach 1e-9 within 40 tau.
    assert abs(out[n10] / v - 1.0) <= c**n10 * (1 + 1e-6)
    assert abs(out[n10] / v - 1.0) < 2e-4
    assert abs(out[-1] / v - 1.0) < 1e-9
    assert np.all(np.diff(np.abs(out[: n10 + 1])) > 0)  # later steps are rounding-sized


def test_dirty_derivative_with_zero_tau_is_the_backward_difference():
    d = DirtyDerivative(T, 0.0)
    rng = np.random.default_rng(0)
    y = rng.standard_normal(50) * 1e-3
    d.update(y[0], 0.0)
    for k in range(1, y.size):
        _, v = d.update(y[k], 0.0)
        assert v == pytest.approx((y[k] - y[k - 1]) / T, rel=1e-12)


@pytest.mark.parametrize("w_tau", [0.3, 1.0, 3.0])
def test_dirty_derivative_of_a_sine_lags_as_a_first_order_filter(w_tau):
    # at a fine sampling period the backward-Euler filter is the continuous s/(tau s + 1):
    # amplitude ratio 1/sqrt(1 + (w tau)^2), phase lag atan(w tau). Measured at T = 1e-5 s:
    # ratio within 0.15 %, lag within 0.16 %; at T = 1e-4 s the ratio is 0.8 % off at w tau = 1.
    tau, period = 3e-3, 1e-5
    w = w_tau / tau
    d = DirtyDerivative(period, tau)
    n = round((10 * tau + 6 * 2 * math.pi / w) / period)
    t = np.arange(n) * period
    y = np.sin(w * t)
    v = np.array([d.update(yk, 0.0)[1] for yk in y])
    keep = t >= 10 * tau  # past the start transient (e^-10)
    basis = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep])])
    (s, c), *_ = np.linalg.lstsq(basis, v[keep], rcond=None)
    ratio = math.hypot(s, c) / w  # the derivative's amplitude is w
    lag = math.atan2(s, c)  # v ~ w*r*cos(w t - lag)
    assert ratio == pytest.approx(1.0 / math.sqrt(1.0 + w_tau**2), rel=0.01)
    assert lag == pytest.approx(math.atan(w_tau), rel=0.01)


@pytest.mark.parametrize("period, tau", [(0.0, 0.003), (-1e-3, 0.003), (1e-3, -0.001)])
def test_dirty_derivative_rejects_bad_parameters(period, tau):
    with pytest.raises(ValueError):
        DirtyDerivative(period, tau)


# -- Kalman estimator on the plant ------------------------------------------------------------
def open_loop(du: float, n: int, plant_step=None):
    """n samples of the plant from rest at x1 = 0 under the hold input plus du (held)."""
    u = hold_input(P) + du
    x1, x2 = 0.0, 0.0
    xs = np.empty((n, 2))
    for k in range(n):
        xs[k] = x1, x2
        x1, x2 = (plant_step or (lambda a, b: advance(a, b, u, T, P)))(x1, x2)
    return u, xs


def run_kalman(est: KalmanEstimator, y: np.ndarray, u: float) -> np.ndarray:
    """Feed the measurements; the input u was held from the first sample on."""
    out = np.empty((y.size, 2))
    for k in range(y.size):
        out[k] = est.update(float(y[k]), u if k else 0.0)
    return out


def test_kalman_tracks_velocity_of_the_real_plant():
    # du = 2e-5 V (0.16 % of the hold input): |x2| peaks at 3.9e-4 m/s. The filter's predictor
    # holds l(x1) over each period, so against the RK4 plant its velocity error is about
    # 1.1e-3 * max|x2|: measured 4.3e-7 m/s after 0.5 s here (2.1e-5 m/s for du = 1e-3 V,
    # where |x2| peaks at 1.9e-2 m/s; see the relative test below).
    u, xs = open_loop(2e-5, 1001)
    est = run_kalman(KalmanEstimator(T, P, SIGMA), xs[:, 0], u)
    err = np.abs(est[500:, 1] - xs[500:, 1])
    assert np.abs(xs[:, 1]).max() > 1e-4  # it does move
    assert err.max() < 1e-6
    assert np.abs(est[500:, 0] - xs[500:, 0]).max() < 5e-9  # measured 1.5e-9 m


def test_kalman_velocity_error_is_small_relative_to_the_motion():
    # du = 1e-3 V: measured max error after 0.5 s 2.1e-5 m/s = 1.13e-3 * max|x2| (1.87e-2 m/s)
    u, xs = open_loop(1e-3, 1001)
    est = run_kalman(KalmanEstimator(T, P, SIGMA), xs[:, 0], u)
    err = np.abs(est[500:, 1] - xs[500:, 1])
    assert err.max() < 2e-3 * np.abs(xs[:, 1]).max()


def test_kalman_is_exact_on_its_own_model():
    # a plant that is exactly the filter's prediction model (l(x1_k) held over the period):
    # from the true initial state, the noise-free error is zero to rounding (measured 0.0)
    pr = Predictor.for_period(T, P.mu)
    u_held = hold_input(P) + 1e-3

    def model_step(x1, x2, u=u_held):
        acc = input_gain_at(x1, P) * u - P.g0_mps2
        return x1 + pr.phi * x2 + pr.psi * acc, pr.decay * x2 + pr.phi * acc

    u, xs = open_loop(1e-3, 600, model_step)
    est = run_kalman(KalmanEstimator(T, P, SIGMA), xs[:, 0], u)
    assert np.abs(est[:, 1] - xs[:, 1]).max() < 1e-12
    assert np.abs(est[:, 0] - xs[:, 0]).max() < 1e-15


def test_kalman_filters_noise():
    # sigma = 4.32e-6 m, du = 1e-3 V, 3 s, errors over 0.5..3 s. Measured over seeds 0..4:
    # position error std 1.84e-6..1.98e-6 m (< sigma: it filters), velocity error std
    # 2.34e-4..2.55e-4 m/s (max |error| 7.9e-4..9.8e-4 m/s). Bounds: 0.6 sigma and 4e-4 m/s.
    u, xs = open_loop(1e-3, 3001)
    rng = np.random.default_rng(1)
    y = xs[:, 0] + SIGMA * rng.standard_normal(xs.shape[0])
    est = run_kalman(KalmanEstimator(T, P, SIGMA), y, u)
    e1 = est[500:, 0] - xs[500:, 0]
    e2 = est[500:, 1] - xs[500:, 1]
    raw = y[500:] - xs[500:, 0]
    assert e1.std() < 0.6 * SIGMA
    assert e1.std() < 0.6 * raw.std()
    assert abs(e1.mean()) < 0.3 * SIGMA  # no bias
    assert e2.std() < 4e-4
    assert np.abs(e2).max() < 2e-3


def test_kalman_gain_is_a_converged_steady_state():
    est = KalmanEstimator(T, P, SIGMA)
    k1, k2, k3 = est.gain
    assert 0.0 < k1 < 1.0 and k2 > 0.0 and k3 > 0.0
    # a larger sensor noise makes a slower (lower-gain) filter
    assert KalmanEstimator(T, P, 1.87e-5).gain[0] < k1


@pytest.mark.parametrize("kind", ["kalman", "dirty"])
def test_step_on_arrays_matches_scalar_updates(kind):
    seeds = [0, 1, 2, 3]
    u, xs = open_loop(1e-3, 300)
    rng = np.random.default_rng(7)
    y = xs[:, [0]] + SIGMA * rng.standard_normal((xs.shape[0], len(seeds)))
    # inputs differ per run too, to check the input enters element-wise
    us = u + 1e-4 * np.arange(len(seeds))

    def new():
        return make_estimator(kind, T, P, SIGMA)

    batch = new()
    batch.reset(y[0].copy())
    b1, b2 = [np.asarray(y[0])], [np.zeros(len(seeds))]
    for k in range(1, y.shape[0]):
        a, b = batch.step(y[k], us)
        b1.append(np.array(a, copy=True))
        b2.append(np.array(b, copy=True))
    b1, b2 = np.array(b1), np.array(b2)
    assert b2.shape == (y.shape[0], len(seeds))
    for i in range(len(seeds)):
        est = new()
        s = np.array([est.update(float(y[k, i]), float(us[i]) if k else 0.0)
                      for k in range(y.shape[0])])
        np.testing.assert_allclose(b1[:, i], s[:, 0], rtol=1e-13, atol=1e-18)
        np.testing.assert_allclose(b2[:, i], s[:, 1], rtol=1e-12, atol=1e-15)
    # the runs really differ (otherwise the comparison above would be weak)
    assert np.ptp(b2[-1]) > 0.0


# -- make_estimator ----------------------------------------------------------------------------
def test_make_estimator_kinds_and_options():
    d = make_estimator("dirty", T, P, SIGMA, tau_s=0.005)
    assert isinstance(d, DirtyDerivative) and d.tau_s == 0.005 and d.period_s == T
    k = make_estimator("kalman", T, P, SIGMA, accel_std=0.1, bias_std=0.02)
    assert isinstance(k, KalmanEstimator)
    # the options reach the filter: more process noise, a faster filter
    assert k.gain[0] > make_estimator("kalman", T, P, SIGMA).gain[0]


@pytest.mark.parametrize("kind", ["luenberger", "Kalman", ""])
def test_make_estimator_rejects_unknown_kind(kind):
    with pytest.raises(ValueError) as exc:
        make_estimator(kind, T, P, SIGMA)
    assert repr(kind) in str(exc.value)


def test_kalman_rejects_a_bad_period():
    with pytest.raises(ValueError):
        KalmanEstimator(0.0, P, SIGMA)
