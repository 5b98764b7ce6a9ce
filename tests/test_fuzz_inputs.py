"""A property-based fuzz (hypothesis) of every config loader and of `simulate --from` (issue 17):
any numeric key set to nan, +-inf, 0, -1, +-1e+-300, a huge list or a wrong type is the
loader's one-line ConfigError (or, through the CLI, one line and exit status 2) within 1 s,
never another exception. The loaders run in process (a few hundred examples, a deadline);
the CLI cases are a handful of subprocesses. `python tools/fuzz_inputs.py` runs it longer and
prints the figures (cases tried, the slowest load, tracebacks).
"""

from __future__ import annotations

import copy
import functools
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_config_numbers import numeric_keys, put

from maglev_hil.config import (
    CONFIG_DIR,
    CONTROLLER_SCHEMA,
    DEFAULT_CONTROLLER,
    DEFAULT_PLANT,
    PLANT_SCHEMA,
    RIG_SCHEMA,
    ConfigError,
    load_controller,
    load_plant,
    load_rig_plant,
)
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.safety import DEFAULT_SAFETY, SAFETY_SCHEMA, check_safety_fits, load_safety

#: the issue's bound for loading and checking any config, on this process's CPU time: the wall
#: time of a shared 2-CPU machine is up to 3x that (measured), which is the machine's load
BOUND_S = 1.0
#: drawn examples per property: 100 in CI (its time); tools/fuzz_inputs.py sets more
EXAMPLES = int(os.environ.get("MAGLEV_FUZZ_EXAMPLES", "100"))
HOSTILE: list[Any] = [float("nan"), float("inf"), float("-inf"), 0, 0.0, -1, -1.0, 1e300,
                      -1e300, 1e-300, -1e-300, 10**29, [1.0] * 10_000, "abc", "1:30", None,
                      True, {"a": 1}, [], "1e300"]
RIG = CONFIG_DIR / "rigs" / "mismatched.yaml"


def _checked_plant(path: Path) -> Any:
    pc = load_plant(path)
    cc = load_controller(DEFAULT_CONTROLLER)
    build_estimator(cc, pc)
    build_controller(cc, pc)
    return pc


def _checked_controller(path: Path) -> Any:
    pc = load_plant(DEFAULT_PLANT)
    cc = load_controller(path)
    build_estimator(cc, pc)
    build_controller(cc, pc)
    return cc


def _checked_safety(path: Path) -> Any:
    sc = load_safety(path)
    check_safety_fits(sc, load_plant(DEFAULT_PLANT), 1e-3)
    return sc


#: loader name -> (shipped base file, the schema's numeric keys, load and check)
TARGETS: dict[str, tuple[Path, list[str], Callable[[Path], Any]]] = {
    "plant": (DEFAULT_PLANT, [k for k, _ in numeric_keys(PLANT_SCHEMA)], _checked_plant),
    "rig": (RIG, [k for k, _ in numeric_keys(RIG_SCHEMA)], load_rig_plant),
    "controller": (DEFAULT_CONTROLLER, [k for k, _ in numeric_keys(CONTROLLER_SCHEMA)],
                   _checked_controller),
    "safety": (DEFAULT_SAFETY, [k for k, _ in numeric_keys(SAFETY_SCHEMA)], _checked_safety),
}
CASES = [(name, key) for name, (_, keys, _) in TARGETS.items() for key in keys]

#: the figures of this run: cases tried, the slowest load, and anything not a ConfigError
FIGURES: dict[str, Any] = {"cases": 0, "slowest_s": 0.0, "slowest": "", "slowest_wall_s": 0.0,
                           "tracebacks": []}


def values() -> st.SearchStrategy[Any]:
    return st.one_of(st.sampled_from(HOSTILE),
                     st.floats(allow_nan=True, allow_infinity=True),
                     st.integers(min_value=-(10**29), max_value=10**29),
                     st.text(max_size=20), st.lists(st.floats(), max_size=5))


#: libyaml's emitter where PyYAML has it: writing a variant (one holds a list of 10,000
#: values) was most of a case's time with the pure-Python one; the loaders under test
#: still read it with their own loader
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


@functools.cache
def _base(path: Path) -> Any:
    """A shipped file, parsed once (each variant is a deep copy of it)."""
    return yaml.safe_load(path.read_text(encoding="utf-8")) or {}


def attempt(name: str, dotted: str, value: Any, d: Path) -> float:
    """Load one variant; records its time and anything other than a clean outcome; returns
    the CPU seconds it took."""
    base, _, load = TARGETS[name]
    data = put(copy.deepcopy(_base(base)), dotted, value)
    path = d / f"{name}.yaml"
    path.write_text(yaml.dump(data, Dumper=_DUMPER, width=1 << 20), encoding="utf-8")
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        load(path)
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(str(path)), str(exc)
    except Exception as exc:  # noqa: BLE001 - the fuzz's finding, reported
        FIGURES["tracebacks"].append(f"{name} {dotted}={value!r:.40}: {type(exc).__name__}: "
                                     f"{exc}")
    dt, wall = time.process_time() - c0, time.perf_counter() - t0
    FIGURES["cases"] += 1
    FIGURES["slowest_wall_s"] = max(FIGURES["slowest_wall_s"], wall)
    if dt > FIGURES["slowest_s"]:
        FIGURES["slowest_s"], FIGURES["slowest"] = dt, f"{name} {dotted}={value!r:.40}"
    return dt


@pytest.mark.parametrize("name, dotted", CASES, ids=[f"{n}:{k}" for n, k in CASES])
def test_every_numeric_key_against_the_hostile_values(tmp_path: Path, name: str, dotted: str):
    before = len(FIGURES["tracebacks"])
    slowest = max(attempt(name, dotted, value, tmp_path) for value in HOSTILE)
    assert FIGURES["tracebacks"][before:] == []
    assert slowest < BOUND_S


@settings(max_examples=EXAMPLES, deadline=2000, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(case=st.sampled_from(CASES), value=values())
def test_any_value_of_any_numeric_key_is_a_config_error_or_a_config(tmp_path: Path,
                                                                   case: tuple[str, str],
                                                                   value: Any):
    before = len(FIGURES["tracebacks"])
    assert attempt(*case, value, tmp_path) < BOUND_S
    assert FIGURES["tracebacks"][before:] == []


class _Recording:
    """What `simulate --from` reads of a recording: its kind and its stored run settings."""

    def __init__(self, kind: str, run: dict[str, Any]) -> None:
        self.kind, self.run = kind, run


STORED = ("mode", "feedback", "duration_s", "period_s", "discretization", "noise_std_m",
          "seed", "x0", "command_resolution_v")


@settings(max_examples=EXAMPLES, deadline=1000)
@given(kind=st.sampled_from(["simulate", "run"]), key=st.sampled_from(STORED),
       value=st.one_of(values(), st.lists(values(), max_size=4)))
def test_any_stored_setting_is_a_setting_or_one_line(kind: str, key: str, value: Any):
    """simulate --from's settings check (the CLI cases are in test_recording_hostile.py)."""
    from maglev_hil.commands.simulate import _checked_settings

    run = {"mode": "sampled", "duration_s": 0.05, "period_s": 1e-3, "seed": 0,
           "noise_std_given": True, key: value}
    c0 = time.process_time()
    try:
        out = _checked_settings(_Recording(kind, run))
    except Exception as exc:  # noqa: BLE001 - the fuzz's finding, reported
        FIGURES["tracebacks"].append(f"--from {key}={value!r:.40}: {type(exc).__name__}: {exc}")
        raise
    FIGURES["cases"] += 1
    assert time.process_time() - c0 < BOUND_S
    if isinstance(out, str):
        assert "\n" not in out and out.startswith("its stored --")
    else:  # what the command line would have accepted
        # a setting stored as None is not stored: the command line's default applies
        assert 0.0 < out.get("duration", 1.0) < float("inf") and out.get("seed", 0) >= 0
        seed = out.get("seed", 0)
        assert isinstance(seed, int) and not isinstance(seed, bool)
        x0 = out.get("x0", (0.0, 0.0))
        assert len(x0) == 2 and all(abs(v) < float("inf") for v in x0)
        assert out.get("noise_std", 0.0) >= 0.0 and out.get("period_s", 1.0) > 0.0


def test_the_fuzz_figures():
    """Printed with -s (and by tools/fuzz_inputs.py): the figures the issue asks for."""
    print(f"\nconfig fuzz: {FIGURES['cases']} cases, slowest {FIGURES['slowest_s']:.3f} s CPU "
          f"({FIGURES['slowest']}; slowest wall {FIGURES['slowest_wall_s']:.3f} s), "
          f"{len(FIGURES['tracebacks'])} tracebacks")
    assert FIGURES["tracebacks"] == []
