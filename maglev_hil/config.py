"""YAML configs -> frozen, validated dataclasses.

A config error is one line that names the file and the key (``ConfigError``); the CLI prints it
and exits with EXIT_BAD_INPUT. Unknown keys are errors too: a typo in a gain must not silently
fall back to a default.

No file can hang or crash the loader (`read_yaml`): only regular files are opened (a FIFO, a
device or a directory is refused before it is read), at most MAX_CONFIG_BYTES are read, and the
YAML is composed under bounds: no aliases (``*name``; anchors alone are harmless), at most
MAX_DEPTH levels of nesting, integers of at most MAX_INT_DIGITS digits, no float literal that
overflows, no invalid timestamp, no duplicate key in a mapping. Messages quote at most
MAX_QUOTE characters of a value.
"""

from __future__ import annotations

import math
import os
import re
import reprlib
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer, ComposerError
from yaml.constructor import SafeConstructor
from yaml.events import AliasEvent
from yaml.nodes import MappingNode, Node, ScalarNode

from maglev_hil.plant import PlantParams

#: The packaged configs (the repository's top-level configs/ is a link to this folder), one
#: folder per kind: plant, controllers, safety, rigs, studies.
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
_SUFFIXES = (".yaml", ".yml")
_KIND_NAMES = {"controllers": "controller", "rigs": "rig", "studies": "study"}  # singulars


class ConfigError(ValueError):
    """A bad config: the message is one line naming the file and the key."""


def packaged_names(kind: str) -> list[str]:
    """The names of the packaged configs of one kind (the files of CONFIG_DIR/kind)."""
    return sorted(p.stem for p in (CONFIG_DIR / kind).glob("*.yaml"))


def resolve_config(value: str | Path, *kinds: str) -> Path:
    """The file a config option names, so that the packaged configs work from any directory.

    A value that is an existing file, or looks like a path (a directory separator, or a .yaml
    / .yml suffix), is that path (a missing one is the loader's one-line error, naming it).
    A bare name is the packaged config of that name, looked for in `kinds` (folders of
    CONFIG_DIR) in order; an unknown name is a ConfigError listing the packaged names.
    """
    text = str(value)
    path = Path(value)
    if path.is_file() or "/" in text or os.sep in text or path.suffix in _SUFFIXES:
        return path
    for kind in kinds:
        packaged = CONFIG_DIR / kind / f"{text}.yaml"
        if packaged.is_file():
            return packaged
    names = ", ".join(n for kind in kinds for n in packaged_names(kind))
    what = " or ".join(_KIND_NAMES.get(kind, kind) for kind in kinds)
    raise ConfigError(f"{quote(text)}: no such file, and no packaged {what} config of that "
                      f"name (packaged: {names}; or give a path)")


# -- reading: bounded in size, time and memory ---------------------------------------------------
MAX_CONFIG_BYTES = 256 * 1024  # the shipped configs are ~1-2 KiB
MAX_DEPTH = 32  # levels of nodes, the top-level mapping being 1 (a config needs 3)
MAX_INT_DIGITS = 30  # characters of an integer literal (sign and underscores not counted)
MAX_QUOTE = 40  # characters of a value quoted in a message

_TAG_INT = "tag:yaml.org,2002:int"
_TAG_FLOAT = "tag:yaml.org,2002:float"
_TAG_TIMESTAMP = "tag:yaml.org,2002:timestamp"
_TAG_MERGE = "tag:yaml.org,2002:merge"

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = _repr.maxlong = MAX_QUOTE
_repr.maxlevel, _repr.maxlist, _repr.maxtuple, _repr.maxdict, _repr.maxset = 2, 4, 4, 4, 4


def quote(value: Any) -> str:
    """A bounded one-line repr of `value`: at most MAX_QUOTE characters, whatever its size."""
    s = _repr.repr(value)
    return s if len(s) <= MAX_QUOTE else s[: MAX_QUOTE - 3] + "..."


def _key_text(key: Any) -> str:
    """A mapping key as a message shows it: plain if a short printable string, else quoted."""
    if isinstance(key, str) and len(key) <= MAX_QUOTE and key.isprintable():
        return key
    return quote(key)


# libyaml's parser when PyYAML has it (events at C speed), with the composer in Python always,
# so that every node passes the bounds; the pure-Python SafeLoader otherwise
_LOADER_BASES: tuple[type[Any], ...] = ((Composer, yaml.CSafeLoader) if yaml.__with_libyaml__
                                        else (yaml.SafeLoader,))


# YAML 1.1's int and float patterns without their base-60 forms: YAML 1.2 reads `1:30` as
# the string it looks like, 1.1 as 90 (a mass typed as a time must not become 90 kg)
_INT_12 = re.compile(r"^(?:[-+]?0b[0-1_]+|[-+]?0[0-7_]+|[-+]?(?:0|[1-9][0-9_]*)"
                     r"|[-+]?0x[0-9a-fA-F_]+)$")
_FLOAT_12 = re.compile(r"^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+][0-9]+)?"
                       r"|\.[0-9][0-9_]*(?:[eE][-+][0-9]+)?|[-+]?\.(?:inf|Inf|INF)"
                       r"|\.(?:nan|NaN|NAN))$")


class _BoundedLoader(*_LOADER_BASES):  # type: ignore[misc]
    """yaml's safe loader, composing under the bounds of this module's docstring, with the
    1.2-style number resolvers (no sexagesimal `1:30`); every other resolver is yaml's."""

    yaml_implicit_resolvers = {
        first: [(tag, _INT_12 if tag == _TAG_INT else _FLOAT_12 if tag == _TAG_FLOAT else rx)
                for tag, rx in resolvers]
        for first, resolvers in _LOADER_BASES[-1].yaml_implicit_resolvers.items()}

    def __init__(self, stream: str) -> None:
        _LOADER_BASES[-1].__init__(self, stream)
        Composer.__init__(self)
        self._path: list[Any] = []  # the index of each node being composed (key node / int)

    def _dotted(self, last: Any = None) -> str:
        parts = []
        for index in [*self._path, last]:
            if isinstance(index, ScalarNode):
                parts.append(_key_text(index.value))
            elif isinstance(index, int):
                parts.append(f"[{index}]")
        dotted = ".".join(parts).replace(".[", "[")
        return dotted if len(dotted) <= 2 * MAX_QUOTE else dotted[: 2 * MAX_QUOTE - 3] + "..."

    def _refuse(self, problem: str, mark: Any, last: Any = None) -> ComposerError:
        where = self._dotted(last)
        return ComposerError(None, None, f"{where}: {problem}" if where else problem, mark)

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        if self.check_event(AliasEvent):
            raise self._refuse("YAML aliases (*name) are not allowed in a config file",
                               self.peek_event().start_mark, index)
        if len(self._path) >= MAX_DEPTH:
            raise self._refuse(f"nested deeper than {MAX_DEPTH} levels",
                               self.peek_event().start_mark, index)
        self._path.append(index)
        try:
            node = super().compose_node(parent, index)
            if isinstance(node, ScalarNode):
                self._check_scalar(node)
            return node
        finally:
            self._path.pop()

    def _check_scalar(self, node: ScalarNode) -> None:
        text = node.value
        if node.tag == _TAG_INT:
            digits = len(text.lstrip("+-").replace("_", ""))
            if digits > MAX_INT_DIGITS:
                raise self._refuse(f"integer of {digits} digits (at most {MAX_INT_DIGITS})",
                                   node.start_mark)
        elif node.tag == _TAG_FLOAT:
            value = SafeConstructor.construct_yaml_float(self, node)
            if math.isinf(value) and ".inf" not in text.lower():
                raise self._refuse(f"number {quote(text)} is too large for a float",
                                   node.start_mark)
        elif node.tag == _TAG_TIMESTAMP:
            try:
                SafeConstructor.construct_yaml_timestamp(self, node)
            except ValueError as exc:
                raise self._refuse(f"invalid date {quote(text)} ({exc})",
                                   node.start_mark) from None

    def compose_mapping_node(self, anchor: str | None) -> MappingNode:
        node = super().compose_mapping_node(anchor)
        first_line: dict[tuple[str, str], int] = {}
        for key, _ in node.value:
            if not isinstance(key, ScalarNode) or key.tag == _TAG_MERGE:
                continue
            ident = (key.tag, key.value)
            if ident in first_line:
                raise self._refuse(f"duplicate key (first on line {first_line[ident] + 1})",
                                   key.start_mark, key)
            first_line[ident] = key.start_mark.line
        return node


_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
               (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
               (stat.S_ISSOCK, "a socket"))


def _not_regular(p: Path, mode: int) -> ConfigError:
    kind = next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")
    return ConfigError(f"{p}: is {kind}, not a config file")


def _read_bytes(p: Path) -> bytes:
    """The file's bytes; refuses anything but a regular file of at most MAX_CONFIG_BYTES."""
    too_big = f"larger than the {MAX_CONFIG_BYTES // 1024} KiB a config file may have"
    try:
        st = os.stat(p)  # before opening: opening a FIFO or a device may block or act
        if not stat.S_ISREG(st.st_mode):
            raise _not_regular(p, st.st_mode)
        if st.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{p}: {st.st_size} bytes, {too_big}")
        flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0)
        fd = os.open(p, flags | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())  # the file opened may not be the one checked
            if not stat.S_ISREG(st.st_mode):
                raise _not_regular(p, st.st_mode)
            data = f.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such config file") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or type(exc).__name__}") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: {too_big}")
    return data


def read_yaml(path: str | Path) -> Any:
    """The YAML document of a config file, under the bounds of this module's docstring.

    Every problem with the file (missing, not a regular file, too large, not UTF-8, bad or
    hostile YAML) is a ConfigError of one line naming the file, the line and, where known,
    the dotted key.
    """
    p = Path(path)
    try:
        text = _read_bytes(p).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    try:
        return yaml.load(text, Loader=_BoundedLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"line {mark.line + 1}: " if mark is not None else ""
        problem = " ".join(str(getattr(exc, "problem", None) or "invalid YAML").split())
        if len(problem) > 4 * MAX_QUOTE:
            problem = problem[: 4 * MAX_QUOTE - 3] + "..."
        raise ConfigError(f"{p}: {at}{problem}") from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        # a constructor's own failure the bounds above did not foresee: still one line
        raise ConfigError(f"{p}: cannot read as YAML ({type(exc).__name__}: "
                          f"{quote(str(exc))})") from None


_YAML11_EXP_FLOAT = re.compile(r"[-+]?[0-9]+(\.[0-9]*)?[eE][-+]?[0-9]+")

# -- a tiny schema: key -> (type, check or None, default; REQUIRED if it must be given) -------
REQUIRED = object()
Check = Callable[[Any], str | None]


def positive(v: float) -> str | None:
    return None if v > 0.0 else "must be > 0"


def non_negative(v: float) -> str | None:
    return None if v >= 0.0 else "must be >= 0"


def one_of(*choices: str) -> Check:
    def check(v: str) -> str | None:
        return None if v in choices else f"must be one of {', '.join(choices)}"

    return check


def in_range(lo: float, hi: float, unit: str = "", *, open_lo: bool = False) -> Check:
    """A check that a number lies in [lo, hi] (or (lo, hi] with open_lo): the physically
    meaningful range of a key, stated once here and in the message ("must be in [lo, hi] unit").
    None passes (an optional key left unset)."""
    span = f"{'(' if open_lo else '['}{lo:g}, {hi:g}]{' ' + unit if unit else ''}"

    def check(v: float | None) -> str | None:
        if v is None or (lo < v <= hi if open_lo else lo <= v <= hi):
            return None
        return f"must be in {span}"

    check.span = span  # type: ignore[attr-defined]  # the range as the messages state it
    return check


def _fraction(v: float | None) -> str | None:
    return None if v is None or 0.0 <= v < 1.0 else "must be in [0, 1)"


def _lag(v: float | None) -> str | None:
    return None if v is None or 0.0 <= v <= 1.0 else "must be in [0, 1] s"


def _alpha(v: float) -> str | None:
    return None if 2.0 / 3.0 < v <= 1.0 else "must be in (2/3, 1]"


Schema = Mapping[str, "tuple[type | tuple[type, ...], Check | None, Any] | Mapping"]


def _validate(data: Any, schema: Schema, where: str, path: str = "") -> dict[str, Any]:
    """Check `data` against `schema`; returns a plain dict with defaults filled in."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: {path.rstrip('.') or 'top level'}: expected a mapping, got "
                          f"{type(data).__name__}")
    unknown = sorted(set(data) - set(schema), key=str)
    if unknown:
        raise ConfigError(f"{where}: {path}{_key_text(unknown[0])}: unknown key "
                          f"(expected one of: {', '.join(schema)})")
    out: dict[str, Any] = {}
    for key, spec in schema.items():
        name = f"{path}{key}"
        if isinstance(spec, Mapping):
            out[key] = _validate(data.get(key, {}), spec, where, name + ".")
            continue
        typ, check, default = spec
        if key not in data:
            if default is REQUIRED:
                raise ConfigError(f"{where}: {name}: missing required key")
            out[key] = default
            continue
        value = data[key]
        floaty = typ is float or (isinstance(typ, tuple) and float in typ)
        if floaty and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if floaty and isinstance(value, str) and _YAML11_EXP_FLOAT.fullmatch(value.strip()):
            # YAML 1.1 (PyYAML) reads 1e-3 without a dot as a string; everybody means a number
            value = float(value)
        booly = typ is bool or (isinstance(typ, tuple) and bool in typ)
        if isinstance(value, bool) and not booly or not isinstance(value, typ):
            tname = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
            raise ConfigError(f"{where}: {name}: expected {tname}, got "
                              f"{type(value).__name__} {quote(value)}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{where}: {name}: must be finite, got {value}")
        if check is not None and (reason := check(value)) is not None:
            raise ConfigError(f"{where}: {name}: {reason}, got {quote(value)}")
        out[key] = value
    return out


# -- plant -------------------------------------------------------------------------------------
#: Every number has the range a maglev rig can physically have (wide: a lab disc of a few
#: grams to a tonne, drivers to 1 kV), so that a typo or a hostile value is refused here, with
#: the range in the message, instead of costing a traceback or minutes downstream (the
#: estimator's Riccati solve, the pre-arm simulation). Cross-key checks follow in _plant_from.
VOLTS = in_range(-1000.0, 1000.0, "V")
PLANT_SCHEMA: Schema = {
    "model": {
        "m_kg": (float, in_range(1e-3, 1e3, "kg"), REQUIRED),
        "mu": (float, in_range(0.0, 1e4, "1/s"), REQUIRED),
        "g0_mps2": (float, in_range(0.1, 100.0, "m/s^2"), REQUIRED),
        "a": (float, in_range(1e-3, 1e12, "V/(N m^4)"), REQUIRED),
        "b_m": (float, in_range(0.0, 10.0, "m", open_lo=True), REQUIRED),
        "gap_sign": (str, one_of("paper", "attracting"), "paper"),
    },
    "xi_star_m": (float, in_range(0.0, 10.0, "m", open_lo=True), REQUIRED),
    "input": {"u_min": (float, VOLTS, -10.0), "u_max": (float, VOLTS, 10.0)},
    # inside the envelope (below): its ranges bound these
    "initial_state": {"x1_m": (float, in_range(-1.0, 1.0, "m"), -5.0e-3),
                      "x2_mps": (float, in_range(-100.0, 100.0, "m/s"), 0.0)},
    "sensor": {
        "noise_std_m": (float, in_range(0.0, 1e-2, "m"), 4.32e-6),
        "quantization_m": (float, in_range(0.0, 1e-3, "m"), 0.0),
        "delay_samples": (int, lambda v: None if v in (0, 1) else "must be 0 or 1", 0),
    },
    "envelope": {"x1_m": (float, in_range(0.0, 1.0, "m", open_lo=True), 0.01),
                 "x2_mps": (float, in_range(0.0, 100.0, "m/s", open_lo=True), 5.0)},
}


@dataclass(frozen=True)
class SensorConfig:
    noise_std_m: float = 4.32e-6
    quantization_m: float = 0.0
    delay_samples: int = 0


@dataclass(frozen=True)
class Envelope:
    """A run whose |x1| or |x2| leaves these bounds is reported as diverged."""

    x1_m: float = 0.01
    x2_mps: float = 5.0


@dataclass(frozen=True)
class PlantConfig:
    params: PlantParams = field(default_factory=PlantParams)
    x0: tuple[float, float] = (-5.0e-3, 0.0)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    envelope: Envelope = field(default_factory=Envelope)
    source: str = "<defaults>"
    # a rig file only (`load_rig_plant`): what the disc obeys beyond the model (10)
    coil_tau_s: float = 0.0  # first-order lag from the commanded voltage to the effective input
    force_n: float = 0.0  # a constant force along +x1

    @property
    def is_model(self) -> bool:
        """Whether this is the plain model (10): no coil lag and no disturbance force."""
        return self.coil_tau_s == 0.0 and self.force_n == 0.0


#: A rig file (`--rig-plant`): the plant schema plus the coil lag and a constant force.
RIG_SCHEMA: Schema = {
    **PLANT_SCHEMA,
    "coil": {"tau_s": (float, in_range(0.0, 1.0, "s"), 0.0)},
    # |force_n| < 10 m g0 as well (load_rig_plant)
    "disturbance": {"force_n": (float, in_range(-1e5, 1e5, "N"), 0.0)},
}


def load_rig_plant(path: str | Path) -> PlantConfig:
    """A rig that differs from the model: a plant config with the optional `coil: {tau_s}`
    (first-order lag of the effective input; 0 = none) and `disturbance: {force_n}` (a
    constant force along +x1). Its `sensor:` section is the rig's own."""
    where = str(path)
    d = _validate(read_yaml(path), RIG_SCHEMA, where)
    pc = _plant_from(d, where)
    force = d["disturbance"]["force_n"]
    if abs(force) >= 10.0 * pc.params.m_kg * pc.params.g0_mps2:
        raise ConfigError(f"{where}: disturbance.force_n: must be smaller than 10 m*g0 = "
                          f"{10.0 * pc.params.m_kg * pc.params.g0_mps2:.4g} N, got {force}")
    return PlantConfig(pc.params, pc.x0, pc.sensor, pc.envelope, where, d["coil"]["tau_s"],
                       force)


def load_plant(path: str | Path) -> PlantConfig:
    where = str(path)
    return _plant_from(_validate(read_yaml(path), PLANT_SCHEMA, where), where)


def _plant_from(d: dict[str, Any], where: str) -> PlantConfig:
    inp = d["input"]
    if not inp["u_min"] < inp["u_max"]:
        raise ConfigError(f"{where}: input.u_max: must be > input.u_min, got "
                          f"[{inp['u_min']}, {inp['u_max']}]")
    params = PlantParams(**d["model"], xi_star_m=d["xi_star_m"], **inp)
    if params.gap0_m <= 0.0:
        raise ConfigError(f"{where}: xi_star_m: must be < model.b_m (the gap b - xi* must be "
                          f"positive), got {params.xi_star_m}")
    env = Envelope(**d["envelope"])
    if env.x1_m >= params.gap0_m:
        raise ConfigError(f"{where}: envelope.x1_m: must be < the gap b - xi* = "
                          f"{params.gap0_m:.6g} m, got {env.x1_m}")
    x0 = (d["initial_state"]["x1_m"], d["initial_state"]["x2_mps"])
    if abs(x0[0]) >= env.x1_m:
        raise ConfigError(f"{where}: initial_state.x1_m: must lie inside envelope.x1_m, "
                          f"got {x0[0]}")
    if abs(x0[1]) >= env.x2_mps:
        raise ConfigError(f"{where}: initial_state.x2_mps: must lie inside envelope.x2_mps, "
                          f"got {x0[1]}")
    return PlantConfig(params, x0, SensorConfig(**d["sensor"]), env, where)


@dataclass(frozen=True)
class Gains:
    """Gains of (3); alpha = 1 makes it the traditional P-PI (2)."""

    k1: float
    k2: float
    k3: float
    alpha: float = 1.0

    def __post_init__(self) -> None:
        if not 2.0 / 3.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must be in (2/3, 1], got {self.alpha}")
        for name in ("k1", "k2", "k3"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    @property
    def exponents(self) -> tuple[float, float, float]:
        """(alpha, (2 alpha - 1)/alpha, (3 alpha - 2)/alpha): the powers on x1, u0 and in z'."""
        a = self.alpha
        return a, (2.0 * a - 1.0) / a, (3.0 * a - 2.0) / a



# -- controller --------------------------------------------------------------------------------
GAIN = in_range(0.0, 1e6, open_lo=True)  # k1, k2, k3 (the tune box: 0.2 .. 2000)
NOISE_DENSITY = in_range(1e-9, 1e4)  # a Kalman process noise per sample (tune: 1e-4 .. 50)
CONTROLLER_SCHEMA: Schema = {
    "name": (str, None, REQUIRED),
    "law": (str, one_of("ppi", "ft_ppi"), REQUIRED),
    "gains": {
        "k1": (float, GAIN, REQUIRED),
        "k2": (float, GAIN, REQUIRED),
        "k3": (float, GAIN, REQUIRED),
    },
    "alpha": (float, _alpha, None),
    # the main job's loop runs at this period unless --rate-hz says otherwise
    "period_s": (float, in_range(1e-5, 1.0, "s"), 1e-3),
    "discretization": (str, one_of("explicit", "implicit"), "implicit"),
    "bumpless": (bool, None, False),
    # "applied": the integrator integrates the law at the applied input, its term held within
    # a clamp; "conditional": frozen while saturated (before issue 15); control/ppi.py
    "anti_windup": (str, one_of("applied", "conditional"), "applied"),
    "output": {"u_min": ((float, type(None)), VOLTS, None),
               "u_max": ((float, type(None)), VOLTS, None)},
    "estimator": {
        "kind": (str, one_of("dirty", "kalman"), "kalman"),
        "tau_s": (float, in_range(0.0, 1.0, "s"), 0.003),
        "accel_std": (float, NOISE_DENSITY, 0.05),
        # > 0: a bias that no noise moves is never learnt (its gain only tends to 0)
        "bias_std": (float, NOISE_DENSITY, 0.01),
        # the estimated acceleration bias is fed into the controller's one-period prediction
        # (zero steady-state error under model mismatch; docs/control-study.md)
        "feed_bias": (bool, None, False),
        # the Kalman filter's bias model: "constant" (a random walk, the default) or "ramp"
        # (an integrated random walk: a bias-rate state with process noise bias_rate_std,
        # m/s^3 per sample; removes the offset of a force that grows at a constant rate;
        # docs/control-study.md, "Disturbances that are not constant")
        "bias_model": (str, one_of("constant", "ramp"), "constant"),
        "bias_rate_std": (float, NOISE_DENSITY, 0.01),
        # a resonator at a known frequency of a periodic force (0: none), its process noise;
        # below the Nyquist frequency of period_s as well (load_controller)
        "periodic_hz": (float, in_range(0.0, 1e5, "Hz"), 0.0),
        "periodic_std": (float, NOISE_DENSITY, 1e-3),
    },
    # the rig family the config is meant to hold on (relative to the --plant model): the
    # pre-arm check simulates its edges too; every key optional
    "uncertainty": {
        "m_rel": ((float, type(None)), _fraction, None),
        "a_rel": ((float, type(None)), _fraction, None),
        "mu_rel": ((float, type(None)), _fraction, None),
        "gap_rel": ((float, type(None)), _fraction, None),
        "force_rel": ((float, type(None)), _fraction, None),
        "coil_tau_s": ((float, type(None)), _lag, None),
        # the rig's coil may attract where the model's sign repels, or the other way
        "either_gap_sign": ((bool, type(None)), None, None),
    },
    # how the config was made (`maglev-hil tune` writes it); informational
    "tuning": {
        "tool": ((str, type(None)), None, None),
        "optimiser": ((str, type(None)), None, None),
        "command": ((str, type(None)), None, None),
        "family": ((str, type(None)), None, None),
        "cost": ((str, type(None)), None, None),
        "evaluations": ((int, type(None)), in_range(0, 1e9), None),
        "seed": ((int, type(None)), in_range(0, 2**64 - 1), None),
        "best_cost": ((float, type(None)), in_range(0.0, 1e12), None),
        "result": ((str, type(None)), None, None),
    },
}


UNCERTAINTY_KEYS = ("m_rel", "a_rel", "mu_rel", "gap_rel", "force_rel", "coil_tau_s",
                    "either_gap_sign")


@dataclass(frozen=True)
class EstimatorConfig:
    kind: str = "kalman"
    tau_s: float = 0.003
    accel_std: float = 0.05
    bias_std: float = 0.01
    feed_bias: bool = False
    bias_model: str = "constant"
    bias_rate_std: float = 0.01
    periodic_hz: float = 0.0
    periodic_std: float = 1e-3


@dataclass(frozen=True)
class ControllerConfig:
    name: str
    gains: Gains
    period_s: float = 1e-3
    discretization: str = "implicit"
    bumpless: bool = False
    anti_windup: str = "applied"
    u_min: float | None = None
    u_max: float | None = None
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    source: str = "<defaults>"
    #: the declared uncertainty set {key: value} (UNCERTAINTY_KEYS), empty if none
    uncertainty: Mapping[str, float] = field(default_factory=dict)
    #: how it was tuned (the `tuning:` section), empty if it was not
    tuning: Mapping[str, Any] = field(default_factory=dict)


def load_controller(path: str | Path) -> ControllerConfig:
    where = str(path)
    d = _validate(read_yaml(path), CONTROLLER_SCHEMA, where)
    alpha = d["alpha"]
    if d["law"] == "ppi":
        if alpha not in (None, 1.0):
            raise ConfigError(f"{where}: alpha: the traditional P-PI (law: ppi) has alpha = 1, "
                              f"got {alpha}")
        alpha = 1.0
    elif alpha is None:
        raise ConfigError(f"{where}: alpha: missing required key for law: ft_ppi")
    est = d["estimator"]
    for key, on in (("bias_model", est["bias_model"] != "constant"),
                    ("periodic_hz", est["periodic_hz"] > 0.0)):
        if on and est["kind"] != "kalman":
            raise ConfigError(f"{where}: estimator.{key}: needs estimator.kind: kalman, got "
                              f"kind {est['kind']!r}")
    if est["periodic_hz"] * d["period_s"] >= 0.5:
        raise ConfigError(f"{where}: estimator.periodic_hz: must be below the Nyquist "
                          f"frequency {0.5 / d['period_s']:g} Hz, got {est['periodic_hz']}")
    out = d["output"]
    if out["u_min"] is not None and out["u_max"] is not None and out["u_min"] >= out["u_max"]:
        raise ConfigError(f"{where}: output.u_max: must be > output.u_min")
    return ControllerConfig(
        name=d["name"],
        gains=Gains(alpha=alpha, **d["gains"]),
        period_s=d["period_s"],
        discretization=d["discretization"],
        bumpless=d["bumpless"],
        anti_windup=d["anti_windup"],
        u_min=out["u_min"],
        u_max=out["u_max"],
        estimator=EstimatorConfig(**{k: d["estimator"][k] for k in
                                     ("kind", "tau_s", "accel_std", "bias_std", "feed_bias",
                                      "bias_model", "bias_rate_std", "periodic_hz",
                                      "periodic_std")}),
        source=where,
        uncertainty={k: v for k, v in d["uncertainty"].items() if v is not None},
        tuning={k: v for k, v in d["tuning"].items() if v is not None},
    )


DEFAULT_PLANT = CONFIG_DIR / "plant" / "paper.yaml"
#: P-PI tuned on rigs of both gap signs: of the two tuned laws the one that also holds under
#: a slew limit, a noise-free quantised sensor and a stalling host (docs/control-study.md)
DEFAULT_CONTROLLER = CONFIG_DIR / "controllers" / "ppi_tuned.yaml"
