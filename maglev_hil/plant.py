"""The magnetic-levitation plant of the paper, model (10) with the coil force (9).

State x = (x1, x2): x1 = xi - xi* [m] the disc's offset from the set point, x2 = x1' [m/s].

    x1' = x2
    x2' = -mu*x2 - g0 + u / (m*a*d(x1)^4)

The gap d(x1) is where the paper is ambiguous (see docs/paper/errata.md): (10) prints
d = x1 - xi* + b, which makes the open loop *stable* at x1 = 0 (the force falls as x1 grows);
an attracting upper coil with x1 measured toward it has d = b - xi* - x1 and is open-loop
unstable. Both give the same d at x1 = 0, so the hold input and the input gain agree.

Every function here works on plain floats and on numpy arrays alike (only arithmetic
operators are used), so the offline simulator can run batches with the same code the
single-run and real-time paths use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

GapSign = Literal["paper", "attracting"]


@dataclass(frozen=True)
class PlantParams:
    """Table I of the paper plus the set point; SI units throughout."""

    m_kg: float = 0.12
    mu: float = 4.5
    g0_mps2: float = 9.80665
    a: float = 21127.0
    b_m: float = 0.056464
    xi_star_m: float = 0.03
    gap_sign: GapSign = "paper"
    # Input bounds of the coil driver [V]; the controller saturates to these.
    u_min: float = -10.0
    u_max: float = 10.0

    @property
    def gap0_m(self) -> float:
        """The gap d at the set point, b - xi*."""
        return self.b_m - self.xi_star_m


def gap(x1, p: PlantParams):
    """The gap d(x1) that enters (9) and (10)."""
    if p.gap_sign == "paper":
        return x1 + p.gap0_m
    return p.gap0_m - x1


def input_gain_at(x1, p: PlantParams):
    """d x2'/d u at x1: 1 / (m*a*d(x1)^4)."""
    d = gap(x1, p)
    d2 = d * d
    return 1.0 / (p.m_kg * p.a * d2 * d2)


def input_gain(p: PlantParams) -> float:
    """The paper's l of (12): the input gain at the set point, 804.19 for Table I."""
    return float(input_gain_at(0.0, p))


def hold_input(p: PlantParams) -> float:
    """The input that holds the disc at x1 = 0: u* = g0 / l (0.01219 for Table I)."""
    return p.g0_mps2 / input_gain(p)


def coil_force(x1, u, p: PlantParams):
    """The coil force F_u of (9) in newtons: u / (a*d^4) = m * l(x1) * u."""
    return p.m_kg * input_gain_at(x1, p) * u


def rhs(x1, x2, u, p: PlantParams):
    """The right-hand side of (10): returns (x1', x2')."""
    return x2, -p.mu * x2 - p.g0_mps2 + input_gain_at(x1, p) * u


def rk4_step(x1, x2, u, h: float, p: PlantParams):
    """One classical Runge-Kutta step of (10) with u held constant (zero-order hold).

    Written out with the constants folded (u/(m*a), the gap's sign) because the batch
    simulator calls it on arrays, where each arithmetic operation is a numpy call.
    """
    mu, g0 = p.mu, p.g0_mps2
    cu = u / (p.m_kg * p.a)
    g = p.gap0_m
    sg = 1.0 if p.gap_sign == "paper" else -1.0  # d = g + sg*x1
    hh = 0.5 * h

    d = g + sg * x1
    d2 = d * d
    k1v = cu / (d2 * d2) - g0 - mu * x2
    x1b, x2b = x1 + hh * x2, x2 + hh * k1v
    d = g + sg * x1b
    d2 = d * d
    k2v = cu / (d2 * d2) - g0 - mu * x2b
    x1c, x2c = x1 + hh * x2b, x2 + hh * k2v
    d = g + sg * x1c
    d2 = d * d
    k3v = cu / (d2 * d2) - g0 - mu * x2c
    x1d, x2d = x1 + h * x2c, x2 + h * k3v
    d = g + sg * x1d
    d2 = d * d
    k4v = cu / (d2 * d2) - g0 - mu * x2d
    s = h / 6.0
    return (
        x1 + s * ((x2 + x2d) + 2.0 * (x2b + x2c)),
        x2 + s * ((k1v + k4v) + 2.0 * (k2v + k3v)),
    )


#: RK4 steps per 1 ms period, for the simulator and the virtual rig alike (their agreement
#: sample for sample depends on it).
DEFAULT_SUBSTEPS = 4


def advance(x1, x2, u, dt: float, p: PlantParams, substeps: int = DEFAULT_SUBSTEPS):
    """Advance the plant by dt under a held input u, with `substeps` RK4 steps.

    Four RK4 steps per millisecond are the simulator's default: over 1 s of each paper gain set
    at 1 ms, the trajectory differs from a 64-step reference by at most 1.3e-11 m (measured).
    """
    h = dt / substeps
    for _ in range(substeps):
        x1, x2 = rk4_step(x1, x2, u, h, p)
    return x1, x2


def advance_rig(x1, x2, ue, u, dt: float, *, inv_ma, gap0, sign, mu, g0, accel, tau,
                substeps: int = DEFAULT_SUBSTEPS, t=0.0, ramp=None, ramp_t0=0.0, sine=None,
                sine_w=0.0, pulse=None, pulse_t0=0.0, pulse_t1=0.0):
    """Advance a rig that is not the model by dt under a held command u: returns (x1, x2, ue).

    The rig's plant is (10) with its own parameters (inv_ma = 1/(m*a), gap0 = b - xi*, sign
    +1 for the printed gap, -1 for the attracting one, mu, g0), a constant extra acceleration
    `accel` (a force F along +x1 divided by m) and a first-order coil lag: the effective input
    ue follows the commanded voltage u as tau*ue' = u - ue, exactly (ue(t) = u + (ue0 - u)
    e^(-t/tau) inside each RK4 stage); tau = 0 is no lag (ue = u). Every argument may be a
    float or a numpy array of per-run values (the batch simulator runs a family of rigs).

    Time-varying forces (None: none, and the arithmetic exactly as without them): a ramp, an
    extra acceleration ramp * max(t' - ramp_t0, 0) (m/s^3), and a sine, sine * sin(sine_w t')
    (m/s^2, rad/s), and a pulse, `pulse` (m/s^2) for pulse_t0 <= t' < pulse_t1, with t' the
    time at each RK4 stage, the interval starting at `t`.
    """
    h = dt / substeps
    hh = 0.5 * h
    lag = tau > 0.0
    safe_tau = tau + (1.0 - lag) * 1.0  # any positive value where there is no lag
    e_half = lag * pow_e(-hh / safe_tau)  # 0 where no lag: ue = u at every stage
    e_full = e_half * e_half
    ue = u + (ue - u) * lag
    g = g0 - accel
    forces = ((ramp, ramp_t0, sine, sine_w, pulse, pulse_t0, pulse_t1)
              if ramp is not None or sine is not None or pulse is not None else None)
    ga = gb = gc = g  # the stages' g - extra(t'): g itself without time-varying forces
    for i in range(substeps):
        if forces is not None:
            t0 = t + i * h
            ga = g - _extra(t0, *forces)
            gb = g - _extra(t0 + hh, *forces)
            gc = g - _extra(t0 + h, *forces)
        du = ue - u
        c1 = (u + du) * inv_ma
        c2 = (u + du * e_half) * inv_ma
        c4 = (u + du * e_full) * inv_ma
        d = gap0 + sign * x1
        d2 = d * d
        k1v = c1 / (d2 * d2) - ga - mu * x2
        x1b, x2b = x1 + hh * x2, x2 + hh * k1v
        d = gap0 + sign * x1b
        d2 = d * d
        k2v = c2 / (d2 * d2) - gb - mu * x2b
        x1c, x2c = x1 + hh * x2b, x2 + hh * k2v
        d = gap0 + sign * x1c
        d2 = d * d
        k3v = c2 / (d2 * d2) - gb - mu * x2c
        x1d, x2d = x1 + h * x2c, x2 + h * k3v
        d = gap0 + sign * x1d
        d2 = d * d
        k4v = c4 / (d2 * d2) - gc - mu * x2d
        s = h / 6.0
        x1, x2 = (x1 + s * ((x2 + x2d) + 2.0 * (x2b + x2c)),
                  x2 + s * ((k1v + k4v) + 2.0 * (k2v + k3v)))
        ue = u + du * e_full
    return x1, x2, ue


def rig_coil_force(x1, u, p: PlantParams, coil_tau_s: float, period_s: float,
                   substeps: int = DEFAULT_SUBSTEPS):
    """The coil force (9) [N] a rig's disc felt at each sample of a run: the rig's own law
    (its m*a, gap and sign: `p`) on its effective input, which follows the held inputs u
    from 0 V through the coil's lag exactly as `advance_rig` integrates it (the lag does not
    depend on the state, so it is replayed alone). The energy (16) of a run on a rig that
    is not the model is this force's. x1, u: one entry per sample."""
    import numpy as np

    u = np.asarray(u, float)
    if coil_tau_s > 0.0:
        ue = np.empty_like(u)
        e = 0.0
        for k, uk in enumerate(u.tolist()):
            ue[k] = e
            e = advance_rig(0.0, 0.0, e, uk, period_s, inv_ma=1.0, gap0=1.0, sign=1.0,
                            mu=0.0, g0=0.0, accel=0.0, tau=coil_tau_s, substeps=substeps)[2]
        u = ue
    return coil_force(np.asarray(x1, float), u, p)


def _extra(tt, ramp, ramp_t0, sine, sine_w, pulse, pulse_t0, pulse_t1):
    """The time-varying extra acceleration at time tt (floats or arrays)."""
    import numpy as np  # only here: the rest of the module is arithmetic on floats or arrays

    out = 0.0
    if ramp is not None:
        dt = tt - ramp_t0
        out = out + ramp * (dt * (dt > 0.0))
    if sine is not None:
        out = out + sine * np.sin(sine_w * tt)
    if pulse is not None:
        out = out + pulse * ((tt >= pulse_t0) & (tt < pulse_t1))
    return out


def pow_e(v):
    """e**v for a float or an array (math.exp refuses arrays, numpy's exp is not needed)."""
    return 2.718281828459045 ** v
