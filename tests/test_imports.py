"""One direction of imports, as the README's Architecture section states it: walked over the
source, and checked once more in a fresh interpreter.

cli -> commands -> sim / study / tuning / identify / prearm -> loop, rig process, logging,
telemetry -> control, safety, transport -> rig (model) -> link -> plant, config, records ->
firmware_protocol. Every import counts, a late one inside a function too: a module the
control process needs must not pull in a layer above it, whenever it does so. On top of the
layers: no rig module imports a transport (the rig process shares only `link/` with the
host), and a serial or CAN backend loads no rig module, directly or through another module.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "maglev_hil"
PROTOCOL = ROOT / "firmware_protocol"

#: The layers, top first: a module may import its own layer and the ones below it. A name
#: is placed by its longest listed prefix; a module no prefix places fails the test.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("maglev_hil.__main__", "maglev_hil.cli"),
    ("maglev_hil.commands",),
    ("maglev_hil.sim", "maglev_hil.study", "maglev_hil.tuning", "maglev_hil.families",
     "maglev_hil.identify", "maglev_hil.prearm", "maglev_hil.prearm_cache",
     "maglev_hil.repro"),
    # the loop, the rig process, the logging process and telemetry
    ("maglev_hil.loop", "maglev_hil.realtime", "maglev_hil.logging", "maglev_hil.telemetry",
     "maglev_hil.rig.process", "maglev_hil.rig.ports", "maglev_hil.rig.endpoint",
     "maglev_hil.rig.slcan", "maglev_hil.rig.c_rig", "maglev_hil.rig.linkfaults",
     "maglev_hil.rig.logwriter", "maglev_hil.rig.plant_pipe"),
    ("maglev_hil.control", "maglev_hil.safety", "maglev_hil.transport"),
    # the rig model (what the virtual transport adapts)
    ("maglev_hil.rig",),
    ("maglev_hil.link",),
    ("maglev_hil", "maglev_hil.plant", "maglev_hil.config", "maglev_hil.records",
     "maglev_hil.sensor", "maglev_hil.metrics", "maglev_hil.rig_faults", "maglev_hil.argtypes",
     "maglev_hil.exitcodes", "maglev_hil.deps", "maglev_hil.paper", "maglev_hil.scheduler",
     "maglev_hil.files"),
)
#: the host's wire backends: they talk to a rig over a link, never to the rig model
WIRE = ("maglev_hil.transport.serial", "maglev_hil.transport.can", "maglev_hil.transport.wire")


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _imports(path: Path) -> set[str]:
    """The absolute module names `path` imports (relative imports resolved)."""
    here = _module(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            name = ".".join([*base, node.module] if node.module else base)
            out.add(name)
            out |= {f"{name}.{a.name}" for a in node.names}  # `from pkg import module`
    return out


#: module -> the package's own modules it imports (`from m import name`'s names dropped)
GRAPH = {_module(p): _imports(p) for p in sorted(PACKAGE.rglob("*.py"))}
GRAPH = {m: {d for d in deps if d in GRAPH} for m, deps in GRAPH.items()}


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _layer(name: str) -> int | None:
    """The index of `name`'s layer (0: the top), by its longest listed prefix; the package
    itself (`maglev_hil`) places only its own `__init__`."""
    best, index = "", None
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or (p != "maglev_hil" and name.startswith(p + "."))) \
                    and len(p) > len(best):
                best, index = p, i
    return index


def _reach(module: str) -> set[str]:
    """Every module of the package `module` imports, directly or through others."""
    seen, todo = set(), [module]
    while todo:
        for d in GRAPH[todo.pop()] - seen:
            seen.add(d)
            todo.append(d)
    return seen


def test_the_walk_sees_the_package():
    assert len(GRAPH) > 50 and "maglev_hil.commands.run" in GRAPH
    assert "maglev_hil.prearm_cache" in GRAPH["maglev_hil.commands.run"]
    assert "maglev_hil.prearm" in GRAPH["maglev_hil.prearm_cache"]
    assert "maglev_hil.link.codec" in GRAPH["maglev_hil.transport.wire"]
    assert "maglev_hil.link.codec" in _reach("maglev_hil.commands.rig")


def test_every_module_has_a_layer():
    assert sorted(m for m in GRAPH if _layer(m) is None) == []


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_a_module_imports_nothing_above_its_layer(module):
    here = _layer(module)
    assert here is not None, f"{module} has no layer in LAYERS"
    above = sorted(d for d in GRAPH[module] if (_layer(d) or 0) < here)  # unplaced: the top
    assert above == [], f"{module} (layer {here}) imports {above}"


@pytest.mark.parametrize("module", sorted(m for m in GRAPH
                                          if not _under(m, ("maglev_hil.cli",
                                                            "maglev_hil.commands",
                                                            "maglev_hil.__main__"))))
def test_nothing_imports_the_cli_or_the_commands(module):
    up = sorted(d for d in GRAPH[module] if _under(d, ("maglev_hil.cli", "maglev_hil.commands")))
    assert up == [], f"{module} imports {up}"


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if _under(m, ("maglev_hil.rig",))))
def test_no_rig_module_imports_a_transport(module):
    """The rig process and the host share `link/` only, so either can change its side."""
    host = sorted(d for d in _reach(module) if _under(d, ("maglev_hil.transport",)))
    assert host == [], f"{module} reaches {host}"


@pytest.mark.parametrize("module", sorted([*WIRE, *(m for m in GRAPH
                                                    if _under(m, ("maglev_hil.link",)))]))
def test_the_wire_backends_and_the_link_reach_no_rig_module(module):
    rig = sorted(d for d in _reach(module) if _under(d, ("maglev_hil.rig",)))
    assert rig == [], f"{module} reaches {rig}"


def test_firmware_protocol_imports_nothing_from_maglev_hil():
    files = sorted(PROTOCOL.glob("*.py"))
    assert len(files) > 5
    out = {f.name: sorted(d for d in _imports(f) if _under(d, ("maglev_hil",))) for f in files}
    assert {f: d for f, d in out.items() if d} == {}


@pytest.mark.parametrize("backend", ["maglev_hil.transport.serial", "maglev_hil.transport.can"])
def test_importing_a_wire_backend_loads_no_rig_module(backend):
    """What the interpreter really loads (a lazy `importlib` call included), in a fresh one."""
    code = ("import importlib, sys\n"
            f"m = importlib.import_module({backend!r})\n"
            "print(m.__file__)\n"
            "print(' '.join(sorted(n for n in sys.modules if n == 'maglev_hil.rig' "
            "or n.startswith('maglev_hil.rig.'))))\n"
            "print(' '.join(sorted(n for n in sys.modules if n.startswith('maglev_hil.'))))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120, check=True).stdout.splitlines()
    assert len(out) == 3, out
    where, rig, loaded = out
    assert Path(where).resolve().is_relative_to(PACKAGE.resolve()), where  # this tree's code
    assert backend in loaded.split() and "maglev_hil.transport.wire" in loaded.split()
    assert rig == "", f"importing {backend} loads {rig}"
