"""Traditional P-PI (2) and the generalized finite-time P-PI (3), discretized at a period T.

The law, for 2/3 < alpha <= 1 (alpha = 1 is the traditional P-PI (2), alpha = 3/4 is (7)):

    u0 = x2 + k1 * [x1]^alpha
    u  = -k2 * [u0]^((2 alpha - 1)/alpha) - k3 * z,     z' = [u0]^((3 alpha - 2)/alpha)

with [s]^p := |s|^p sgn(s) and sgn(0) = 0 as in (4).

Two discretizations:

* ``explicit``: forward Euler, the law evaluated at the sampled state, as a plain Simulink
  model would run it. With the paper's gains it diverges at 1 ms: the velocity loop gain
  T*l*k2 is about 14.5 for (14).
* ``implicit``: the law is made to hold at the model-predicted next state, solved each sample
  by `maglev_hil.control.implicit.ImplicitSolver`: the consistent implicit discretization,
  which keeps finite-time convergence under sampling.

Output saturation to [u_min, u_max] with one of two anti-windups (`anti_windup`):

* ``applied`` (the default): the integrator integrates the law at the input actually applied
  (the clamped output, or the input the rig reports it applied: `PPIController.tell_applied`),
  always; once a clamp has lasted `SUSTAINED_S` (20 ms), the integral term alone is held
  within it (from above: -k3*z <= u_applied; from below: -k3*z >= u_applied). Under a clamp
  that noise touches now and then, the integrator's equilibrium is still the set point (zero
  mean of the law at the applied input); under a sustained one, z cannot wind past the
  clamp. Without saturation it computes what ``conditional`` does, bit for bit.
* ``conditional``: conditional integration (the behaviour before issue 15): the integrator is
  frozen while the output is saturated and integrating would push it further into saturation.
  Frozen samples are left out of the integrator's mean, so a bound that noise touches leaves
  an offset (docs/control-study.md, "Disturbances that are not constant").

`PPIController` is the controller of the real-time loop, on plain floats; `BatchPPI` runs the
same law over many independent runs at once on numpy arrays, for the offline simulator. Both
call one implementation of the sample (`PPIController.step`), which takes the number kind.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from maglev_hil.config import Gains
from maglev_hil.control.implicit import ARRAYS, FLOATS, ImplicitSolver, Kind, Predictor, spow
from maglev_hil.plant import PlantParams, hold_input

__all__ = ["BatchPPI", "Discretization", "GainArrays", "PPIController", "Predictor", "law", "spow",
           "spow_array"]

Discretization = Literal["explicit", "implicit"]
AntiWindup = Literal["applied", "conditional"]

#: anti_windup "applied": a clamp that lasts this long is sustained (the integral term is then
#: held within it); shorter ones, what noise does at a bound near the hold input, are not
SUSTAINED_S = 0.02


def spow_array(s: np.ndarray, p: float) -> np.ndarray:
    """|s|^p sgn(s) elementwise; np.sign gives sgn(0) = 0."""
    return np.abs(s) ** p * np.sign(s)


def law(x1: float, x2: float, z: float, g: Gains) -> tuple[float, float, float]:
    """The continuous law (3) at a state: returns (u0, u, z')."""
    ea, e1, e2 = g.exponents
    u0 = x2 + g.k1 * spow(x1, ea)
    return u0, -g.k2 * spow(u0, e1) - g.k3 * z, spow(u0, e2)


class PPIController:
    """Discrete P-PI / finite-time P-PI on plain floats, for the real-time loop.

    `update(x1, x2)` takes the (measured or estimated) state at a sample and returns the input
    to hold until the next one; NaN in gives NaN out and leaves the state alone. `z` is the
    integrator state; `saturated` tells whether the last output sits at a bound; `iterations`
    how many solver steps the implicit law took. With `bumpless`, the first sample's
    integrator is chosen so that its output is the plant's hold input.
    """

    def __init__(
        self,
        gains: Gains,
        period_s: float,
        plant: PlantParams,
        discretization: Discretization = "implicit",
        u_min: float | None = None,
        u_max: float | None = None,
        bumpless: bool = False,
        anti_windup: AntiWindup = "applied",
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        if discretization not in ("explicit", "implicit"):
            raise ValueError(f"unknown discretization {discretization!r}")
        if anti_windup not in ("applied", "conditional"):
            raise ValueError(f"unknown anti_windup {anti_windup!r}")
        self.anti_windup = anti_windup
        self._conditional = anti_windup == "conditional"
        #: anti_windup "applied": how many consecutive clamped samples make a clamp sustained
        self.sustained = max(1, round(SUSTAINED_S / period_s))
        self.gains = gains
        self.period_s = period_s
        self.plant = plant
        self.discretization = discretization
        self.u_min = plant.u_min if u_min is None else u_min
        self.u_max = plant.u_max if u_max is None else u_max
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max)) or not (
            self.u_min < self.u_max
        ):
            raise ValueError(f"input bounds must be finite with u_min < u_max, got "
                             f"[{self.u_min}, {self.u_max}]")
        self.bumpless = bumpless
        #: where the implicit law's prediction takes the acceleration bias from: an object
        #: with a `d` attribute (the Kalman estimator, `control.build_controller` with
        #: feed_bias), read at every update; None: the plain model
        self.bias_source: object | None = None
        self.solver = ImplicitSolver(gains, period_s, plant, self.u_min, self.u_max)
        self._implicit = discretization == "implicit"
        self._law = (*gains.exponents, gains.k1, gains.k2, gains.k3, period_s)
        self._hold = hold_input(plant)
        self.reset()
        self.iterations = 0

    def reset(self) -> None:
        """Forget the integrator; the next update starts a new run."""
        self.z = 0.0
        self.u = 0.0
        self.saturated = False
        self._started = False
        #: the last sample's integration, for `tell_applied`: (x1, x2, z before, bias, run)
        self._last: tuple | None = None
        self._run = 0

    def tell_applied(self, u_applied: float) -> None:
        """The input the rig actually applied over the last period (its own driver clamp,
        a slew limit): with anti_windup "applied", the last integration step is redone at
        that input (back-calculation); no effect when it equals the output or is NaN."""
        last = self._last
        u = self.u
        if last is None or self._conditional or u_applied != u_applied or u != u or u_applied == u:
            return
        x1, x2, z, bias, run = last
        self.z, self._run = self.integrate(FLOATS, x1, x2, z, bias, u_applied, self.u, run)

    def update(self, x1: float, x2: float) -> float:
        """The input for this sample from the state (x1 [m], x2 [m/s]); updates the integrator."""
        if x1 != x1 or x2 != x2:  # NaN in: NaN out, for the safety supervisor to catch
            self.u = math.nan
            return self.u
        src = self.bias_source
        bias = None if src is None else src.d  # type: ignore[attr-defined]
        if not self._started:
            self._started = True
            self.z = self.initial_z(FLOATS, x1, x2, self.z, bias)
            self.u = self._hold
        self._last = (x1, x2, self.z, bias, self._run)
        self.u, z, self.saturated, self.iterations = self.step(FLOATS, x1, x2, self.z, self.u,
                                                               bias)
        if self._conditional:
            self.z = z
        else:
            u = self.u
            self.z, self._run = self.guard(FLOATS, z, u, u >= self.u_max, u <= self.u_min,
                                           self._run)
        return self.u

    def initial_z(self, kind: Kind, x1, x2, z, bias=None):
        """The integrator at a run's first sample: with `bumpless`, the z whose output there is
        the hold input (for the implicit law: whose root is the hold input); otherwise z."""
        if not self.bumpless:
            return z
        ea, e1, e2, k1, k2, k3, t = self._law
        copysign, us = kind.copysign, self._hold
        if self._implicit:
            a1, b1, a2, b2 = self.solver.coefficients(x1, x2, bias)
            x1n = a1 + b1 * us
            w = a2 + b2 * us + k1 * copysign(abs(x1n) ** ea, x1n)
            return -(us + k2 * copysign(abs(w) ** e1, w)) / k3 - t * copysign(abs(w) ** e2, w)
        u0 = x2 + k1 * copysign(abs(x1) ** ea, x1)
        return -(us + k2 * copysign(abs(u0) ** e1, u0)) / k3

    def step(self, kind: Kind, x1, x2, z, guess, bias=None):
        """One sample of the law on floats or arrays: (u, z after it, saturated, solver steps).

        Stateless: z is the integrator before the sample and guess the previous input (the
        implicit solver's start); bias the acceleration bias for the implicit prediction
        (None: the plain model; the explicit law does not predict).
        """
        ea, e1, e2, k1, k2, k3, t = self._law
        copysign = kind.copysign
        lo, hi = self.u_min, self.u_max
        if self._implicit:
            sv = self.solver
            a1, b1, a2, b2 = sv.coefficients(x1, x2, bias)
            u, steps = sv.solve(kind, a1, b1, a2, b2, z, guess)
            raw = u
            dz = self._dz_predicted(kind, a1, b1, a2, b2, u)
        else:
            steps = 0
            u0 = x2 + k1 * copysign(abs(x1) ** ea, x1)
            raw = -k2 * copysign(abs(u0) ** e1, u0) - k3 * z
            dz = t * copysign(abs(u0) ** e2, u0)
            u = kind.clip(raw, lo, hi)
        saturated = (u != raw) | (u == lo) | (u == hi)
        if self._conditional:
            # Conditional integration: freeze z where integrating pushes deeper into
            # saturation (a growing z lowers u).
            freeze = saturated & (((u >= hi) & (dz < 0.0)) | ((u <= lo) & (dz > 0.0)))
            return u, kind.where(freeze, z, z + dz), saturated, steps
        return u, z + dz, saturated, steps

    def _dz_predicted(self, kind: Kind, a1, b1, a2, b2, u):
        """The implicit law's integrator increment over a period under input u, from the
        one-period prediction x1' = a1 + b1 u, x2' = a2 + b2 u (the solver's coefficients)."""
        ea, e1, e2, k1, k2, k3, t = self._law
        if self.solver.linear:
            return t * (a2 + b2 * u + k1 * (a1 + b1 * u))
        copysign = kind.copysign
        x1n = a1 + b1 * u
        w = a2 + b2 * u + k1 * copysign(abs(x1n) ** ea, x1n)
        return t * copysign(abs(w) ** e2, w)

    def guard(self, kind: Kind, zn, ua, above, below, run):
        """Anti-windup "applied" after a sample: (z, run). `run` counts the consecutive
        samples clamped from above (> 0) or below (< 0); once a clamp has lasted
        `sustained` samples, the integral term -k3*z alone is held within the applied input
        ua (a growing z lowers u). A clamp that noise touches for a few samples at a time is
        left alone: the integrator must integrate those samples too, or its mean, and the
        disc's, moves off the set point."""
        run = kind.where(above, kind.maximum(run, 0) + 1,
                         kind.where(below, kind.minimum(run, 0) - 1, 0 * run))
        n = self.sustained
        hold_a, hold_b = run >= n, run <= -n
        if not kind.any(hold_a | hold_b):
            return zn, run
        lim = -ua / self._law[5]
        return kind.where(hold_a, kind.maximum(zn, lim),
                          kind.where(hold_b, kind.minimum(zn, lim), zn)), run

    def integrate(self, kind: Kind, x1, x2, z, bias, ua, u_out, run):
        """The integrator after a sample at state (x1, x2) with integrator z and clamp run
        `run` before it, whose output u_out was applied as ua (anti_windup "applied"; floats
        or arrays): (z, run), the law's z' at the prediction under ua, `guard`ed where ua was
        clamped (by the rig: ua != u_out; or at the controller's own bounds)."""
        if self._implicit:
            a1, b1, a2, b2 = self.solver.coefficients(x1, x2, bias)
            dz = self._dz_predicted(kind, a1, b1, a2, b2, ua)
        else:
            ea, e1, e2, k1, k2, k3, t = self._law
            copysign = kind.copysign
            u0 = x2 + k1 * copysign(abs(x1) ** ea, x1)
            dz = t * copysign(abs(u0) ** e2, u0)
        above = (ua < u_out) | (ua >= self.u_max)
        below = (ua > u_out) | (ua <= self.u_min)
        return self.guard(kind, z + dz, ua, above, below, run)


class GainArrays:
    """Gains of (3) with k1, k2, k3 as arrays of per-run values (one alpha for all): what
    `PPIController` accepts in place of `config.Gains` when it is only ever stepped through
    `BatchPPI` (a tuner's population, evaluated in one batch)."""

    def __init__(self, k1, k2, k3, alpha: float) -> None:
        self.k1, self.k2, self.k3 = (np.asarray(k, dtype=float) for k in (k1, k2, k3))
        if not 2.0 / 3.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (2/3, 1], got {alpha}")
        if not all(bool(np.all(k > 0.0)) for k in (self.k1, self.k2, self.k3)):
            raise ValueError("gains must be positive")
        self.alpha = alpha

    @property
    def exponents(self) -> tuple[float, float, float]:
        a = self.alpha
        return a, (2.0 * a - 1.0) / a, (3.0 * a - 2.0) / a


class BatchPPI:
    """`PPIController`'s law over N independent runs at once (numpy arrays of shape (N,)).

    `update(x1, x2)` is `PPIController.update` elementwise, through the same `step`, except
    that NaN states are not singled out and the implicit root is not polished (it stays
    within the solver's `resolution` of the scalar controller's, <= 2e-13 relative).
    """

    def __init__(self, ctrl: PPIController, n: int) -> None:
        self.c = ctrl
        self.n = n
        self.z = np.zeros(n)
        self.u = np.full(n, hold_input(ctrl.plant))
        self.saturated = np.zeros(n, dtype=bool)
        self._started = False
        self._last: tuple | None = None
        self._run = np.zeros(n, dtype=np.int64)

    def update(self, x1: np.ndarray, x2: np.ndarray, bias=None, applied=None) -> np.ndarray:
        """The inputs for this sample from the states (and the acceleration biases, if fed);
        updates the integrators. `applied`: the inputs the rigs really applied over the last
        period (`PPIController.tell_applied`, elementwise), or None."""
        c = self.c
        if not self._started:
            self._started = True
            self.z = c.initial_z(ARRAYS, x1, x2, self.z, bias)
        elif applied is not None and self._last is not None and not c._conditional:
            differs = applied != self.u
            if differs.any():
                lx1, lx2, lz, lb, lrun = self._last
                z, run = c.integrate(ARRAYS, lx1, lx2, lz, lb, applied, self.u, lrun)
                self.z = np.where(differs, z, self.z)
                self._run = np.where(differs, run, self._run)
        self._last = (x1, x2, self.z, bias, self._run)
        self.u, z, self.saturated, _ = c.step(ARRAYS, x1, x2, self.z, self.u, bias)
        if c._conditional:
            self.z = z
        else:
            u = self.u
            self.z, self._run = c.guard(ARRAYS, z, u, u >= c.u_max, u <= c.u_min, self._run)
        return self.u
