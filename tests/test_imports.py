"""One direction of imports, as DESIGN's architecture note states it: walked over the source.

cli -> commands -> session / sim / study / tuning / identify / prearm -> loop, rig process,
logging, telemetry -> control, safety, transport -> rig (model) -> plant, config, records ->
firmware_protocol. Every import counts, a late one inside a function too: a module the
control process needs must not pull in a layer above it, whenever it does so.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "maglev_hil"

#: what the model-side layers may never import (the layers above them)
UPPER = ("maglev_hil.cli", "maglev_hil.commands", "maglev_hil.sim", "maglev_hil.study",
         "maglev_hil.tuning", "maglev_hil.families", "maglev_hil.identify",
         "maglev_hil.prearm", "maglev_hil.repro", "maglev_hil.loop", "maglev_hil.logging",
         "maglev_hil.telemetry")
LOWER = ("maglev_hil.control", "maglev_hil.safety", "maglev_hil.transport", "maglev_hil.rig",
         "maglev_hil.plant", "maglev_hil.config", "maglev_hil.records", "maglev_hil.sensor",
         "maglev_hil.rig_faults")
#: the wire backends talk to a rig over a link, never to the rig model in this process
WIRE = ("maglev_hil.transport.serial", "maglev_hil.transport.can", "maglev_hil.transport.wire",
        "maglev_hil.transport.codec")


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


GRAPH = {_module(p): _imports(p) for p in sorted(PACKAGE.rglob("*.py"))}


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_the_walk_sees_the_package():
    assert len(GRAPH) > 50 and "maglev_hil.commands.run" in GRAPH
    assert "maglev_hil.prearm" in GRAPH["maglev_hil.commands.run"]


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if _under(m, LOWER)))
def test_a_lower_layer_imports_nothing_above_it(module):
    above = sorted(d for d in GRAPH[module] if _under(d, UPPER))
    assert above == [], f"{module} imports {above}"


@pytest.mark.parametrize("module", sorted(m for m in GRAPH
                                          if not _under(m, ("maglev_hil.cli",
                                                            "maglev_hil.commands",
                                                            "maglev_hil.__main__"))))
def test_nothing_imports_the_cli_or_the_commands(module):
    up = sorted(d for d in GRAPH[module] if _under(d, ("maglev_hil.cli", "maglev_hil.commands")))
    assert up == [], f"{module} imports {up}"


@pytest.mark.parametrize("module", WIRE)
def test_the_wire_backends_import_no_rig_module(module):
    rig = sorted(d for d in GRAPH[module] if _under(d, ("maglev_hil.rig",)))
    assert rig == [], f"{module} imports {rig}"
