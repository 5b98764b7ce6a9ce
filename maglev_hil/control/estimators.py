"""Velocity (and position) estimation from the noisy sampled position.

The rig measures only x1; the controllers need x2. The estimator is where the finite-time
controller's accuracy is won or lost (docs/paper/errata.md), so two are offered:

* ``dirty``: a filtered (dirty) derivative, x2 = s/(tau*s + 1) * y, discretized by backward
  Euler. Model-free, lags by about tau, passes the measured position through unfiltered.
* ``kalman``: a steady-state Kalman filter on the plant model with the applied input, plus an
  acceleration-bias state that absorbs model error (an unknown theta, as in (1)). The gain is
  computed once at construction, so each sample costs a handful of float operations.
  Optionally the bias is a ramp (a bias-rate state) and/or carries a resonator at a known
  frequency (`KalmanEstimator`: bias_rate_std, periodic_hz).

Both implement `update(y, u_prev, steps=1) -> (x1_hat, x2_hat)`: the new measurement, the
input that was held since the previous estimate, and the number of periods since then (more
than one after a skipped cycle or a missing or refused frame: the plant ran on meanwhile);
both run on plain floats with no allocation per sample.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from maglev_hil.control.ppi import Predictor
from maglev_hil.plant import PlantParams, input_gain_at


class Estimator(Protocol):
    def reset(self, y_m: float) -> None: ...

    def update(self, y_m: float, u_prev: float, steps: int = 1) -> tuple[float, float]: ...

    def step(self, y_m, u_prev, steps: int = 1): ...


class DirtyDerivative:
    """x2_hat = filtered derivative of y with time constant tau_s; x1_hat = y."""

    def __init__(self, period_s: float, tau_s: float) -> None:
        if not period_s > 0.0 or not tau_s >= 0.0:
            raise ValueError("period_s must be > 0 and tau_s >= 0")
        self.period_s = period_s
        self.tau_s = tau_s
        self._c = tau_s / (tau_s + period_s)
        self._k = 1.0 / (tau_s + period_s)
        self.y_prev = math.nan
        self.x2 = 0.0

    def reset(self, y_m: float) -> None:
        self.y_prev = y_m
        self.x2 = 0.0 * y_m

    def update(self, y_m: float, u_prev: float, steps: int = 1) -> tuple[float, float]:
        y_prev = self.y_prev
        if y_prev != y_prev:  # first sample: no difference yet
            self.reset(y_m)
            return y_m, 0.0
        if steps == 1:  # the per-cycle case, inlined: step()'s arithmetic exactly
            self.x2 = x2 = self._c * self.x2 + self._k * (y_m - y_prev)
            self.y_prev = y_m
            return y_m, x2
        return self.step(y_m, u_prev, steps)

    def step(self, y_m, u_prev, steps: int = 1):
        """One sample after the first; arithmetic only, so it runs on arrays of runs too.

        `steps` periods since the previous sample: the difference is taken over steps*T
        (backward Euler over that interval)."""
        if steps == 1:
            self.x2 = self._c * self.x2 + self._k * (y_m - self.y_prev)
        else:
            h = steps * self.period_s
            self.x2 = (self.tau_s * self.x2 + (y_m - self.y_prev)) / (self.tau_s + h)
        self.y_prev = y_m
        return y_m, self.x2


#: Riccati iterations before the closed-form solve takes over (the shipped configs converge
#: in 130-280; a tiny process noise, e.g. bias_std 1e-9, would take 10^5 and more).
MAX_RICCATI_ITERATIONS = 500


def steady_state_gain(a: np.ndarray, h: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """The steady-state Kalman gain: the Riccati recursion iterated to convergence (what the
    shipped configs' figures come from), bounded by MAX_RICCATI_ITERATIONS, after which
    scipy's solver of the discrete algebraic Riccati equation gives it at once. ValueError
    (one line) when there is no finite gain: a NaN or an overflow is never handed on."""
    p = np.eye(a.shape[0]) * 1e-6
    k = np.zeros(a.shape[0])
    with np.errstate(all="ignore"):  # an overflow shows as a non-finite gain, refused below
        for _ in range(MAX_RICCATI_ITERATIONS):
            pm = a @ p @ a.T + q
            s = float(h @ pm @ h) + r
            k_new = pm @ h / s
            if not np.all(np.isfinite(k_new)):
                break
            if np.all(np.abs(k_new - k) <= 1e-12 * np.abs(k)):  # np.allclose(rtol=1e-12, atol=0)
                return k_new
            p, k = pm - np.outer(k_new, h @ pm), k_new
    return _dare_gain(a, h, q, r)


def _dare_gain(a: np.ndarray, h: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """The steady-state gain from the a-priori covariance that solves the filter's DARE."""
    from scipy.linalg import solve_discrete_are  # only for the slow cases: 0.3 s to import

    try:
        with np.errstate(all="ignore"):
            pm = solve_discrete_are(a.T, h[:, None], q, np.array([[r]]))
            k = pm @ h / (float(h @ pm @ h) + r)
    except (np.linalg.LinAlgError, ValueError):
        k = np.full(a.shape[0], np.nan)
    if not np.all(np.isfinite(k)):
        raise ValueError("the Kalman filter has no finite steady-state gain for these noise "
                         "levels (estimator accel_std / bias_std against the sensor noise)")
    return np.asarray(k)


class KalmanEstimator:
    """Steady-state Kalman filter on (x1, x2, d), d an acceleration bias, with the model input.

    Prediction over one period uses the same exact discretization of the linear part as the
    implicit controller, with the input gain l(x1) at the current estimate:
        x2' = -mu*x2 - g0 + l(x1)*u + d,   d' = 0 (a random walk in the filter).
    sigma_m: the sensor's noise standard deviation; accel_std / bias_std: the process noise
    densities (m/s^2 per sqrt-sample and per sample) that set the bandwidth.

    delay_samples (0 or 1): the sensor's delay as the model knows it. With 1, the reading at
    sample k is x1 at k-1: the filter estimates the state at k-1 (its prediction with the
    input held then) and hands out the one-period prediction to k with the input held since,
    so the controller acts on the present state, not the sensor's.

    `d` is the acceleration bias (m/s^2): what the model's acceleration lacks. A controller
    built with feed_bias reads it at every update (`PPIController.bias_source`).

    Disturbances that are not constant (docs/control-study.md): with bias_rate_std > 0 the
    bias is an integrated random walk (a bias-rate state rd, d' = rd, rd' = w: the "ramp"
    model), which tracks a force growing at a constant rate without a lag, so the offset a
    ramp leaves with the constant model goes; with periodic_hz > 0 a resonator (c, s) at
    that frequency adds a periodic acceleration c, which tracks a force at that known
    frequency without a lag. In these extended models d = db + c (db the random-walk part).
    """

    def __init__(
        self,
        period_s: float,
        plant: PlantParams,
        sigma_m: float,
        accel_std: float = 0.05,
        bias_std: float = 0.01,
        delay_samples: int = 0,
        bias_rate_std: float = 0.0,
        periodic_hz: float = 0.0,
        periodic_std: float = 1e-3,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError("period_s must be positive")
        if delay_samples not in (0, 1):
            raise ValueError(f"delay_samples must be 0 or 1, got {delay_samples}")
        if not bias_rate_std >= 0.0:
            raise ValueError(f"bias_rate_std must be >= 0, got {bias_rate_std}")
        if not (periodic_hz >= 0.0 and periodic_hz * period_s < 0.5 and periodic_std > 0.0):
            raise ValueError(f"periodic_hz must be in [0, the Nyquist frequency) and "
                             f"periodic_std > 0, got {periodic_hz}, {periodic_std}")
        self.delay = delay_samples
        self._u_old = 0.0  # with a delay: the input held over the period before the reading
        self.plant = plant
        self._pr = pr = Predictor.for_period(period_s, plant.mu)
        self._coef = (pr.phi, pr.psi, pr.decay, plant.g0_mps2)  # one load in the hot path
        #: the bias model: "constant" (d a random walk) or "ramp" (d an integrated random
        #: walk: its rate rd is a state too, so a force that grows at a constant rate is
        #: tracked without a lag; `bias_rate_std` > 0)
        self.bias_model = "ramp" if bias_rate_std > 0.0 else "constant"
        self.bias_rate_std = bias_rate_std
        #: a resonator at periodic_hz (0: none): two more states (c, s), an undamped
        #: oscillator whose c is a periodic acceleration at that frequency (process noise
        #: periodic_std per sample): a force at a known frequency is tracked without a lag
        self.periodic_hz = periodic_hz
        self._extended = bias_rate_std > 0.0 or periodic_hz > 0.0
        self._half_t = 0.5 * period_s
        self._t = period_s
        r = max(sigma_m, 1e-9) ** 2
        if not self._extended:
            a = np.array([[1.0, pr.phi, pr.psi], [0.0, pr.decay, pr.phi], [0.0, 0.0, 1.0]])
            g = np.array([pr.psi, pr.phi, 0.0])
            q = np.outer(g, g) * accel_std**2 + np.diag([0.0, 0.0, bias_std**2])
            k = steady_state_gain(a, np.array([1.0, 0.0, 0.0]), q, r)
            #: (k1, k2, k3), and one more per state of the extended models (rd; c, s):
            #: floats, or per-run arrays in a vectorised family (`sim.simulate_family`)
            self.gain: tuple[Any, ...] = (float(k[0]), float(k[1]), float(k[2]))
        else:
            a, q = self._extended_model(pr, period_s, accel_std, bias_std, bias_rate_std,
                                        periodic_hz, periodic_std)
            h = np.zeros(a.shape[0])
            h[0] = 1.0
            k = steady_state_gain(a, h, q, r)
            self.gain = tuple(float(v) for v in k)
        self.x1 = math.nan
        self.x2 = 0.0
        self.d = 0.0
        #: the extended models' states: the random-walk bias db, its rate rd (m/s^3), the
        #: resonator (c, s); there d = db + c is the whole acceleration bias (what a
        #: controller with feed_bias reads)
        self.db = self.rd = self.c = self.s = 0.0

    def _extended_model(self, pr, period_s, accel_std, bias_std, rate_std, hz, p_std):  # noqa: ANN001
        """(A, Q) of the extended filter, states x1, x2, db[, rd][, c, s]: the bias over a
        period held at db + rd*T/2 + c (c at the period's start), the resonator rotated by
        2 pi hz T."""
        n = 3 + (rate_std > 0.0) + 2 * (hz > 0.0)
        a = np.eye(n)
        a[0, 1], a[1, 1] = pr.phi, pr.decay
        a[0, 2], a[1, 2] = pr.psi, pr.phi
        q = np.zeros((n, n))
        g = np.zeros(n)
        g[0], g[1] = pr.psi, pr.phi
        q += np.outer(g, g) * accel_std**2
        q[2, 2] = bias_std**2
        j = 3
        if rate_std > 0.0:
            a[0, j], a[1, j], a[2, j] = pr.psi * self._half_t, pr.phi * self._half_t, period_s
            q[j, j] = rate_std**2
            j += 1
        if hz > 0.0:
            cw, sw = math.cos(2 * math.pi * hz * period_s), math.sin(2 * math.pi * hz * period_s)
            self._rot = (cw, sw)
            a[0, j], a[1, j] = pr.psi, pr.phi
            a[j:j + 2, j:j + 2] = [[cw, -sw], [sw, cw]]
            q[j, j] = q[j + 1, j + 1] = p_std**2
        return a, q

    def reset(self, y_m: float) -> None:
        self.x1, self.x2, self.d = y_m, 0.0 * y_m, 0.0 * y_m
        self.db = self.rd = self.c = self.s = 0.0 * y_m
        self._u_old = 0.0 * y_m

    def update(self, y_m: float, u_prev: float, steps: int = 1) -> tuple[float, float]:
        if self.x1 != self.x1:
            self.reset(y_m)
            # the disc starts at rest on the rig; the hold of the first period is not known
            return y_m, 0.0
        return self.step(y_m, u_prev, steps)

    def step(self, y_m, u_prev, steps: int = 1):
        """One sample after the first; arithmetic only, so it runs on arrays of runs too.

        `steps` periods since the previous sample: the prediction is repeated that many times
        (u_prev held throughout, l(x1) at each predicted position), then one correction."""
        if self._extended:
            return self._step_extended(y_m, u_prev, steps)
        phi, psi, decay, g0 = self._coef
        p = self.plant
        x1, x2 = self.x1, self.x2
        if self.delay:  # the filter runs one period behind: the input held then comes first
            u_first, self._u_old = self._u_old, u_prev
        else:
            u_first = u_prev
        if steps != 1:
            for i in range(steps - 1):
                acc = input_gain_at(x1, p) * (u_first if i == 0 else u_prev) - g0 + self.d
                x1, x2 = x1 + phi * x2 + psi * acc, decay * x2 + phi * acc
            u_first = u_prev
        acc = input_gain_at(x1, p) * u_first - g0 + self.d
        x1, x2 = x1 + phi * x2 + psi * acc, decay * x2 + phi * acc
        innov = y_m - x1
        k1, k2, k3 = self.gain
        self.x1 = x1 = x1 + k1 * innov
        self.x2 = x2 = x2 + k2 * innov
        self.d += k3 * innov
        if self.delay:  # the present state: one period on from the reading's
            acc = input_gain_at(x1, p) * u_prev - g0 + self.d
            return x1 + phi * x2 + psi * acc, decay * x2 + phi * acc
        return x1, x2

    def _step_extended(self, y_m, u_prev, steps: int = 1):
        """`step` with the extended models: the bias db + rd*T/2 + c held over each period,
        db advanced by rd*T, the resonator rotated; one correction of every state."""
        phi, psi, decay, g0 = self._coef
        p, h, t = self.plant, self._half_t, self._t
        ramp, res = self.bias_model == "ramp", self.periodic_hz > 0.0
        x1, x2, db, rd, c, sn = self.x1, self.x2, self.db, self.rd, self.c, self.s
        if res:
            cw, sw = self._rot
        if self.delay:
            u_first, self._u_old = self._u_old, u_prev
        else:
            u_first = u_prev
        for i in range(steps):
            acc = input_gain_at(x1, p) * (u_first if i == 0 else u_prev) - g0 + db + h * rd + c
            x1, x2, db = x1 + phi * x2 + psi * acc, decay * x2 + phi * acc, db + t * rd
            if res:
                c, sn = cw * c - sw * sn, sw * c + cw * sn
        innov = y_m - x1
        k = self.gain
        self.x1 = x1 = x1 + k[0] * innov
        self.x2 = x2 = x2 + k[1] * innov
        self.db = db = db + k[2] * innov
        j = 3
        if ramp:
            self.rd = rd = rd + k[3] * innov
            j = 4
        if res:
            self.c = c = c + k[j] * innov
            self.s = sn + k[j + 1] * innov
        self.d = d = db + c
        if self.delay:
            acc = input_gain_at(x1, p) * u_prev - g0 + d + h * rd
            return x1 + phi * x2 + psi * acc, decay * x2 + phi * acc
        return x1, x2


def make_estimator(
    kind: str, period_s: float, plant: PlantParams, sigma_m: float, **options: float
) -> Estimator:
    """An estimator by name: "dirty" (options tau_s) or "kalman" (accel_std, bias_std,
    delay_samples, bias_rate_std: > 0 for the ramp bias model, periodic_hz / periodic_std:
    a resonator)."""
    if kind == "dirty":
        return DirtyDerivative(period_s, options.get("tau_s", 0.003))
    if kind == "kalman":
        return KalmanEstimator(period_s, plant, sigma_m, **options)  # type: ignore[arg-type]
    raise ValueError(f"unknown estimator {kind!r} (expected 'dirty' or 'kalman')")
