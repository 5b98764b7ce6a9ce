"""Config loading: the shipped YAMLs give the paper's numbers; every bad config is one clear line.

Bad configs are variants of the shipped files (yaml.safe_load, modify, yaml.safe_dump into
tmp_path), so each case differs from a known-good file in exactly one place.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from maglev_hil.config import (
    CONFIG_DIR,
    DEFAULT_CONTROLLER,
    DEFAULT_PLANT,
    ConfigError,
    load_controller,
    load_plant,
)
from maglev_hil.control import build_controller, build_estimator
from maglev_hil.control.estimators import DirtyDerivative, KalmanEstimator
from maglev_hil.control.ppi import PPIController
from maglev_hil.plant import PlantParams, hold_input, input_gain

CONTROLLERS = CONFIG_DIR / "controllers"
SHIPPED = {
    "plant": DEFAULT_PLANT,
    "ft_ppi_sim": CONTROLLERS / "ft_ppi_sim.yaml",
    "ft_ppi_experiment": CONTROLLERS / "ft_ppi_experiment.yaml",
    "ppi": CONTROLLERS / "ppi.yaml",
}
LOADERS: dict[str, Callable[[Path], Any]] = {
    "plant": load_plant,
    "ft_ppi_sim": load_controller,
    "ft_ppi_experiment": load_controller,
    "ppi": load_controller,
}


def shipped(name: str) -> dict:
    return yaml.safe_load(SHIPPED[name].read_text(encoding="utf-8"))


def variant(tmp_path: Path, name: str, mutate: Callable[[dict], None]) -> Path:
    """A copy of shipped config `name` with `mutate` applied, written to tmp_path."""
    data = copy.deepcopy(shipped(name))
    mutate(data)
    path = tmp_path / f"{name}_variant.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def set_(dotted: str, value: Any) -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        *parents, leaf = dotted.split(".")
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = value

    return mutate


def del_(dotted: str) -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        *parents, leaf = dotted.split(".")
        for p in parents:
            d = d[p]
        del d[leaf]

    return mutate


def both(*fs: Callable[[dict], None]) -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        for f in fs:
            f(d)

    return mutate


def assert_one_line(err: ConfigError, path: Path, key: str | None) -> str:
    msg = str(err)
    assert msg, "empty error message"
    assert "\n" not in msg and "\r" not in msg, f"message is not one line: {msg!r}"
    assert "Traceback" not in msg
    assert str(path) in msg, f"message does not name the file: {msg!r}"
    if key is not None:
        assert key in msg, f"message does not name the key {key!r}: {msg!r}"
    return msg


# -- the shipped configs -----------------------------------------------------------------------
def test_shipped_plant_is_table_one():
    pc = load_plant(DEFAULT_PLANT)
    p = pc.params
    assert p.m_kg == 0.12
    assert p.mu == 4.5
    assert p.g0_mps2 == 9.80665
    assert p.a == 21127.0
    assert p.b_m == 0.056464
    assert p.xi_star_m == 0.03
    assert p.gap_sign == "paper"
    assert (p.u_min, p.u_max) == (-10.0, 10.0)
    assert pc.x0 == (-5.0e-3, 0.0)
    assert pc.sensor.noise_std_m == 4.32e-6  # NOTES.md reading (b)
    assert pc.sensor.quantization_m == 0.0 and pc.sensor.delay_samples == 0
    assert (pc.envelope.x1_m, pc.envelope.x2_mps) == (0.01, 5.0)
    assert pc.source == str(DEFAULT_PLANT)
    # the file and the dataclass defaults agree, and the derived numbers are the paper's (12)
    assert p == PlantParams()
    assert input_gain(p) == pytest.approx(804.19, abs=0.01)
    assert hold_input(p) == pytest.approx(0.01219, abs=1e-5)


@pytest.mark.parametrize(
    "name, k1, k2, k3, alpha",
    [
        ("ft_ppi_sim", 12.6, 16.0, 180.0, 0.75),  # (13)
        ("ppi", 40.0, 18.0, 180.0, 1.0),  # (14)
        ("ft_ppi_experiment", 12.65, 3.45, 8.35, 0.75),  # (15)
    ],
)
def test_shipped_controllers_have_the_papers_gains(name, k1, k2, k3, alpha):
    cc = load_controller(SHIPPED[name])
    g = cc.gains
    assert (g.k1, g.k2, g.k3, g.alpha) == (k1, k2, k3, alpha)
    assert all(isinstance(v, float) for v in (g.k1, g.k2, g.k3, g.alpha))
    assert cc.name == name
    assert cc.period_s == 1e-3
    assert cc.discretization == "implicit"
    assert cc.bumpless is False
    assert cc.estimator.kind == "kalman"
    assert cc.source == str(SHIPPED[name])


def test_default_controller_is_the_tuned_p_ppi_one():
    # issue 15: both tuned laws hold rigs of both gap signs; ppi_tuned also a 20 V/s slew
    # limit, a noise-free quantised sensor and a stalling host (docs/control-study.md)
    assert CONTROLLERS / "ppi_tuned.yaml" == DEFAULT_CONTROLLER


@pytest.mark.parametrize("name", ["ft_ppi_sim", "ft_ppi_experiment", "ppi"])
def test_shipped_configs_build_runtime_objects(name):
    pc = load_plant(DEFAULT_PLANT)
    cc = load_controller(SHIPPED[name])
    assert isinstance(build_controller(cc, pc), PPIController)
    assert isinstance(build_estimator(cc, pc), KalmanEstimator)


# -- good variants: what the validator must accept ------------------------------------------
def test_int_where_float_expected_is_accepted_as_float(tmp_path):
    path = variant(tmp_path, "ppi", set_("gains", {"k1": 40, "k2": 18, "k3": 180}))
    g = load_controller(path).gains
    assert (g.k1, g.k2, g.k3) == (40.0, 18.0, 180.0)
    assert all(type(v) is float for v in (g.k1, g.k2, g.k3))


@pytest.mark.parametrize("alpha", [0.6667, 0.7, 0.75, 1.0])
def test_alpha_inside_the_interval_is_accepted(tmp_path, alpha):
    # 0.6667 > 2/3 = 0.66666..., so it lies inside (2/3, 1]
    path = variant(tmp_path, "ft_ppi_sim", set_("alpha", alpha))
    assert load_controller(path).gains.alpha == alpha


def test_ppi_with_explicit_alpha_one_is_accepted(tmp_path):
    path = variant(tmp_path, "ppi", set_("alpha", 1.0))
    assert load_controller(path).gains.alpha == 1.0


def test_minimal_controller_gets_the_documented_defaults(tmp_path):
    path = tmp_path / "minimal.yaml"
    path.write_text("name: m\nlaw: ft_ppi\nalpha: 0.75\ngains: {k1: 1.0, k2: 2.0, k3: 3.0}\n")
    cc = load_controller(path)
    assert cc.period_s == 1e-3 and cc.discretization == "implicit"
    assert cc.u_min is None and cc.u_max is None and cc.bumpless is False
    assert (cc.estimator.kind, cc.estimator.tau_s) == ("kalman", 0.003)


def test_dirty_estimator_config_builds_a_dirty_derivative(tmp_path):
    path = variant(tmp_path, "ppi", set_("estimator", {"kind": "dirty", "tau_s": 0.002}))
    cc = load_controller(path)
    est = build_estimator(cc, load_plant(DEFAULT_PLANT))
    assert isinstance(est, DirtyDerivative) and est.tau_s == 0.002


# -- bad variants: ConfigError, one line, file and (dotted) key named ---------------------------
PLANT_BAD = [
    # unknown keys
    ("unknown-top", set_("sensors", {}), "sensors"),
    ("unknown-nested", set_("model.c", 1.0), "model.c"),
    ("unknown-nested-envelope", set_("envelope.x3", 1.0), "envelope.x3"),
    # missing keys
    ("missing-model.a", del_("model.a"), "model.a"),
    ("missing-model.m_kg", del_("model.m_kg"), "model.m_kg"),
    ("missing-xi_star", del_("xi_star_m"), "xi_star_m"),
    ("missing-model", del_("model"), "model.m_kg"),
    # wrong types
    ("string-float", set_("model.m_kg", "0.12"), "model.m_kg"),
    ("bool-float", set_("model.mu", True), "model.mu"),
    ("list-float", set_("sensor.noise_std_m", [4.32e-6]), "sensor.noise_std_m"),
    ("float-int", set_("sensor.delay_samples", 0.5), "sensor.delay_samples"),
    ("bool-int", set_("sensor.delay_samples", True), "sensor.delay_samples"),
    ("null-float", set_("model.a", None), "model.a"),
    ("scalar-section", set_("model", 3.0), "model"),
    ("list-section", set_("envelope", [0.01, 5.0]), "envelope"),
    ("inf", set_("model.mu", math.inf), "model.mu"),
    ("nan", set_("initial_state.x2_mps", math.nan), "initial_state.x2_mps"),
    # out of range
    ("negative-mass", set_("model.m_kg", -0.12), "model.m_kg"),
    ("zero-a", set_("model.a", 0.0), "model.a"),
    ("negative-noise", set_("sensor.noise_std_m", -1e-6), "sensor.noise_std_m"),
    ("delay-2", set_("sensor.delay_samples", 2), "sensor.delay_samples"),
    ("bad-enum", set_("model.gap_sign", "repelling"), "model.gap_sign"),
    ("u-bounds", set_("input.u_min", 10.0), "input.u_max"),
    # xi* >= b: the gap at the set point would not be positive
    ("xi-equals-b", set_("xi_star_m", 0.056464), "xi_star_m"),
    ("xi-above-b", set_("xi_star_m", 0.06), "xi_star_m"),
    # envelope / initial state inconsistencies
    ("envelope-beyond-gap", set_("envelope.x1_m", 0.03), "envelope.x1_m"),
    ("envelope-zero", set_("envelope.x1_m", 0.0), "envelope.x1_m"),
    ("envelope-v-negative", set_("envelope.x2_mps", -1.0), "envelope.x2_mps"),
    ("x0-on-envelope", set_("initial_state.x1_m", 0.01), "initial_state.x1_m"),
    ("x0-outside-envelope", set_("initial_state.x1_m", -0.02), "initial_state.x1_m"),
    # BUG (config.py load_plant): x2 of the initial state is never checked against
    # envelope.x2_mps, so this loads, and the run then "diverges" before its first sample
    # (the CLI crashes with a traceback, see test_cli_simulate.py).
    ("v0-outside-envelope", set_("initial_state.x2_mps", 6.0), "initial_state.x2_mps"),
]

CONTROLLER_BAD = [
    # unknown keys
    ("ft_ppi_sim", "unknown-top", set_("gain", {"k1": 1.0}), "gain"),
    ("ft_ppi_sim", "unknown-gain", set_("gains.k4", 1.0), "gains.k4"),
    ("ppi", "unknown-estimator", set_("estimator.tau", 0.003), "estimator.tau"),
    # missing keys
    ("ft_ppi_sim", "missing-k2", del_("gains.k2"), "gains.k2"),
    ("ppi", "missing-gains", del_("gains"), "gains.k1"),
    ("ppi", "missing-name", del_("name"), "name"),
    ("ppi", "missing-law", del_("law"), "law"),
    ("ft_ppi_sim", "missing-alpha-ft", del_("alpha"), "alpha"),
    # wrong types
    ("ft_ppi_sim", "string-gain", set_("gains.k1", "12.6"), "gains.k1"),
    ("ft_ppi_sim", "bool-gain", set_("gains.k2", True), "gains.k2"),
    ("ft_ppi_sim", "list-gain", set_("gains.k3", [180.0]), "gains.k3"),
    ("ft_ppi_sim", "string-alpha", set_("alpha", "0.75"), "alpha"),
    ("ft_ppi_sim", "null-alpha", set_("alpha", None), "alpha"),
    ("ppi", "bool-period", set_("period_s", True), "period_s"),
    ("ppi", "int-bool", set_("bumpless", 1), "bumpless"),
    ("ppi", "list-gains", set_("gains", [40.0, 18.0, 180.0]), "gains"),
    ("ppi", "number-name", set_("name", 3), "name"),
    # alpha outside (2/3, 1]
    ("ft_ppi_sim", "alpha-0.6", set_("alpha", 0.6), "alpha"),
    ("ft_ppi_sim", "alpha-2/3", set_("alpha", 2.0 / 3.0), "alpha"),
    ("ft_ppi_sim", "alpha-0.6666", set_("alpha", 0.6666), "alpha"),
    ("ft_ppi_sim", "alpha-1.2", set_("alpha", 1.2), "alpha"),
    ("ft_ppi_sim", "alpha-negative", set_("alpha", -0.75), "alpha"),
    ("ppi", "alpha-for-ppi", set_("alpha", 0.75), "alpha"),
    ("ppi", "alpha-for-ppi-0.9", set_("alpha", 0.9), "alpha"),
    # gains and period
    ("ft_ppi_sim", "negative-k1", set_("gains.k1", -12.6), "gains.k1"),
    ("ft_ppi_sim", "zero-k3", set_("gains.k3", 0.0), "gains.k3"),
    ("ppi", "zero-k2", set_("gains.k2", 0), "gains.k2"),
    ("ppi", "zero-period", set_("period_s", 0.0), "period_s"),
    ("ppi", "negative-period", set_("period_s", -1e-3), "period_s"),
    ("ppi", "inf-gain", set_("gains.k1", math.inf), "gains.k1"),
    # enums and other checks
    ("ppi", "tustin", set_("discretization", "tustin"), "discretization"),
    ("ppi", "bad-law", set_("law", "pid"), "law"),
    ("ppi", "bad-estimator", set_("estimator.kind", "luenberger"), "estimator.kind"),
    ("ppi", "negative-tau", set_("estimator.tau_s", -0.003), "estimator.tau_s"),
    ("ppi", "zero-accel-std", set_("estimator.accel_std", 0.0), "estimator.accel_std"),
    ("ppi", "output-bounds", set_("output", {"u_min": 1.0, "u_max": -1.0}), "output.u_max"),
    ("ppi", "output-string", set_("output.u_min", "low"), "output.u_min"),
]


@pytest.mark.parametrize(
    "mutate, key", [c[1:] for c in PLANT_BAD], ids=[c[0] for c in PLANT_BAD]
)
def test_bad_plant_config(tmp_path, mutate, key):
    path = variant(tmp_path, "plant", mutate)
    with pytest.raises(ConfigError) as exc:
        load_plant(path)
    assert_one_line(exc.value, path, key)


@pytest.mark.parametrize(
    "base, mutate, key",
    [(c[0], *c[2:]) for c in CONTROLLER_BAD],
    ids=[c[1] for c in CONTROLLER_BAD],
)
def test_bad_controller_config(tmp_path, base, mutate, key):
    path = variant(tmp_path, base, mutate)
    with pytest.raises(ConfigError) as exc:
        load_controller(path)
    assert_one_line(exc.value, path, key)


def test_unknown_key_message_lists_the_expected_keys(tmp_path):
    path = variant(tmp_path, "ft_ppi_sim", set_("gains.k4", 1.0))
    with pytest.raises(ConfigError) as exc:
        load_controller(path)
    msg = assert_one_line(exc.value, path, "gains.k4")
    assert "unknown key" in msg and all(k in msg for k in ("k1", "k2", "k3"))


@pytest.mark.parametrize("loader", [load_plant, load_controller], ids=["plant", "controller"])
def test_non_string_keys_are_a_config_error(tmp_path, loader):
    # BUG (config.py _validate, `unknown = sorted(...)`): sorting the unknown keys raises
    # TypeError when they mix ints and strings, so a YAML such as "1: 2 / foo: 3" escapes as
    # a TypeError (a traceback in the CLI) instead of a ConfigError.
    path = tmp_path / "keys.yaml"
    path.write_text("1: 2\nfoo: 3\n", encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        loader(path)
    assert_one_line(exc.value, path, None)


# -- file-level errors: syntax, missing, empty, not a mapping -------------------------------
FILE_BAD = [
    ("syntax-error", "name: [unclosed\nlaw: ppi\n", None),
    ("syntax-tab", "model:\n\tm_kg: 0.12\n", None),
    ("bad-mapping", "a: b: c\n", None),
    ("empty", "", "top level"),
    ("only-comment", "# nothing here\n", "top level"),
    ("top-level-list", "- 1\n- 2\n", "top level"),
    ("top-level-scalar", "42\n", "top level"),
]


@pytest.mark.parametrize("loader", [load_plant, load_controller], ids=["plant", "controller"])
@pytest.mark.parametrize(
    "text, key", [c[1:] for c in FILE_BAD], ids=[c[0] for c in FILE_BAD]
)
def test_bad_file(tmp_path, loader, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        loader(path)
    assert_one_line(exc.value, path, key)


def test_syntax_error_names_the_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: ppi\nlaw: ppi\ngains: {k1: 40.0, k2: 18.0, k3: 180.0\n")
    with pytest.raises(ConfigError) as exc:
        load_controller(path)
    assert "line " in assert_one_line(exc.value, path, None)


@pytest.mark.parametrize("loader", [load_plant, load_controller], ids=["plant", "controller"])
def test_missing_file(tmp_path, loader):
    path = tmp_path / "does_not_exist.yaml"
    with pytest.raises(ConfigError) as exc:
        loader(path)
    assert_one_line(exc.value, path, None)


@pytest.mark.parametrize("loader", [load_plant, load_controller], ids=["plant", "controller"])
def test_directory_instead_of_file(tmp_path, loader):
    with pytest.raises(ConfigError) as exc:
        loader(tmp_path)
    assert_one_line(exc.value, tmp_path, None)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_file_round_trips_through_the_variant_writer(tmp_path, name):
    # guards the helper: an unmodified dump of a shipped file must load to the same config
    path = variant(tmp_path, name, lambda d: None)
    a, b = LOADERS[name](path), LOADERS[name](SHIPPED[name])
    assert a.__class__ is b.__class__
    assert {k: v for k, v in vars(a).items() if k != "source"} == {
        k: v for k, v in vars(b).items() if k != "source"
    }


@pytest.mark.parametrize("loader", [load_plant, load_controller])
def test_binary_file_is_one_line(tmp_path, loader):
    p = tmp_path / "binary.yaml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError) as info:
        loader(p)
    assert str(p) in str(info.value) and "UTF-8" in str(info.value)
    assert "\n" not in str(info.value)
