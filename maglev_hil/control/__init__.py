"""The controllers and estimators, and building them from configs.

`build_controller` / `build_estimator` turn the validated config dataclasses into the
runtime objects the loop and the simulator share (config sits below control: it knows
nothing of them).
"""

from __future__ import annotations

import math

from maglev_hil.config import ConfigError, ControllerConfig, PlantConfig
from maglev_hil.control.estimators import Estimator, make_estimator
from maglev_hil.control.ppi import PPIController

__all__ = ["build_controller", "build_estimator"]


def build_controller(
    cc: ControllerConfig,
    pc: PlantConfig,
    period_s: float | None = None,
    discretization: str | None = None,
    estimator: Estimator | None = None,
) -> PPIController:
    """The discrete controller of a config; period and discretization may be overridden.

    With `estimator.feed_bias` in the config and an `estimator` that estimates an
    acceleration bias (the Kalman filter), the implicit law's prediction takes that bias at
    every update: the offset mechanism of docs/control-study.md. ConfigError (one line) when
    the controller's output clamp, each bound defaulting to the plant's input bound, is
    empty: each config can be valid alone and the pair not."""
    lo = pc.params.u_min if cc.u_min is None else cc.u_min
    hi = pc.params.u_max if cc.u_max is None else cc.u_max
    if not lo < hi:
        raise ConfigError(f"controller output.u_min / u_max with the plant's input bounds: "
                          f"[{lo:g}, {hi:g}] V is empty (u_min must be < u_max)")
    ctrl = PPIController(
        cc.gains,
        period_s or cc.period_s,
        pc.params,
        discretization or cc.discretization,  # type: ignore[arg-type]
        u_min=cc.u_min,
        u_max=cc.u_max,
        bumpless=cc.bumpless,
        anti_windup=cc.anti_windup,  # type: ignore[arg-type]
    )
    if cc.estimator.feed_bias and estimator is not None and hasattr(estimator, "d"):
        ctrl.bias_source = estimator
    return ctrl


def build_estimator(
    cc: ControllerConfig,
    pc: PlantConfig,
    period_s: float | None = None,
    noise_std_m: float | None = None,
) -> Estimator:
    """The velocity estimator of a config, tuned to the sensor noise it will see, quantisation
    included (and, for the Kalman filter, aware of the sensor delay the plant config
    declares)."""
    e = cc.estimator
    sigma = pc.sensor.noise_std_m if noise_std_m is None else noise_std_m
    # a quantiser's error is measurement noise too (uniform, q^2 / 12): a filter told a
    # noise-free, quantised sensor is exact would chase its steps
    sigma = math.hypot(sigma, pc.sensor.quantization_m / math.sqrt(12.0))
    opts = {"tau_s": e.tau_s} if e.kind == "dirty" else {
        "accel_std": e.accel_std, "bias_std": e.bias_std,
        "delay_samples": pc.sensor.delay_samples,
        "bias_rate_std": e.bias_rate_std if e.bias_model == "ramp" else 0.0,
        "periodic_hz": e.periodic_hz, "periodic_std": e.periodic_std}
    try:
        return make_estimator(e.kind, period_s or cc.period_s, pc.params, sigma, **opts)
    except ValueError as exc:  # no finite filter for these numbers: the config's one line
        raise ConfigError(f"{cc.source}: estimator: {exc}") from None
