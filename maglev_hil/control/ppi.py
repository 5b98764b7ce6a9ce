"""Traditional P-PI (2) and the generalized finite-time P-PI (3), discretized at a period T.

The law, for 2/3 < alpha <= 1 (alpha = 1 is the traditional P-PI (2), alpha = 3/4 is (7)):

    u0 = x2 + k1 * [x1]^alpha
    u  = -k2 * [u0]^((2 alpha - 1)/alpha) - k3 * z,     z' = [u0]^((3 alpha - 2)/alpha)

with [s]^p := |s|^p sgn(s) and sgn(0) = 0 as in (4).

Two discretizations, because NOTES.md measured that the explicit one diverges at 1 ms with the
paper's gains (the velocity loop gain T*l*k2 is about 14.5 for (14)):

* ``explicit``: forward Euler, the law evaluated at the sampled state, as a plain Simulink
  model would run it.
* ``implicit``: the law is made to hold at the *model-predicted next state*. With the plant's
  known terms (-mu*x2, -g0 and the input gain l(x1_k)) and u held for one period, the next state
  is affine in u, x_{k+1} = A + B*u with B > 0, so the residual
  F(u) = u + k2*[w(u)]^e1 + k3*(z + T*[w(u)]^e2),  w(u) = u0(x_{k+1}(u)),
  is strictly increasing and has one root. It is found by Newton's method in variables where the
  law is smooth (see `PPIController._newton2`; 1-3 steps from a start at the input that zeroes
  the predicted u0), polished by Newton in u where recovering u cancels digits (~2 % of
  samples), to the rounding noise of F itself (within 64 ulps of a bracketed Newton-bisection
  on F, measured); that bracketed solver, which cannot fail (at most ``MAX_ITERATIONS`` steps),
  is the fallback. This is
  the consistent implicit discretization of Polyakov, Efimov & Brogliato (2019); it keeps
  finite-time convergence under sampling.

Output saturation to [u_min, u_max] with conditional-integration anti-windup: the integrator is
frozen while the output is saturated and integrating would push it further into saturation.

`PPIController` is the scalar controller of the real-time loop (plain floats, no allocation);
`BatchPPI` is the same law vectorised over many runs for the offline simulator. Tests check that
the two give the same sequence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from maglev_hil.config import Gains
from maglev_hil.plant import PlantParams, hold_input

Discretization = Literal["explicit", "implicit"]

#: Newton steps in (r, v) before the bracketed solver takes over (quadratic convergence
#: needs 3..6 from the previous sample's input).
NEWTON_ITERATIONS = 30
#: Newton steps for the starting point (the input that zeroes the predicted u0): a start
#: needs no more; 3 leave 1-3 steps for the solve (measured, with and without noise).
CUSP_ITERATIONS = 3

#: Polish u by Newton on F only where recovering it from r loses more than this many ulps.
POLISH_ABOVE_ULPS = 32

#: Upper bound on the bracketed solver's iterations: bisection alone halves a bracket of width
#: 1e3 V to an ulp of 1e-3 V in about 70 steps, so 100 always reaches machine precision.
MAX_ITERATIONS = 100


def spow(s: float, p: float) -> float:
    """|s|^p sgn(s) for a float, with sgn(0) = 0."""
    return math.copysign(abs(s) ** p, s) if s != 0.0 else 0.0


def spow_array(s: np.ndarray, p: float) -> np.ndarray:
    """|s|^p sgn(s) elementwise; np.sign gives sgn(0) = 0."""
    return np.abs(s) ** p * np.sign(s)


def law(x1: float, x2: float, z: float, g: Gains) -> tuple[float, float, float]:
    """The continuous law (3) at a state: returns (u0, u, z')."""
    ea, e1, e2 = g.exponents
    u0 = x2 + g.k1 * spow(x1, ea)
    return u0, -g.k2 * spow(u0, e1) - g.k3 * z, spow(u0, e2)


@dataclass(frozen=True)
class Predictor:
    """Coefficients of the one-period model prediction x_{k+1} = A + B*u (held input).

    The linear part x2' = -mu*x2 + c (c = l(x1_k)*u - g0 held) is discretized exactly; only
    the variation of l(x1) within the period is neglected.
    """

    phi: float  # (1 - e^{-mu T}) / mu
    psi: float  # (T - phi) / mu
    decay: float  # e^{-mu T}

    @classmethod
    def for_period(cls, period_s: float, mu: float) -> Predictor:
        if mu == 0.0:
            return cls(period_s, 0.5 * period_s * period_s, 1.0)
        decay = math.exp(-mu * period_s)
        phi = (1.0 - decay) / mu
        return cls(phi, (period_s - phi) / mu, decay)


def _linear_root(g: Gains, t: float, a1, b1, a2, b2, z):
    """The implicit law's root for alpha = 1, where w(u) = c0 + s*u and F is affine."""
    c0, s = a2 + g.k1 * a1, b2 + g.k1 * b1
    kk = g.k2 + g.k3 * t
    return -(kk * c0 + g.k3 * z) / (1.0 + kk * s)


def _u_resolution(a1: float, b1: float, u: float) -> float:
    """How finely u = ([r]^(1/alpha) - a1)/b1 can be recovered: a few ulps of u, plus the
    digits lost when the predicted position a1 + b1*u nearly cancels a1 (up to ~1e3 ulps)."""
    return 4.0 * math.ulp(u) + 8.0 * math.ulp(abs(a1) + abs(b1 * u)) / b1


class PPIController:
    """Discrete P-PI / finite-time P-PI on plain floats, for the real-time loop.

    `update(x1, x2)` takes the (measured or estimated) state at a sample and returns the input
    to hold until the next one. `z` is the integrator state; `saturated` tells whether the last
    output was clamped; `iterations` how many solver steps the implicit law took.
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
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        if discretization not in ("explicit", "implicit"):
            raise ValueError(f"unknown discretization {discretization!r}")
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
        self._pred = Predictor.for_period(period_s, plant.mu)
        self._exp = gains.exponents  # (cached: the real-time cycle reads them every sample)
        self._lin = gains.alpha == 1.0
        # the input gain l(x1) = 1/(m*a*d^4), d = gap0 + sign*x1, folded for the cycle
        self._inv_ma = 1.0 / (plant.m_kg * plant.a)
        self._gap0 = plant.gap0_m
        self._gap_sign = 1.0 if plant.gap_sign == "paper" else -1.0
        self.z = 0.0
        self.u = 0.0
        self.saturated = False
        self.iterations = 0
        self._started = False

    def reset(self) -> None:
        """Forget the integrator; the next update starts a new run."""
        self.z = 0.0
        self.u = 0.0
        self.saturated = False
        self._started = False

    # -- the implicit law ----------------------------------------------------------------
    def _coefficients(self, x1: float, x2: float) -> tuple[float, float, float, float]:
        """A1, B1, A2, B2 of the prediction x_{k+1} = A + B*u."""
        pr, g0 = self._pred, self.plant.g0_mps2
        d = self._gap0 + self._gap_sign * x1
        d *= d
        lk = self._inv_ma / (d * d)  # input_gain_at(x1), inlined
        return (
            x1 + pr.phi * x2 - g0 * pr.psi,
            lk * pr.psi,
            pr.decay * x2 - g0 * pr.phi,
            lk * pr.phi,
        )

    def _residual(self, u, a1, b1, a2, b2, z):
        """F(u) and F'(u) of the implicit law (F' is inf where a fractional power is at 0)."""
        g = self.gains
        ea, e1, e2 = self._exp
        t = self.period_s
        x1n = a1 + b1 * u
        w = a2 + b2 * u + g.k1 * spow(x1n, ea)
        f = u + g.k2 * spow(w, e1) + g.k3 * (z + t * spow(w, e2))
        aw, ax = abs(w), abs(x1n)
        if aw == 0.0 or (ax == 0.0 and ea < 1.0):
            return f, math.inf
        dw = b2 + g.k1 * ea * ax ** (ea - 1.0) * b1
        return f, 1.0 + (g.k2 * e1 * aw ** (e1 - 1.0) + g.k3 * t * e2 * aw ** (e2 - 1.0)) * dw

    def _solve(self, a1, b1, a2, b2, z, guess: float) -> float:
        """The root of the monotone residual, clamped to [u_min, u_max]."""
        if self._lin:  # the linear law: F is affine in u, solve it exactly
            self.iterations = 0
            u = _linear_root(self.gains, self.period_s, a1, b1, a2, b2, z)
            return min(max(u, self.u_min), self.u_max)
        u = self._newton2(a1, b1, a2, b2, z, guess)
        if u is None:
            return self._bracketed(a1, b1, a2, b2, z, guess)
        if _u_resolution(a1, b1, u) > POLISH_ABOVE_ULPS * math.ulp(u):
            u = self._polish(u, a1, b1, a2, b2, z)  # ~2 % of samples (measured)
        return min(max(u, self.u_min), self.u_max)

    def _polish(self, u: float, a1, b1, a2, b2, z) -> float:
        """A few Newton steps on F(u) itself, from the (r, v) solution.

        Recovering u = (y - a1)/b1 from r cancels digits when y ~ a1 (up to ~100 ulps); F in u
        is smooth there (the root is away from the cusps whenever that happens), so Newton
        in u restores the last digits. A step that does not reduce |F| is refused.
        """
        f, df = self._residual(u, a1, b1, a2, b2, z)
        for _ in range(4):
            if f == 0.0 or not math.isfinite(df):
                break
            un = u - f / df
            fn, dfn = self._residual(un, a1, b1, a2, b2, z)
            if abs(fn) >= abs(f):
                break
            done = abs(un - u) <= 2.0 * math.ulp(u)
            u, f, df = un, fn, dfn
            if done:
                break
        return u

    def _newton2(self, a1, b1, a2, b2, z, guess: float) -> float | None:
        """Newton's method on the implicit law in the smooth variables (r, v); None if it fails.

        In u, the residual has two cusps, [x1_{k+1}]^alpha and [w]^e2, where its slope is
        infinite; Newton on u then bounces across the root and falls back to bisection (about
        60 steps to machine precision). With r = [x1_{k+1}]^alpha and v = [w]^e2 as unknowns,
            G1 = a2 + beta*([r]^(1/alpha) - a1) + k1*r - [v]^(1/e2)      (w's definition)
            G2 = ([r]^(1/alpha) - a1)/b1 + k2*[v]^(e1/e2) + k3*(T*v + z) (the law, F = 0)
        every power is >= 1, so both are C^1, and the Jacobian's determinant is at least
        k1*k3*T > 0 everywhere.

        The start matters more than the method: near the set point the root sits next to the
        cusp w = 0, and sensor noise moves it across from one sample to the next, so the
        previous solution is a poor start (7 steps under noise). `_cusp_start` starts from
        the input that zeroes the predicted u0, where v is then found from the law alone:
        1-3 Newton steps remain (measured on the paper's gain sets, with and without noise).
        """
        g, t = self.gains, self.period_s
        ea, e1, e2 = self._exp
        p, q, s = 1.0 / ea, 1.0 / e2, e1 / e2
        beta = b2 / b1
        k1, k2, k3t = g.k1, g.k2, g.k3 * t
        r, v, u_old = self._cusp_start(a1, b1, a2, b2, z, guess)
        tol = _u_resolution(a1, b1, u_old)
        for i in range(1, NEWTON_ITERATIONS + 1):
            ar, av = abs(r), abs(v)
            ar_p1, av_q1, av_s1 = ar ** (p - 1.0), av ** (q - 1.0), av ** (s - 1.0)
            ym = ar_p1 * r - a1  # [r]^p - a1 = b1*u
            g1 = a2 + beta * ym + k1 * r - av_q1 * v
            g2 = ym / b1 + k2 * av_s1 * v + k3t * v + g.k3 * z
            dy = p * ar_p1
            j11, j12 = beta * dy + k1, q * av_q1  # j12 with its sign flipped
            j21, j22 = dy / b1, k2 * s * av_s1 + k3t
            det = j11 * j22 + j12 * j21
            r -= (g1 * j22 + j12 * g2) / det
            v -= (j11 * g2 - j21 * g1) / det
            u = (math.copysign(abs(r) ** p, r) - a1) / b1
            if abs(u - u_old) <= tol:
                self.iterations = i
                return u
            if not math.isfinite(u):
                return None
            u_old = u
        return None

    def _cusp_start(self, a1, b1, a2, b2, z, guess: float) -> tuple[float, float, float]:
        """(r, v, u) at the input u_c where the predicted u0 is zero, v then from the law.

        w(u) = a2 + b2*u + k1*[a1 + b1*u]^alpha = 0 is smooth and monotone in r (Newton,
        monotone after one step); at u_c the law reads k2*[v]^s + k3*T*v = -(u_c + k3*z),
        solved for v exactly (s = 2, alpha = 3/4) or by Newton on its convex halves.
        """
        g, t = self.gains, self.period_s
        ea, e1, e2 = self._exp
        p, s = 1.0 / ea, e1 / e2
        beta = b2 / b1
        k1, k2, k3t = g.k1, g.k2, g.k3 * t
        r = spow(a1 + b1 * guess, ea)
        for _ in range(CUSP_ITERATIONS):
            ar = abs(r)
            ar_p1 = ar ** (p - 1.0)
            dr = (a2 + beta * (ar_p1 * r - a1) + k1 * r) / (beta * p * ar_p1 + k1)
            r -= dr
        uc = (math.copysign(abs(r) ** p, r) - a1) / b1
        c = -(uc + g.k3 * z)
        ac = abs(c)
        if s == 2.0:
            v = (math.sqrt(k3t * k3t + 4.0 * k2 * ac) - k3t) / (2.0 * k2)
        else:  # from below (a lower bound of the root), Newton on the convex h(v)
            v = min(ac / k3t, (ac / k2) ** (1.0 / s))
            for _ in range(3):
                v -= (k2 * v**s + k3t * v - ac) / (k2 * s * v ** (s - 1.0) + k3t)
        return r, math.copysign(v, c), uc

    def _bracketed(self, a1, b1, a2, b2, z, guess: float) -> float:
        """Safeguarded Newton on u inside [u_min, u_max]: slow near the cusps, never fails."""
        lo, hi = self.u_min, self.u_max
        f_lo, _ = self._residual(lo, a1, b1, a2, b2, z)
        if f_lo >= 0.0:
            self.iterations = 1
            return lo
        f_hi, _ = self._residual(hi, a1, b1, a2, b2, z)
        if f_hi <= 0.0:
            self.iterations = 2
            return hi
        u = min(max(guess, lo), hi)
        step_old = hi - lo
        i = 0
        while i < MAX_ITERATIONS:
            i += 1
            f, df = self._residual(u, a1, b1, a2, b2, z)
            if f == 0.0:
                break
            if f < 0.0:
                lo = u
            else:
                hi = u
            newton = u - f / df
            if lo < newton < hi and abs(u - newton) * 2.0 < step_old:
                step_old = abs(u - newton)
                u_next = newton
            else:
                u_next = 0.5 * (lo + hi)
                step_old = hi - lo
            if u_next == u or hi - lo <= 4.0 * math.ulp(max(abs(lo), abs(hi))):
                u = u_next
                break
            u = u_next
        self.iterations = i
        return u

    # -- one sample ----------------------------------------------------------------------
    def update(self, x1: float, x2: float) -> float:
        """The input for this sample from the state (x1 [m], x2 [m/s]); updates the integrator."""
        if x1 != x1 or x2 != x2:  # NaN in: NaN out, for the safety supervisor to catch
            self.u = math.nan
            return self.u
        g = self.gains
        ea, e1, e2 = self._exp
        t = self.period_s
        if self.discretization == "explicit":
            if not self._started:
                self._start_explicit(x1, x2)
            u0 = x2 + g.k1 * spow(x1, ea)
            raw = -g.k2 * spow(u0, e1) - g.k3 * self.z
            dz = t * spow(u0, e2)
        else:
            a1, b1, a2, b2 = self._coefficients(x1, x2)
            if not self._started:
                self._start_implicit(a1, b1, a2, b2)
            raw = self._solve(a1, b1, a2, b2, self.z, self.u)
            if self._lin:
                dz = t * (a2 + b2 * raw + g.k1 * (a1 + b1 * raw))
            else:
                dz = t * spow(a2 + b2 * raw + g.k1 * spow(a1 + b1 * raw, ea), e2)
        u = min(max(raw, self.u_min), self.u_max)
        self.saturated = u != raw or u in (self.u_min, self.u_max)
        # Conditional integration: freeze z where integrating pushes deeper into saturation
        # (a growing z lowers u).
        if not (self.saturated and ((u >= self.u_max and dz < 0.0) or
                                    (u <= self.u_min and dz > 0.0))):
            self.z += dz
        self.u = u
        return u

    def _start_explicit(self, x1: float, x2: float) -> None:
        self._started = True
        if self.bumpless:
            _, e1, _ = self.gains.exponents
            u0 = x2 + self.gains.k1 * spow(x1, self.gains.alpha)
            self.z = -(hold_input(self.plant) + self.gains.k2 * spow(u0, e1)) / self.gains.k3
        self.u = hold_input(self.plant)

    def _start_implicit(self, a1, b1, a2, b2) -> None:
        """Bumpless: choose z so that the implicit law's root is exactly the hold input."""
        self._started = True
        us = hold_input(self.plant)
        self.u = us
        if self.bumpless:
            g = self.gains
            ea, e1, e2 = self._exp
            w = a2 + b2 * us + g.k1 * spow(a1 + b1 * us, ea)
            self.z = -(us + g.k2 * spow(w, e1)) / g.k3 - self.period_s * spow(w, e2)


class BatchPPI:
    """`PPIController`'s law vectorised over N independent runs (numpy arrays of shape (N,)).

    Same maths, same solver logic with masks; used by the batch simulator where one numpy call
    over N runs replaces N Python calls.
    """

    def __init__(self, ctrl: PPIController, n: int) -> None:
        self.c = ctrl
        self.n = n
        self.z = np.zeros(n)
        self.u = np.full(n, hold_input(ctrl.plant))
        self.saturated = np.zeros(n, dtype=bool)
        self._started = False

    def _solve(self, a1, b1, a2, b2, z, guess):
        """`PPIController._solve` with masks: cusp start, Newton in (r, v)."""
        c = self.c
        if c.gains.alpha == 1.0:
            return np.clip(_linear_root(c.gains, c.period_s, a1, b1, a2, b2, z),
                           c.u_min, c.u_max)
        g, t = c.gains, c.period_s
        ea, e1, e2 = g.exponents
        p, q, s = 1.0 / ea, 1.0 / e2, e1 / e2
        beta = b2 / b1
        k1, k2, k3t = g.k1, g.k2, g.k3 * t
        k3z, k2s = g.k3 * z, k2 * s
        # Every run takes the same steps until all are done (a converged run only moves by
        # rounding): numpy's per-call cost, not the runs, sets the price of a step, so each
        # is written with as few array operations as it takes ([r]^p = |r|^(p-1)*r).
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # the start, as PPIController._cusp_start
            r = spow_array(a1 + b1 * guess, ea)
            for _ in range(CUSP_ITERATIONS):
                ar_p1 = np.abs(r) ** (p - 1.0)
                dr = (a2 + beta * (ar_p1 * r - a1) + k1 * r) / (beta * p * ar_p1 + k1)
                r = r - dr
            u = (np.abs(r) ** p * np.sign(r) - a1) / b1
            cc = -(u + k3z)
            ac = np.abs(cc)
            if s == 2.0:
                v = (np.sqrt(k3t * k3t + 4.0 * k2 * ac) - k3t) / (2.0 * k2)
            else:
                v = np.minimum(ac / k3t, (ac / k2) ** (1.0 / s))
                for _ in range(3):
                    v = v - (k2 * v**s + k3t * v - ac) / (k2 * s * v ** (s - 1.0) + k3t)
            v = v * np.sign(cc)
            tol = 4.0 * np.spacing(np.abs(u)) + 8.0 * np.spacing(np.abs(a1) + np.abs(b1 * u)) / b1
            active = np.ones(self.n, dtype=bool)
            for _ in range(NEWTON_ITERATIONS):
                ar, av = np.abs(r), np.abs(v)
                ar_p1, av_q1, av_s1 = ar ** (p - 1.0), av ** (q - 1.0), av ** (s - 1.0)
                ym = ar_p1 * r - a1
                g1 = a2 + beta * ym + k1 * r - av_q1 * v
                g2 = ym / b1 + k2 * av_s1 * v + k3t * v + k3z
                dy = p * ar_p1
                j11, j12 = beta * dy + k1, q * av_q1  # j12 with its sign flipped
                j21, j22 = dy / b1, k2s * av_s1 + k3t
                det = j11 * j22 + j12 * j21
                dr = (g1 * j22 + j12 * g2) / det
                r = r - dr
                v = v - (j11 * g2 - j21 * g1) / det
                # j21*dr is the step's move of u, to first order
                active = np.abs(j21 * dr) > tol
                if not active.any():
                    break
            u = (np.abs(r) ** p * np.sign(r) - a1) / b1
            failed = active | ~np.isfinite(u)
            # No polish in u here: the scalar controller polishes the ~2 % of samples where
            # recovering u from r cancels digits; left alone they are off by <= 2e-13
            # relative (_u_resolution), far below what a batch of noisy runs can resolve,
            # and the polish would cost a sixth of the batch's time.
        if failed.any():  # rare: the scalar bracketed solver never fails
            for i in np.flatnonzero(failed):
                u[i] = c._bracketed(a1[i], b1[i], a2[i], b2[i], z[i], float(guess[i]))
        return np.minimum(np.maximum(u, c.u_min), c.u_max)

    def update(self, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
        c, g = self.c, self.c.gains
        ea, e1, e2 = g.exponents
        t = c.period_s
        if c.discretization == "explicit":
            u0 = x2 + g.k1 * spow_array(x1, ea)
            if not self._started:
                self._started = True
                if c.bumpless:
                    self.z = -(hold_input(c.plant) + g.k2 * spow_array(u0, e1)) / g.k3
            raw = -g.k2 * spow_array(u0, e1) - g.k3 * self.z
            dz = t * spow_array(u0, e2)
        else:
            a1, b1, a2, b2 = c._coefficients(x1, x2)  # arithmetic only: arrays work
            p = c.plant
            if not self._started:
                self._started = True
                if c.bumpless:
                    us = hold_input(p)
                    w = a2 + b2 * us + g.k1 * spow_array(a1 + b1 * us, ea)
                    self.z = -(us + g.k2 * spow_array(w, e1)) / g.k3 - t * spow_array(w, e2)
            raw = self._solve(a1, b1, a2, b2, self.z, self.u)
            w = a2 + b2 * raw + g.k1 * spow_array(a1 + b1 * raw, ea)
            dz = t * spow_array(w, e2)
        u = np.clip(raw, c.u_min, c.u_max)
        self.saturated = (u != raw) | (u == c.u_min) | (u == c.u_max)
        freeze = self.saturated & (((u >= c.u_max) & (dz < 0.0)) | ((u <= c.u_min) & (dz > 0.0)))
        self.z = np.where(freeze, self.z, self.z + dz)
        self.u = u
        return u
