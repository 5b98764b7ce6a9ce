"""The implicit P-PI law's solver, written once for Python floats and numpy arrays.

The implicit discretization makes the law (3) hold at the model-predicted next state. With the
plant's known terms (-mu*x2, -g0 and the input gain l(x1_k)) and u held for one period, that
state is affine in u, x_{k+1} = A + B*u with B > 0 (`ImplicitSolver.coefficients`), so

    F(u) = u + k2*[w(u)]^e1 + k3*(z + T*[w(u)]^e2),   w(u) = u0(x_{k+1}(u)),

is strictly increasing and has exactly one root. It is found by Newton's method in the
variables r = [x1_{k+1}]^alpha and v = [w]^e2, where every power in the law is >= 1 and the
residual is C^1 (`ImplicitSolver.newton`), started at the input that zeroes the predicted u0.
Where that does not converge, a bracketed Newton-bisection on F itself takes over; it cannot
fail. This is the consistent implicit discretization of Polyakov, Efimov & Brogliato (2019),
which keeps finite-time convergence under sampling.

The arithmetic is written once, through operators that Python floats and numpy arrays both
support; the few functions that differ are passed in as a `Kind`: `FLOATS` for the real-time
loop (one state per call, no numpy), `ARRAYS` for the batch simulator (one state per element;
every element takes the same number of Newton steps). The bracketed solver and the final
polish of u run on floats only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from maglev_hil.config import Gains
from maglev_hil.plant import PlantParams

if TYPE_CHECKING:
    from maglev_hil.control.ppi import GainArrays

#: Newton steps in (r, v) before the bracketed solver takes over.
NEWTON_ITERATIONS = 30
#: Newton steps in r for the start (the input that zeroes the predicted u0).
CUSP_ITERATIONS = 3
#: Newton steps for v at the start when e1/e2 != 2 (no closed form).
V_ITERATIONS = 3
#: On floats, u is polished by Newton on F where recovering it from r resolves it to worse
#: than this many ulps.
POLISH_ABOVE_ULPS = 32
#: The bracketed solver's step bound: bisection alone takes a bracket of 1e3 V to an ulp of
#: 1e-3 V in about 70 steps.
MAX_ITERATIONS = 100


def _where(cond: bool, a: float, b: float) -> float:
    return a if cond else b


def _clip(u: float, lo: float, hi: float) -> float:
    return lo if u < lo else hi if u > hi else u  # NaN stays NaN, as with np.clip


def _clip_array(u: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.minimum(np.maximum(u, lo), hi)


class Kind(NamedTuple):
    """The functions the solver needs that floats and arrays do not share an operator for."""

    copysign: Callable[[Any, Any], Any]
    minimum: Callable[[Any, Any], Any]
    clip: Callable[[Any, float, float], Any]  # to [lo, hi]
    ulp: Callable[[Any], Any]  # of a non-negative value
    any: Callable[[Any], bool | np.bool_]  # whether any element is true
    where: Callable[[Any, Any, Any], Any]
    maximum: Callable[[Any, Any], Any] = max


FLOATS = Kind(math.copysign, min, _clip, math.ulp, bool, _where, max)
ARRAYS = Kind(np.copysign, np.minimum, _clip_array, np.spacing, np.ndarray.any, np.where,
              np.maximum)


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
        x = mu * period_s
        if x < 1e-3:  # the closed form cancels (1e-300 1/s: phi = 0): its Taylor series
            t = period_s
            return cls(t * (1.0 - x / 2.0 + x * x / 6.0 - x**3 / 24.0 + x**4 / 120.0),
                       t * t * (0.5 - x / 6.0 + x * x / 24.0 - x**3 / 120.0 + x**4 / 720.0),
                       math.exp(-x))
        decay = math.exp(-x)
        phi = (1.0 - decay) / mu
        return cls(phi, (period_s - phi) / mu, decay)


class ImplicitSolver:
    """The implicit law's root for one gain set, period, plant and input bounds.

    `coefficients(x1, x2)` gives (A1, B1, A2, B2) of the prediction; `solve(kind, A1, B1, A2,
    B2, z, guess)` the root of F clamped to [u_min, u_max] and the number of solver steps (for
    arrays, the most any element took). On floats the root is resolved to the rounding noise
    of F itself; on arrays it is not polished and lies within `resolution` of it (at most
    ~2e-13 relative). `guess` (the previous input) only seeds the start.
    """

    def __init__(self, gains: Gains | GainArrays, period_s: float, plant: PlantParams,
                 u_min: float, u_max: float) -> None:
        ea, e1, e2 = gains.exponents
        t = period_s
        pr = Predictor.for_period(period_s, plant.mu)
        g0 = plant.g0_mps2
        self.gains, self.period_s, self.u_min, self.u_max = gains, period_s, u_min, u_max
        self._plant = plant
        self.linear = gains.alpha == 1.0
        # coefficients: the input gain l(x1) = 1/(m*a*d^4), d = gap0 + sign*x1
        self._pred = (1.0 / (plant.m_kg * plant.a), plant.gap0_m,
                      1.0 if plant.gap_sign == "paper" else -1.0,
                      pr.phi, pr.psi, pr.decay, g0 * pr.psi, g0 * pr.phi)
        k1, k2, k3 = gains.k1, gains.k2, gains.k3
        s = e1 / e2
        # newton: [r]^(1/alpha) and [v]^(1/e2), [v]^(e1/e2) are the powers >= 1
        self._newton = (ea, 1.0 / ea, 1.0 / e2, s, k1, k2, k3, k3 * t, k2 * s)
        self._residual = (ea, e1, e2, k1, k2, k3, t)
        self._linear = (k1, k3, k2 + k3 * t)

    def element(self, i: int) -> ImplicitSolver:
        """With per-run gain arrays (`ppi.GainArrays`): the scalar solver of run i."""
        from maglev_hil.config import Gains
        from maglev_hil.control.ppi import GainArrays

        g = self.gains
        if not isinstance(g, GainArrays):
            raise TypeError("element() is for a solver of per-run gain arrays")
        gi = Gains(float(g.k1[i]), float(g.k2[i]), float(g.k3[i]), g.alpha)
        return ImplicitSolver(gi, self.period_s, self._plant, self.u_min, self.u_max)

    def coefficients(self, x1, x2, bias=None):
        """(A1, B1, A2, B2) of the prediction x_{k+1} = A + B*u from the state at the sample.

        `bias`: an acceleration the model does not know (the estimator's bias state), held
        over the period like g0: x2' = -mu*x2 - g0 + bias + l(x1_k)*u. None (the default,
        and always with the true state) is the plain model's prediction."""
        inv_ma, gap0, gap_sign, phi, psi, decay, g0psi, g0phi = self._pred
        d = gap0 + gap_sign * x1
        d *= d
        lk = inv_ma / (d * d)
        if bias is None:  # the plain model: the arithmetic exactly as before
            return x1 + phi * x2 - g0psi, lk * psi, decay * x2 - g0phi, lk * phi
        return (x1 + phi * x2 - g0psi + psi * bias, lk * psi,
                decay * x2 - g0phi + phi * bias, lk * phi)

    def solve(self, kind: Kind, a1, b1, a2, b2, z, guess):
        """The root of F clamped to [u_min, u_max], and the number of solver steps."""
        lo, hi = self.u_min, self.u_max
        if self.linear:  # alpha = 1: w(u) = c0 + s*u and F is affine, solved exactly
            k1, k3, kk = self._linear
            u = -(kk * (a2 + k1 * a1) + k3 * z) / (1.0 + kk * (b2 + k1 * b1))
            return kind.clip(u, lo, hi), 0
        if kind is FLOATS:
            try:
                u, failed, steps = self.newton(FLOATS, a1, b1, a2, b2, z, guess)
            except (OverflowError, ZeroDivisionError):
                failed = True
            if failed or not math.isfinite(u):
                return self.bracketed(a1, b1, a2, b2, z, guess)
            if resolution(FLOATS, a1, b1, u) > POLISH_ABOVE_ULPS * math.ulp(u):
                u = self.polish(u, a1, b1, a2, b2, z)
            return lo if u < lo else hi if u > hi else u, steps
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            u, failed, steps = self.newton(ARRAYS, a1, b1, a2, b2, z, guess)
            failed |= ~np.isfinite(u)
        for i in np.flatnonzero(failed):  # rare: the bracketed solver never fails
            sv = self if np.ndim(self.gains.k1) == 0 else self.element(int(i))
            u[i], n = sv.bracketed(a1[i], b1[i], a2[i], b2[i], z[i], float(guess[i]))
            steps = max(steps, n)
        return _clip_array(u, lo, hi), steps

    def newton(self, kind: Kind, a1, b1, a2, b2, z, guess):
        """Newton's method on the law in (r, v): (u, not converged, steps); u unclamped.

        In u, F has two cusps, at x1_{k+1} = 0 and w = 0, where its slope is infinite. As
        unknowns r = [x1_{k+1}]^alpha and v = [w]^e2 solve
            G1 = a2 + beta*([r]^(1/alpha) - a1) + k1*r - [v]^(1/e2) = 0    (w's definition)
            G2 = ([r]^(1/alpha) - a1)/b1 + k2*[v]^(e1/e2) + k3*(T*v + z) = 0   (F = 0)
        with beta = b2/b1; every power is >= 1, so G is C^1, and the Jacobian's determinant
        is at least k1*k3*T > 0 everywhere.

        The start: near the set point the root sits next to the cusp w = 0 and sensor noise
        moves it across from one sample to the next, so the previous input is a poor start.
        Instead r starts at the input u_c that zeroes the predicted u0 (w(u) = 0 is smooth and
        monotone in r: Newton from `guess`, monotone after one step), and v at the solution of
        the law there, k2*[v]^(e1/e2) + k3*T*v = -(u_c + k3*z) (closed form for e1/e2 = 2,
        alpha = 3/4; otherwise Newton from below on its convex halves).

        An element has converged when a step moved u = ([r]^(1/alpha) - a1)/b1 by no more than
        `resolution` at u_c; on arrays every element takes the steps until all have.
        """
        copysign, any_ = kind.copysign, kind.any
        ea, p, q, s, k1, k2, k3, k3t, k2s = self._newton
        beta = b2 / b1
        k3z = k3 * z
        pm1, qm1, sm1 = p - 1.0, q - 1.0, s - 1.0
        y = a1 + b1 * guess
        r = copysign(abs(y) ** ea, y)
        for _ in range(CUSP_ITERATIONS):
            ar_p1 = abs(r) ** pm1
            r = r - (a2 + beta * (ar_p1 * r - a1) + k1 * r) / (beta * p * ar_p1 + k1)
        ar_p1 = abs(r) ** pm1
        ym = ar_p1 * r - a1  # [r]^p - a1 = b1*u
        u = ym / b1
        c = -(u + k3z)
        ac = abs(c)
        if s == 2.0:
            v = ((k3t * k3t + 4.0 * k2 * ac) ** 0.5 - k3t) / (2.0 * k2)
        else:
            v = kind.minimum(ac / k3t, (ac / k2) ** (1.0 / s))
            for _ in range(V_ITERATIONS):
                v = v - (k2 * v**s + k3t * v - ac) / (k2s * v**sm1 + k3t)
        v = copysign(v, c)
        tol = resolution(kind, a1, b1, u)
        active = True
        i = 0
        while i < NEWTON_ITERATIONS:
            i += 1
            av = abs(v)
            av_q1, av_s1 = av**qm1, av**sm1
            g1 = a2 + beta * ym + k1 * r - av_q1 * v
            g2 = u + k2 * av_s1 * v + k3t * v + k3z
            dy = p * ar_p1
            j11, j12 = beta * dy + k1, q * av_q1  # j12 with its sign flipped
            j21, j22 = dy / b1, k2s * av_s1 + k3t
            det = j11 * j22 + j12 * j21
            r = r - (g1 * j22 + j12 * g2) / det
            v = v - (j11 * g2 - j21 * g1) / det
            ar_p1 = abs(r) ** pm1
            ym = ar_p1 * r - a1
            u_next = ym / b1
            active = abs(u_next - u) > tol
            u = u_next
            if not any_(active):
                break
        return u, active, i

    def residual(self, u: float, a1, b1, a2, b2, z) -> tuple[float, float]:
        """F(u) and F'(u) on floats (F' is inf where a fractional power is at 0)."""
        ea, e1, e2, k1, k2, k3, t = self._residual
        x1n = a1 + b1 * u
        w = a2 + b2 * u + k1 * spow(x1n, ea)
        f = u + k2 * spow(w, e1) + k3 * (z + t * spow(w, e2))
        aw, ax = abs(w), abs(x1n)
        if aw == 0.0 or (ax == 0.0 and ea < 1.0):
            return f, math.inf
        dw = b2 + k1 * ea * ax ** (ea - 1.0) * b1
        return f, 1.0 + (k2 * e1 * aw ** (e1 - 1.0) + k3 * t * e2 * aw ** (e2 - 1.0)) * dw

    def polish(self, u: float, a1, b1, a2, b2, z) -> float:
        """Newton on F(u) itself from a solution u, refusing any step that does not reduce |F|.

        Recovering u = ([r]^(1/alpha) - a1)/b1 cancels digits where the predicted position is
        near a1; the root is away from the cusps there, so F is smooth and this restores them.
        """
        f, df = self.residual(u, a1, b1, a2, b2, z)
        for _ in range(4):
            if f == 0.0 or not math.isfinite(df):
                break
            un = u - f / df
            fn, dfn = self.residual(un, a1, b1, a2, b2, z)
            if abs(fn) >= abs(f):
                break
            done = abs(un - u) <= 2.0 * math.ulp(u)
            u, f, df = un, fn, dfn
            if done:
                break
        return u

    def bracketed(self, a1, b1, a2, b2, z, guess: float) -> tuple[float, int]:
        """Safeguarded Newton-bisection on F inside [u_min, u_max], on floats: (u, steps).

        Never fails: at most `MAX_ITERATIONS` steps, to a bracket of a few ulps or an exact
        zero of F; a bound is returned when F does not change sign between them.
        """
        lo, hi = self.u_min, self.u_max
        f_lo, _ = self.residual(lo, a1, b1, a2, b2, z)
        if f_lo >= 0.0:
            return lo, 1
        f_hi, _ = self.residual(hi, a1, b1, a2, b2, z)
        if f_hi <= 0.0:
            return hi, 2
        u = min(max(guess, lo), hi)
        step_old = hi - lo
        i = 0
        while i < MAX_ITERATIONS:
            i += 1
            f, df = self.residual(u, a1, b1, a2, b2, z)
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
        return u, i


def resolution(kind: Kind, a1, b1, u):
    """How finely u = (y - a1)/b1 is recovered from the predicted position y: a few ulps of u,
    plus the digits lost where y = a1 + b1*u nearly cancels a1 (up to ~1e3 ulps)."""
    ulp = kind.ulp
    return 4.0 * ulp(abs(u)) + 8.0 * ulp(abs(a1) + abs(b1 * u)) / b1


def spow(s: float, p: float) -> float:
    """|s|^p sgn(s) for a float, with sgn(0) = 0."""
    return math.copysign(abs(s) ** p, s) if s != 0.0 else 0.0


