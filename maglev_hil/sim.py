"""Offline closed-loop simulation: one run on plain floats, or a batch of seeded runs vectorised.

Both modes run the same sampled-data loop; per sample k:

    y_k        = sensor(x1_k)                      noise, quantisation, optional delay
    x1h, x2h   = estimator(y_k, u_{k-1})           or the true state with feedback="true"
    u_k        = controller(x1h, x2h)              explicit or implicit law, saturated,
                                                   then as the rig applies it (below)
    x_{k+1}    = plant advanced by T with u_k held (RK4 sub-steps)

The command is what the rig's coil gets: rounded to the link's step
(``RunSpec.command_resolution_v``: 0, carried exactly as the virtual rig does, or 1e-3 V, a
CoilCommand's 1 mV on a serial or CAN link) and clamped to the rig's input bounds, as the main
job's loop tells its estimator (`transport.LinkTraits.applied_voltage`).

* ``sampled``: T is the controller period (1 ms), the rig's situation.
* ``continuous``: the paper's continuous-time simulations. The closed loop is integrated by the
  consistent implicit scheme at a fine step (default 1e-5 s): the controller's law solved
  implicitly each step, the plant by RK4. docs/paper/errata.md explains why: explicit
  integrators stall at 1e-8..1e-11 m on the non-Lipschitz finite-time law, and adaptive step
  control never finishes.

A run whose state leaves the plant config's envelope (or turns non-finite) stops there and is
reported as diverged with the time; the record is cut at that sample.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal

import numpy as np

from maglev_hil.config import ControllerConfig, PlantConfig, SensorConfig
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.control.ppi import BatchPPI
from maglev_hil.plant import DEFAULT_SUBSTEPS, advance, advance_rig, coil_force
from maglev_hil.sensor import SimulatedSensor, noise_matrix

Mode = Literal["continuous", "sampled"]
Feedback = Literal["true", "estimated"]

CONTINUOUS_STEP_S = 1e-5
SAMPLED_SUBSTEPS = DEFAULT_SUBSTEPS


@dataclass
class SimRecord:
    """The time series of one run; every array has one entry per controller sample."""

    t: np.ndarray
    x1: np.ndarray  # true position offset [m]
    x2: np.ndarray  # true velocity [m/s]
    y: np.ndarray  # measured position [m]
    x1_hat: np.ndarray  # position fed to the controller [m]
    x2_hat: np.ndarray  # velocity fed to the controller [m/s]
    u: np.ndarray  # input held over the next period [V]
    f_u: np.ndarray  # coil force (9) at the sample [N]
    z: np.ndarray  # integrator state after the sample
    diverged: bool = False
    diverged_at_s: float | None = None
    info: dict = field(default_factory=dict)

    SERIES = ("t", "x1", "x2", "y", "x1_hat", "x2_hat", "u", "f_u", "z")

    def __len__(self) -> int:
        return int(self.t.size)

    def save(self, path: str | Path) -> Path:
        """Write the series to .npz or .csv (chosen by the suffix)."""
        p = Path(path)
        cols = {name: getattr(self, name) for name in self.SERIES}
        if p.suffix == ".npz":
            np.savez_compressed(p, **cols, diverged=self.diverged,
                                diverged_at_s=np.nan if self.diverged_at_s is None
                                else self.diverged_at_s)
        elif p.suffix == ".csv":
            with p.open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(self.SERIES)
                w.writerows(zip(*(c.tolist() for c in cols.values()), strict=True))
        else:
            raise ValueError(f"{p}: unknown output format {p.suffix!r} (use .npz or .csv)")
        return p


@dataclass(frozen=True)
class RunSpec:
    """What to simulate, after config and command-line overrides are resolved."""

    mode: Mode = "sampled"
    duration_s: float = 10.0
    period_s: float | None = None  # None: the controller's (sampled) or CONTINUOUS_STEP_S
    discretization: str | None = None  # None: the controller config's
    feedback: Feedback | None = None  # None: "true" in continuous mode, "estimated" in sampled
    noise_std_m: float | None = None  # None: the plant config's sensor noise
    seed: int = 0
    x0: tuple[float, float] | None = None  # None: the plant config's initial state
    substeps: int | None = None  # RK4 steps per period; None: 1 continuous, 4 sampled
    #: the step in which the link carries a command [V]: 0.0 exactly (the virtual rig), 1e-3
    #: a wire's CoilCommand (`link.codec.VOLTAGE_STEP_V`)
    command_resolution_v: float = 0.0

    def resolved(self, pc: PlantConfig, cc: ControllerConfig) -> RunSpec:
        cont = self.mode == "continuous"
        return RunSpec(
            mode=self.mode,
            duration_s=self.duration_s,
            period_s=self.period_s or (CONTINUOUS_STEP_S if cont else cc.period_s),
            discretization=self.discretization or ("implicit" if cont else cc.discretization),
            feedback=self.feedback or ("true" if cont else "estimated"),
            noise_std_m=pc.sensor.noise_std_m if self.noise_std_m is None else self.noise_std_m,
            seed=self.seed,
            x0=self.x0 or pc.x0,
            substeps=self.substeps or (1 if cont else SAMPLED_SUBSTEPS),
            command_resolution_v=self.command_resolution_v,
        )


def applied_command(u, resolution_v: float, u_min: float, u_max: float):  # noqa: ANN001, ANN201
    """The voltage a rig's coil gets for the command u (a float or an array): u rounded to
    the link's step (to the nearest, ties to even: `link.codec.volts_to_wire` at 1e-3 V,
    to the bit) and clamped to [u_min, u_max]."""
    if resolution_v > 0.0:
        per = 1.0 / resolution_v
        u = (round(u * per) if isinstance(u, float) else np.round(u * per)) * resolution_v
    if isinstance(u, float):
        return u_max if u > u_max else (u_min if u < u_min else u)
    return np.clip(u, u_min, u_max)


def sensor_noise_std(spec: RunSpec, rig: PlantConfig) -> float:
    """The noise of the rig's sensor: the spec's override, else the rig config's own."""
    return rig.sensor.noise_std_m if spec.noise_std_m is None else spec.noise_std_m


def _steps(spec: RunSpec) -> int:
    assert spec.period_s is not None, "a resolved spec"
    return int(round(spec.duration_s / spec.period_s)) + 1


def simulate(pc: PlantConfig, cc: ControllerConfig, spec: RunSpec | None = None,
             rig: PlantConfig | None = None, excitation: np.ndarray | None = None
             ) -> SimRecord:
    """One closed-loop run on plain floats (the same objects the real-time loop uses).

    `pc` is the controller's and estimator's model; `rig` (a `config.load_rig_plant` file)
    the plant the disc obeys, with its own sensor, coil lag and disturbance force (None:
    the model itself). The initial state and the envelope are the model's. The sensor's
    noise is the rig's (`rig.sensor.noise_std_m`) unless `spec.noise_std_m` overrides it;
    the estimator is tuned to the model's (or the override), as in the main job.
    `excitation` (volts per sample, for system identification) is added to the controller's
    output before the link's rounding and the input bounds; the estimator is told the input
    actually applied."""
    given = spec or RunSpec()
    spec = given.resolved(pc, cc)
    p, env = pc.params, pc.envelope
    period, sub = spec.period_s, spec.substeps
    assert (period is not None and sub is not None and spec.noise_std_m is not None
            and spec.x0 is not None), "resolved() fills every None in"
    true_fb = spec.feedback == "true"
    est = build_estimator(cc, pc, period, spec.noise_std_m)
    ctrl = build_controller(cc, pc, period, spec.discretization,
                            estimator=None if true_fb else est)
    rp = pc if rig is None else rig
    sensor = SimulatedSensor(rp.sensor, spec.seed, sensor_noise_std(given, rp))
    plain = rig is None or (rig.is_model and rig.params == p)
    rk = _rig_constants(rp)
    res_v, u_lo, u_hi = spec.command_resolution_v, rp.params.u_min, rp.params.u_max
    ue = 0.0
    n = _steps(spec)
    out = {name: np.empty(n) for name in SimRecord.SERIES}
    t_, x1_, x2_, y_, xh_, vh_, u_, f_, z_ = (out[k] for k in SimRecord.SERIES)
    x1, x2 = spec.x0
    u = 0.0
    lim1, lim2 = env.x1_m, env.x2_mps
    diverged_at = None
    k = 0
    for k in range(n):
        if not (abs(x1) <= lim1 and abs(x2) <= lim2):  # also catches NaN
            diverged_at = k * period
            break
        y = sensor.measure(x1)
        xh, vh = est.update(y, u)
        if true_fb:
            xh, vh = x1, x2
        u = ctrl.update(xh, vh)
        if excitation is not None and k < excitation.size:
            u += float(excitation[k])
        u = applied_command(u, res_v, u_lo, u_hi)
        t_[k], x1_[k], x2_[k], y_[k], xh_[k], vh_[k], u_[k], z_[k] = (
            k * period, x1, x2, y, xh, vh, u, ctrl.z)
        if plain:
            x1, x2 = advance(x1, x2, u, period, p, sub)
        else:
            f_[k] = ue if rp.coil_tau_s > 0.0 else u  # the effective input at the sample
            x1, x2, ue = advance_rig(x1, x2, ue, u, period, substeps=sub, **rk)
    else:
        k = n
    cut = {name: a[:k] for name, a in out.items()}
    # the coil force (9) the disc felt: the rig's, from its effective input
    cut["f_u"] = coil_force(cut["x1"], cut["u"] if plain else cut["f_u"], rp.params)
    info = _info(spec, cc)
    info["sensor_noise_std_m"] = sensor.sigma  # the rig's, or the override
    return SimRecord(**cut, diverged=diverged_at is not None, diverged_at_s=diverged_at,
                     info=info)


@dataclass
class BatchRecord:
    """N runs of the same length: arrays of shape (steps, N); per-run divergence."""

    t: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    y: np.ndarray
    u: np.ndarray
    f_u: np.ndarray
    diverged_at_s: np.ndarray  # nan where the run did not diverge
    seeds: list[int]

    def run(self, i: int) -> dict[str, np.ndarray]:
        """Run i's series, cut at its divergence if it diverged."""
        k = self.t.size
        if np.isfinite(self.diverged_at_s[i]):
            k = int(np.searchsorted(self.t, self.diverged_at_s[i]))
        return {"t": self.t[:k], "x1": self.x1[:k, i], "x2": self.x2[:k, i],
                "y": self.y[:k, i], "u": self.u[:k, i], "f_u": self.f_u[:k, i]}


def simulate_batch(
    pc: PlantConfig, cc: ControllerConfig, seeds: list[int], spec: RunSpec | None = None
) -> BatchRecord:
    """len(seeds) runs of one spec that differ only in the noise seed, vectorised with numpy.

    Run i sees exactly the noise stream that `simulate` with seed=seeds[i] sees, so each column
    matches the single-run simulator to rounding. (A family of rigs that differ from the
    model: `simulate_family`.)
    """
    from maglev_hil.control.estimators import KalmanEstimator

    spec = (spec or RunSpec()).resolved(pc, cc)
    p, env = pc.params, pc.envelope
    period, sub, m = spec.period_s, spec.substeps, len(seeds)
    assert (period is not None and sub is not None and spec.noise_std_m is not None
            and spec.x0 is not None), "resolved() fills every None in"
    est = build_estimator(cc, pc, period, spec.noise_std_m)
    ctrl = BatchPPI(build_controller(cc, pc, period, spec.discretization), m)
    feed = _feeds_bias(cc, est) and spec.feedback != "true"
    n = _steps(spec)
    noise = spec.noise_std_m * noise_matrix(seeds, n)
    q, delay = pc.sensor.quantization_m, pc.sensor.delay_samples
    x1 = np.full(m, spec.x0[0])
    x2 = np.full(m, spec.x0[1])
    u = np.zeros(m)
    rec = {k: np.empty((n, m)) for k in ("x1", "x2", "y", "u")}
    diverged_at = np.full(m, np.nan)
    alive = np.ones(m, dtype=bool)
    true_fb = spec.feedback == "true"
    held = None
    for k in range(n):
        bad = alive & ~((np.abs(x1) <= env.x1_m) & (np.abs(x2) <= env.x2_mps))
        if bad.any():
            diverged_at[bad] = k * period
            alive &= ~bad
            # park diverged runs at the origin so they cannot poison the vector maths
            x1 = np.where(alive, x1, 0.0)
            x2 = np.where(alive, x2, 0.0)
        y = x1 + noise[k]
        if q > 0.0:
            y = q * np.round(y / q)
        if delay:
            y, held = (y if held is None else held), y
        if k == 0:
            est.reset(y)
            xh, vh = y, 0.0 * y
        else:
            xh, vh = est.step(y, u)
        if true_fb:
            xh, vh = x1, x2
        u = applied_command(
            ctrl.update(xh, vh, est.d if feed and isinstance(est, KalmanEstimator) else None),
            spec.command_resolution_v, p.u_min, p.u_max)
        rec["x1"][k], rec["x2"][k], rec["y"][k], rec["u"][k] = x1, x2, y, u
        x1, x2 = advance(x1, x2, u, period, p, sub)
    t = np.arange(n) * period
    return BatchRecord(t, rec["x1"], rec["x2"], rec["y"], rec["u"],
                       coil_force(rec["x1"], rec["u"], p), diverged_at, list(seeds))


def _info(spec: RunSpec, cc: ControllerConfig) -> dict:
    d = {f.name: getattr(spec, f.name) for f in fields(spec)}
    d["x0"] = list(d["x0"])
    d["controller"] = cc.name
    return d


def _feeds_bias(cc: ControllerConfig, est: object) -> bool:
    return bool(cc.estimator.feed_bias) and hasattr(est, "d")


def _rig_constants(rp: PlantConfig) -> dict:
    """`plant.advance_rig`'s keyword arguments for one rig config."""
    q = rp.params
    return {"inv_ma": 1.0 / (q.m_kg * q.a), "gap0": q.gap0_m,
            "sign": 1.0 if q.gap_sign == "paper" else -1.0, "mu": q.mu, "g0": q.g0_mps2,
            "accel": rp.force_n / q.m_kg, "tau": rp.coil_tau_s}


# -- families of rigs that differ from the model, vectorised --------------------------------------
@dataclass(frozen=True)
class RigFamily:
    """N rigs, one per batch column, as factors on the controller's model: the rig's m, a, mu
    and gap b - xi* are the model's times m_scale, a_scale, mu_scale, gap_scale; a constant
    force force_rel * m_model * g0 along +x1; a coil lag coil_tau_s; the rig's gap sign
    relative to the model's, sign_rel (+1 the model's, -1 the other: an attracting coil under
    a printed-sign model). Each field is a float or an array of shape (N,)."""

    m_scale: np.ndarray | float = 1.0
    a_scale: np.ndarray | float = 1.0
    mu_scale: np.ndarray | float = 1.0
    gap_scale: np.ndarray | float = 1.0
    force_rel: np.ndarray | float = 0.0
    coil_tau_s: np.ndarray | float = 0.0
    sign_rel: np.ndarray | float = 1.0
    #: a ramp force along +x1 growing by ramp_rel_per_s * m_model * g0 per second from
    #: ramp_start_s on (zero before it)
    ramp_rel_per_s: np.ndarray | float = 0.0
    ramp_start_s: np.ndarray | float = 0.0
    #: a sinusoidal force along +x1, sine_rel * m_model * g0 * sin(2 pi sine_hz t)
    sine_rel: np.ndarray | float = 0.0
    sine_hz: np.ndarray | float = 0.0
    #: a force pulse along +x1, pulse_rel * m_model * g0 for pulse_start_s <= t < pulse_end_s
    pulse_rel: np.ndarray | float = 0.0
    pulse_start_s: np.ndarray | float = 0.0
    pulse_end_s: np.ndarray | float = 0.0
    #: the rig's own driver limits [V], applied to the command before the coil (the
    #: controller does not know them; +-inf: none)
    rig_u_min: np.ndarray | float = -np.inf
    rig_u_max: np.ndarray | float = np.inf

    FIELDS = ("m_scale", "a_scale", "mu_scale", "gap_scale", "force_rel", "coil_tau_s",
              "sign_rel", "ramp_rel_per_s", "ramp_start_s", "sine_rel", "sine_hz",
              "pulse_rel", "pulse_start_s", "pulse_end_s", "rig_u_min", "rig_u_max")

    def columns(self, n: int) -> RigFamily:
        """Every field broadcast to an array of n values."""
        return RigFamily(**{f: np.broadcast_to(np.asarray(getattr(self, f), float), (n,)).copy()
                            for f in self.FIELDS})

    def take(self, index: np.ndarray) -> RigFamily:
        return RigFamily(**{f: np.asarray(getattr(self, f))[index] for f in self.FIELDS})

    def constants(self, p) -> dict:  # noqa: ANN001 - plant.PlantParams
        """`plant.advance_rig`'s keyword arguments for these rigs on model p."""
        m = p.m_kg * np.asarray(self.m_scale, float)
        k = {"inv_ma": 1.0 / (m * p.a * np.asarray(self.a_scale, float)),
             "gap0": p.gap0_m * np.asarray(self.gap_scale, float),
             "sign": (1.0 if p.gap_sign == "paper" else -1.0)
             * np.asarray(self.sign_rel, float),
             "mu": p.mu * np.asarray(self.mu_scale, float), "g0": p.g0_mps2,
             "accel": np.asarray(self.force_rel, float) * p.m_kg * p.g0_mps2 / m,
             "tau": np.asarray(self.coil_tau_s, float)}
        # the time-varying forces only where some rig has one: without, advance_rig's
        # arithmetic is exactly what it was before they existed
        ramp = np.asarray(self.ramp_rel_per_s, float)
        if np.any(ramp != 0.0):
            k["ramp"] = ramp * p.m_kg * p.g0_mps2 / m
            k["ramp_t0"] = np.asarray(self.ramp_start_s, float)
        sine = np.asarray(self.sine_rel, float)
        if np.any(sine != 0.0):
            k["sine"] = sine * p.m_kg * p.g0_mps2 / m
            k["sine_w"] = 2.0 * np.pi * np.asarray(self.sine_hz, float)
        pulse = np.asarray(self.pulse_rel, float)
        if np.any(pulse != 0.0):
            k["pulse"] = pulse * p.m_kg * p.g0_mps2 / m
            k["pulse_t0"] = np.asarray(self.pulse_start_s, float)
            k["pulse_t1"] = np.asarray(self.pulse_end_s, float)
        return k

    def clamp(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The rig's driver limits (lo, hi) per rig, or None where no rig has one."""
        lo = np.asarray(self.rig_u_min, float)
        hi = np.asarray(self.rig_u_max, float)
        if np.all(np.isinf(lo)) and np.all(np.isinf(hi)):
            return None
        return lo, hi

    def input_gain_ratio(self, p) -> np.ndarray:  # noqa: ANN001
        """l_rig / l_model at the set point, per rig."""
        return 1.0 / (np.asarray(self.m_scale) * np.asarray(self.a_scale)
                      * np.asarray(self.gap_scale) ** 4)


@dataclass
class FamilyResult:
    """Per-column metrics of a family run (arrays of shape (N,)), computed while it runs:
    settling on the measured position (last exit from +-5 % of |x1(0)|, nan if the last
    sample is outside), mean and std of the measured error over the window, energy (16) up
    to the settling sample (the rig's coil force from its effective input, the true x1),
    overshoot and final |x1| (true), divergence time (nan if none). `series` holds the
    (steps, k) records of the first `keep` columns (t, x1, y, u), for plots."""

    settling_time_s: np.ndarray
    mean_residual_m: np.ndarray
    std_residual_m: np.ndarray
    energy_j: np.ndarray
    overshoot_m: np.ndarray
    final_abs_x1_m: np.ndarray
    diverged_at_s: np.ndarray
    series: dict[str, np.ndarray] = field(default_factory=dict)
    #: per window of `extents`: (min, max) of the true x1 in it, arrays of shape (N,)
    x1_extents: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    #: per window of `extents`: how often the true x1 crossed the set point in it
    x1_crossings: list[np.ndarray] = field(default_factory=list)

    METRICS = ("settling_time_s", "mean_residual_m", "std_residual_m", "energy_j",
               "overshoot_m", "final_abs_x1_m", "diverged_at_s")

    @property
    def stable(self) -> np.ndarray:
        """Did not leave the envelope and ended inside the settling band."""
        return ~np.isfinite(self.diverged_at_s) & np.isfinite(self.settling_time_s)


def simulate_family(
    pc: PlantConfig,
    cc: ControllerConfig,
    rigs: RigFamily,
    seeds: list[int] | np.ndarray,
    spec: RunSpec | None = None,
    *,
    rig_sensor: SensorConfig | None = None,
    gains=None,  # noqa: ANN001 - control.ppi.GainArrays: per-column gains
    estimator_params: dict[str, np.ndarray] | None = None,
    window: tuple[float, float] = (8.0, 10.0),
    keep: int = 0,
    noise: bool = True,
    extents: tuple[tuple[float, float], ...] = (),
    tell_applied: bool = False,
) -> FamilyResult:
    """N closed-loop runs vectorised with numpy, column i on rig i of `rigs` with noise seed
    seeds[i]: the controller and estimator of `cc` on the model `pc`, the disc on a rig that
    differs from it. `rig_sensor` (default: the model's) is the rig's sensor: noise (unless
    spec.noise_std_m overrides it), quantisation and delay; the estimator knows the model's
    delay only and is tuned to the model's noise (or the override), as in `simulate`.
    `gains` / `estimator_params` ({"accel_std", "bias_std"}: arrays) give each
    column its own gains and Kalman process noise (a tuner's population in one batch).
    Metrics are accumulated as the runs go, so a large family costs no (steps, N) arrays.
    noise=False: noise-free readings (quantised and delayed as the sensor does), with the
    estimator still tuned to the noise it expects. `extents`: time windows (t0, t1) over
    which the true x1's min and max and its crossings of the set point are kept
    (`x1_extents`, `x1_crossings`: a limit cycle against a slow approach, for the pre-arm
    check). The rigs' own driver bounds (`RigFamily.rig_u_min` / `rig_u_max`) clamp the
    command before the coil; tell_applied: the estimator and the controller are told the
    clamped input (`PPIController.tell_applied`), as a rig that reports it would allow.
    """
    from maglev_hil.control.estimators import KalmanEstimator
    from maglev_hil.control.ppi import PPIController

    given = spec or RunSpec()
    spec = given.resolved(pc, cc)
    p, env = pc.params, pc.envelope
    seeds = [int(s) for s in seeds]
    m = len(seeds)
    rigs = rigs.columns(m)
    period, sub = spec.period_s, spec.substeps
    assert (period is not None and sub is not None and spec.noise_std_m is not None
            and spec.x0 is not None), "resolved() fills every None in"
    sensor = rig_sensor or pc.sensor
    est = build_estimator(cc, pc, period, spec.noise_std_m)
    if estimator_params is not None:
        if not isinstance(est, KalmanEstimator):
            raise ValueError("estimator_params need the Kalman estimator")
        a_std = np.broadcast_to(np.asarray(estimator_params["accel_std"], float), (m,))
        b_std = np.broadcast_to(np.asarray(estimator_params["bias_std"], float), (m,))
        cache: dict[tuple[float, float], tuple[float, float, float]] = {}
        for pair in zip(a_std.tolist(), b_std.tolist(), strict=True):
            if pair not in cache:
                cache[pair] = KalmanEstimator(
                    period, p, spec.noise_std_m, pair[0], pair[1],
                    bias_rate_std=est.bias_rate_std, periodic_hz=est.periodic_hz,
                    periodic_std=cc.estimator.periodic_std).gain
        ks = np.array([cache[pair] for pair in zip(a_std.tolist(), b_std.tolist(),
                                                   strict=True)])
        est.gain = tuple(ks[:, j] for j in range(ks.shape[1]))
    if gains is None:
        ctrl0 = build_controller(cc, pc, period, spec.discretization)
    else:
        ctrl0 = PPIController(gains, period, p, spec.discretization,  # type: ignore[arg-type]
                              u_min=cc.u_min, u_max=cc.u_max, bumpless=cc.bumpless,
                              anti_windup=cc.anti_windup)  # type: ignore[arg-type]
    ctrl = BatchPPI(ctrl0, m)
    feed = _feeds_bias(cc, est) and spec.feedback != "true"
    true_fb = spec.feedback == "true"
    rk = rigs.constants(p)
    varying = "ramp" in rk or "sine" in rk or "pulse" in rk
    clamp = rigs.clamp()
    n = _steps(spec)
    sigma = sensor.noise_std_m if given.noise_std_m is None else given.noise_std_m
    noise_m = sigma * noise_matrix(seeds, n) if noise else np.zeros((n, m))
    q, delay = sensor.quantization_m, sensor.delay_samples
    x0 = spec.x0[0]
    band = 0.05 * abs(x0)
    w0, w1 = window
    x1 = np.full(m, x0)
    x2 = np.full(m, spec.x0[1])
    ue = np.zeros(m)
    u = np.zeros(m)
    diverged_at = np.full(m, np.nan)
    alive = np.ones(m, dtype=bool)
    held = None
    last_out = np.full(m, -1)
    energy = np.zeros(m)
    e_settle = np.zeros(m)
    prev_out = np.zeros(m, dtype=bool)
    s1 = np.zeros(m)
    s2 = np.zeros(m)
    n_win = 0
    over = np.zeros(m)
    side = -1.0 if x0 > 0 else 1.0
    x1_prev = x1.copy()
    f_prev = np.zeros(m)
    lag = rk["tau"] > 0.0
    force_k = rk["inv_ma"] * p.m_kg * np.asarray(rigs.m_scale, float)  # 1 / a_rig
    series: dict[str, np.ndarray] = ({k: np.empty((n, keep)) for k in ("x1", "y", "u")}
                                     if keep else {})
    ext = [(np.full(m, np.inf), np.full(m, -np.inf)) for _ in extents]
    crossings = [np.zeros(m, dtype=int) for _ in extents]
    for k in range(n):
        bad = alive & ~((np.abs(x1) <= env.x1_m) & (np.abs(x2) <= env.x2_mps))
        if bad.any():
            diverged_at[bad] = k * period
            alive &= ~bad
            x1 = np.where(alive, x1, 0.0)
            x2 = np.where(alive, x2, 0.0)
            ue = np.where(alive, ue, 0.0)
        y = x1 + noise_m[k]
        if q > 0.0:
            y = q * np.round(y / q)
        if delay:
            y, held = (y if held is None else held), y
        if k == 0:
            est.reset(y)
            xh, vh = y, 0.0 * y
        else:
            xh, vh = est.step(y, u)
        if true_fb:
            xh, vh = x1, x2
        u = applied_command(
            ctrl.update(xh, vh, est.d if feed and isinstance(est, KalmanEstimator) else None,
                        u if tell_applied and k else None),
            spec.command_resolution_v, p.u_min, p.u_max)
        # metrics, on the fly
        if k:
            energy += f_prev * (x1 - x1_prev)
            e_settle = np.where(prev_out, energy, e_settle)
        out = ~(np.abs(y) <= band)
        last_out = np.where(out, k, last_out)
        prev_out = out
        t = k * period
        if w0 <= t <= w1:
            s1 += y
            s2 += y * y
            n_win += 1
        np.maximum(over, side * x1, out=over)
        for (e0, e1), (lo, hi), cr in zip(extents, ext, crossings, strict=True):
            if e0 <= t <= e1:
                np.minimum(lo, x1, out=lo)
                np.maximum(hi, x1, out=hi)
                cr += (x1 > 0.0) != (x1_prev > 0.0)
        # the coil force (9) on the rig over this period: 1/(a d^4) times the effective input
        d = rk["gap0"] + rk["sign"] * x1
        d *= d
        ua = u if clamp is None else np.minimum(np.maximum(u, clamp[0]), clamp[1])
        f_prev = np.where(lag, ue, ua) * force_k / (d * d)
        x1_prev = x1
        if keep:
            series["x1"][k], series["y"][k], series["u"][k] = x1[:keep], y[:keep], u[:keep]
        if varying:
            x1, x2, ue = advance_rig(x1, x2, ue, ua, period, substeps=sub, t=t, **rk)
        else:
            x1, x2, ue = advance_rig(x1, x2, ue, ua, period, substeps=sub, **rk)
        if tell_applied:
            u = ua
    settled = last_out < n - 1
    settle_t = np.where(settled, (last_out + 1) * period, np.nan)
    e = np.where(settled, np.where(last_out >= 0, e_settle, 0.0), np.nan)
    if n_win:
        mean = s1 / n_win
        std = np.sqrt(np.maximum(s2 / n_win - mean * mean, 0.0))
    else:
        mean = std = np.full(m, np.nan)
    dv = np.isfinite(diverged_at)
    nanify = np.where(dv, np.nan, 1.0)
    if keep:
        series["t"] = np.arange(n) * period
    return FamilyResult(settle_t * nanify, mean * nanify, std * nanify, e * nanify,
                        over * nanify, np.abs(x1_prev) * nanify, diverged_at, series,
                        [(lo * nanify, hi * nanify) for lo, hi in ext], crossings)
