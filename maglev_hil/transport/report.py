"""What a transport tells the main job, so that nothing outside a backend reads its options or
branches on its type: `LinkTraits` before the run (what the link does to it), the
`TransportReport` after it (the summary's `rig` and run settings, a modelled rig's record,
the final truth), in the same keys on every backend.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from firmware_protocol import WATCHDOG_DEFAULT_MS, RigState
from maglev_hil.rig_faults import fault_names

#: The keys of the summary's `rig` object, the same on every transport (docs/json-summary.md):
#: what a backend does not know is None.
RIG_SUMMARY_KEYS = ("protocol", "state", "faults", "fault_names", "watchdog_ms", "watchdog",
                    "watchdog_trips", "watchdog_trip_s", "host_stalls", "missed_commands",
                    "frames", "cycles", "status")


def rig_summary(**fields: Any) -> dict[str, Any]:
    """The `rig` object of a run's summary: RIG_SUMMARY_KEYS in order, None where not given;
    `state` as its name in lower case and `fault_names` from `faults` (firmware_protocol's
    RigState and Fault)."""
    unknown = set(fields) - set(RIG_SUMMARY_KEYS)
    if unknown:
        raise ValueError(f"not rig summary keys: {sorted(unknown)}")
    out = dict.fromkeys(RIG_SUMMARY_KEYS)
    out.update(fields)
    state = out["state"]
    if state is not None and not isinstance(state, str):
        out["state"] = (RigState(state).name.lower() if state in set(RigState)
                        else f"unknown ({state})")
    faults = out["faults"]
    if faults is not None:
        out["fault_names"] = fault_names(faults)
    return out


@dataclass(frozen=True)
class LinkTraits:
    """What a link does to a run, fixed when the backend is built: what the main job sizes
    its checks by and what the loop tells the estimator.

    free_run: the backend steps its plant one period per read, as fast as it goes (virtual);
    watchdog_s: the rig's command watchdog as the host knows it (SPEC.md §5: 5 ms unless
    set); command_resolution_v: the step in which the link carries a coil voltage (0.0:
    exactly, as a float); command_limits_v: the rig driver's bounds, which clamp an enabled
    command; noise_std_m: the sensor noise the samples carry where the backend sets it (a
    virtual rig's --noise-std), None: the plant config's; carried: a voltage as the link
    delivers it (the codec's encoding read back on a wire).
    """

    free_run: bool = False
    watchdog_s: float = WATCHDOG_DEFAULT_MS * 1e-3
    command_resolution_v: float = 0.0
    command_limits_v: tuple[float, float] = (-math.inf, math.inf)
    noise_std_m: float | None = None
    carried: Callable[[float], float] = float

    def applied_voltage(self, upper_v: float) -> float:
        """The voltage the rig's upper coil gets for an enabled command of `upper_v`: as the
        link carries it, clamped to `command_limits_v`; a NaN drives 0 V. What the loop tells
        the estimator, so that the rounding is not an unexplained acceleration to it."""
        v = self.carried(upper_v)
        if v != v:
            return 0.0
        lo, hi = self.command_limits_v
        return hi if v > hi else (lo if v < lo else v)


@dataclass(frozen=True)
class TransportReport:
    """The backend's side of a run, read once it is over (and after `close`).

    rig: the summary's `rig` object (`rig_summary`), None where the backend knows no rig;
    settings: the run settings the backend decided, the same keys on every backend
    (`SETTING_KEYS`; None where it has none); arrays: whole-run arrays for the log (a
    modelled rig's own record, `rig_*`; empty on a wire, and unless asked for); truth: the
    plant's true state at the newest frame where the backend models it; warnings: the lines
    arming produced.
    """

    rig: dict[str, Any] | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, Any] = field(default_factory=dict)
    truth: tuple[float, float] | None = None
    warnings: tuple[str, ...] = ()


#: The keys of `TransportReport.settings` (the summary's `run` takes them).
SETTING_KEYS = ("seed", "noise_std_m", "free_run", "model_latency")


def settings(**given: Any) -> dict[str, Any]:
    """`TransportReport.settings`: SETTING_KEYS in order, None where not given."""
    unknown = set(given) - set(SETTING_KEYS)
    if unknown:
        raise ValueError(f"not transport settings: {sorted(unknown)}")
    return {k: given.get(k) for k in SETTING_KEYS}
