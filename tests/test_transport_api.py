"""The transport's surface (issue 16, build 2): a narrow `Transport`, each backend's frozen
options dataclass and factory, ownership of options known without argparse internals, the
backend's truth through its report. In-process and cheap: the real parser, the real
factories, the real virtual rig, a serial transport that is never opened."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest
from loop_helpers import build_parser, run_job

from firmware_protocol import RigState
from maglev_hil import exitcodes
from maglev_hil.config import CONFIG_DIR
from maglev_hil.transport import (
    BACKENDS,
    LinkContext,
    Transport,
    TransportError,
    TransportOpenError,
    transport_factory,
)
from maglev_hil.transport.can import CanOptions
from maglev_hil.transport.factory import flag_of
from maglev_hil.transport.report import RIG_SUMMARY_KEYS, SETTING_KEYS, LinkTraits
from maglev_hil.transport.serial import SerialOptions
from maglev_hil.transport.virtual import VirtualOptions, VirtualTransport

PACKAGE = Path(__file__).resolve().parents[1] / "maglev_hil"
#: The whole public surface of a transport: the cycle, the lifecycle, what it knows.
NARROW = {"name", "open", "arm", "read", "write", "close", "truth", "stats", "traits", "report"}
RIG_FILE = str(CONFIG_DIR / "rigs" / "mismatched.yaml")
#: Per backend: command-line words setting every option to a non-default value, and the
#: options they must give.
EVERY_OPTION = {
    "virtual": (["--seed", "7", "--noise-std", "1e-5", "--free-run", "--rig-watchdog-ms", "40",
                 "--rig-watchdog", "enforce", "--model-latency", "--rig-plant", "mismatched"],
                VirtualOptions(seed=7, noise_std=1e-5, free_run=True, rig_watchdog_ms=40,
                               rig_watchdog="enforce", model_latency=True,
                               rig_plant=Path(RIG_FILE))),
    "serial": (["--port", "loop://", "--baud", "115200", "--watchdog-ms", "250",
                "--reply-timeout-ms", "80"],
               SerialOptions(watchdog_ms=250, reply_timeout_ms=80, port="loop://", baud=115200)),
    "can": (["--interface", "virtual", "--channel", "c1", "--bitrate", "500000", "--node", "3",
             "--bus-kwargs", "a=1", "b=x", "--can-config", "f.ini", "--can-context", "lab",
             "--watchdog-ms", "30", "--reply-timeout-ms", "9"],
            CanOptions(watchdog_ms=30, reply_timeout_ms=9, interface="virtual", channel="c1",
                       bitrate=500_000, node=3, bus_kwargs=(("a", 1), ("b", "x")),
                       can_config="f.ini", can_context="lab")),
}
OPTIONS_OF = {"virtual": VirtualOptions, "serial": SerialOptions, "can": CanOptions}
VIRTUAL_ONLY = [flag_of(f) for f in dataclasses.fields(VirtualOptions)]


@pytest.fixture(scope="module")
def parser():
    return build_parser()


def _public(obj: object) -> set[str]:
    return {n for n in dir(obj) if not n.startswith("_")}


def test_the_transport_is_the_narrow_set_and_has_one_constructor(plant_cfg):
    # what the class declares and what its __init__ adds (stats): nothing else, so the
    # surface cannot grow without this test changing
    t = VirtualTransport(plant_cfg, free_run=True)
    base_attrs = {n for n in vars(t) if not n.startswith("_")} & {"stats"}
    assert _public(Transport) | base_attrs == NARROW
    for name in ("from_args", "from_options", "add_arguments", "applied_voltage",
                 "clear_fault", "disarm", "is_open", "info", "warnings", "max_command_v",
                 "watchdog_s", "free_run", "command_limits_v", "command_resolution_v"):
        assert not hasattr(Transport, name), name
    assert {n for n in _public(VirtualTransport) if n in {"from_args", "from_options"}} == set()


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_each_backends_options_are_a_frozen_dataclass_whose_fields_name_their_flags(name):
    factory = transport_factory(name)
    opts_cls = factory.options
    assert opts_cls is OPTIONS_OF[name] and dataclasses.is_dataclass(opts_cls)
    opts = opts_cls()
    first = dataclasses.fields(opts_cls)[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(opts, first.name, None)
    for f in dataclasses.fields(opts_cls):  # the dest argparse derives from the flag
        assert flag_of(f).lstrip("-").replace("-", "_") == f.name


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_from_args_of_the_parsed_command_line_round_trips(parser, name):
    factory = transport_factory(name)
    words, expected = EVERY_OPTION[name]
    assert factory.from_args(parser.parse_args(["--transport", name])) == factory.options()
    got = factory.from_args(parser.parse_args(["--transport", name, *words]))
    assert got == expected and hash(got) == hash(expected)  # frozen all the way down
    # every option of the backend was set above, each to a value not its default
    assert all(getattr(got, f.name) != f.default for f in dataclasses.fields(expected))


@pytest.mark.parametrize("name", ["serial", "can"])
@pytest.mark.parametrize("flag", VIRTUAL_ONLY)
def test_a_virtual_only_option_on_a_real_link_is_one_line_and_exit_2(name, flag):
    value = {"--free-run": [], "--model-latency": [], "--rig-watchdog": ["enforce"],
             "--rig-plant": ["mismatched"], "--noise-std": ["1e-5"]}.get(flag, ["40"])
    link = ["--port", "loop://"] if name == "serial" else ["--interface", "virtual"]
    rc, out, err = run_job(["--transport", name, *link, flag, *value, "--duration", "0.01"])
    assert rc == exitcodes.BAD_INPUT and out == ""
    assert err == f"maglev-hil: error: {flag} does not apply to --transport {name}\n"


@pytest.mark.parametrize("argv, line", [
    (["--transport", "virtual", "--port", "loop://"], "--port does not apply to --transport "
                                                      "virtual"),
    (["--transport", "virtual", "--watchdog-ms", "20"], "--watchdog-ms does not apply to "
                                                        "--transport virtual"),
    (["--transport", "serial", "--port", "loop://", "--node", "2"], "--node does not apply "
                                                                    "to --transport serial"),
    (["--transport", "can", "--baud", "9600"], "--baud does not apply to --transport can"),
])
def test_another_backends_option_is_refused_before_anything_is_built(argv, line):
    rc, out, err = run_job([*argv, "--duration", "0.01"])
    assert rc == exitcodes.BAD_INPUT and out == "" and err == f"maglev-hil: error: {line}\n"


def test_the_help_lists_every_backend_option_once(parser):
    text = parser.format_help()
    for name in BACKENDS:
        assert f"--transport {name}:" in text
        for f in dataclasses.fields(OPTIONS_OF[name]):
            assert text.count(f"  {flag_of(f)} ") == 1, flag_of(f)


def test_the_virtual_rigs_truth_settings_and_record_go_through_its_report(plant_cfg):
    factory = transport_factory("virtual")
    t = factory.create(VirtualOptions(seed=5, free_run=True, noise_std=0.0),
                       LinkContext(plant=plant_cfg, n_slots=10))
    assert t.traits == LinkTraits(free_run=True, watchdog_s=5e-3,
                                  command_limits_v=(-10.0, 10.0), noise_std_m=0.0,
                                  carried=t.traits.carried)
    with t:
        t.arm()
        for _ in range(3):
            t.read(0)
        truth = t.truth()
    rep = t.report(with_arrays=True)  # after close
    assert rep.truth == truth and truth is not None and rep.warnings == ()
    assert list(rep.settings) == list(SETTING_KEYS)
    assert rep.settings == {"seed": 5, "noise_std_m": 0.0, "free_run": True,
                            "model_latency": False}
    assert rep.rig is not None and list(rep.rig) == list(RIG_SUMMARY_KEYS)
    assert rep.rig["watchdog"] == "observe" and rep.rig["frames"] == 3
    assert rep.arrays["rig_upper_v"].size == 3 and t.report().arrays == {}


def test_a_wire_backend_reports_no_virtual_settings_and_carries_commands_in_mv(plant_cfg):
    t = transport_factory("serial").create(SerialOptions(port="loop://", watchdog_ms=40),
                                           LinkContext(plant=plant_cfg))
    tr = t.traits
    assert tr.watchdog_s == 0.040 and tr.command_resolution_v == 1e-3 and not tr.free_run
    assert tr.applied_voltage(0.12345) == 0.123 and tr.applied_voltage(20.0) == 10.0
    rep = t.report()
    assert rep.settings == dict.fromkeys(SETTING_KEYS) | {"free_run": False}
    assert rep.truth is None and rep.arrays == {} and rep.rig is not None
    assert rep.rig["watchdog"] == "enforce" and rep.rig["state"] == "idle"


class _Unplugged(VirtualTransport):
    def _open(self):
        raise OSError("[Errno 5] Input/output\nerror")


class _BadArmReply(VirtualTransport):
    def _arm(self, timeout_s):
        super()._arm(timeout_s)
        raise ValueError("reply field out of range")


def test_a_drivers_error_at_open_or_arm_is_wrapped_once_in_one_line(plant_cfg):
    with pytest.raises(TransportOpenError) as err:
        _Unplugged(plant_cfg).open()
    assert str(err.value) == "virtual: [Errno 5] Input/output error"
    assert isinstance(err.value.__cause__, OSError)
    t = _BadArmReply(plant_cfg, free_run=True)
    t.open()
    with pytest.raises(TransportError) as arm_err:  # exit 4 in the main job, not a traceback
        t.arm()
    assert str(arm_err.value) == "virtual: reply field out of range"
    assert t.rig.sm.state is RigState.ARMED
    t.close()  # what the main job does next: the rig is disarmed
    assert t.rig.sm.state is RigState.IDLE


def test_no_code_reads_argparse_internals_or_branches_on_a_backends_type():
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        assert "_group_actions" not in text and "_option_string_actions" not in text, path
        for node in ast.walk(ast.parse(text)):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id == "hasattr" and isinstance(node.args[0], ast.Name)
                    and node.args[0].id == "transport"):
                raise AssertionError(f"{path}:{node.lineno}: hasattr(transport, ...)")
