"""The C implementation: strict C99 build, the shared vectors, and a sanitizer fuzz run.

Built with the host gcc from the test itself; the C side must accept and refuse exactly the
bytes the Python codec does, for the same reasons.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from protocol_helpers import C_DIR, ROOT, vectors

import firmware_protocol as fp
from firmware_protocol.messages import MESSAGE_CLASSES

sys.path.insert(0, str(ROOT / "tools"))
import fuzz_protocol  # noqa: E402

GCC = shutil.which("gcc")
pytestmark = pytest.mark.skipif(GCC is None, reason="gcc not found: C side not tested")
KIND = {c.__name__: i + 1 for i, c in enumerate(MESSAGE_CLASSES)}
REASON = {r.name.lower(): int(r) for r in fp.Reason}
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fuzz_protocol.build_harness(tmp_path_factory.mktemp("c"), sanitize=True)


def _run(exe: Path, lines: list[str]) -> list[str]:
    proc = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    return proc.stdout.splitlines()


def _fields(case: dict) -> str:
    return " ".join(str(v) for v in case["fields"].values())


@pytest.mark.parametrize("extra", [[], ["-O2", "-Wconversion", "-Wshadow", "-Wcast-qual"]])
def test_library_compiles_strict_c99(tmp_path: Path, extra: list[str]) -> None:
    subprocess.run(
        [GCC, *STRICT, *extra, "-c", str(C_DIR / "maglev_protocol.c"), "-o",
         str(tmp_path / "mp.o")],
        check=True,
    )  # fmt: skip


def test_library_uses_only_allowed_headers_and_no_heap() -> None:
    allowed = {"<stdint.h>", "<stddef.h>", "<string.h>", '"maglev_protocol.h"'}
    for name in ("maglev_protocol.c", "maglev_protocol.h"):
        text = (C_DIR / name).read_text()
        assert set(re.findall(r"#include\s+(\S+)", text)) <= allowed, name
        assert not re.search(r"\b(malloc|calloc|realloc|free|printf)\s*\(", text), name


def test_valid_vectors_encode_and_decode(harness: Path) -> None:
    cases = vectors()["valid"]
    lines = []
    for c in cases:
        lines.append(f"E {KIND[c['message']]} {c['node_id']} {_fields(c)}")
        lines.append(f"F {c['can_id']} {c['can_payload']}")
        lines.append("R")
        lines.append(f"S {c['serial']}")
    out = iter(_run(harness, lines))
    for c in cases:
        assert next(out) == f"E {c['can_id']} {c['can_payload']} {c['serial']}", c
        assert next(out) == f"F OK {KIND[c['message']]} {_fields(c)} {c['node_id']}", c
        assert next(out) == f"S M {KIND[c['message']]} {_fields(c)}", c
        assert next(out) == "S END 0 0 0 0 0 0", c


def test_invalid_can_vectors(harness: Path) -> None:
    lines, want = [], []
    for case in vectors()["invalid_can"]:
        lines.append("R")
        for f in case["frames"]:
            lines.append(f"F {f['can_id']} {f['payload'] or '-'}")
            if f["result"] == "ok":
                want.append(f"F OK {KIND[f['message']]} {_fields(f)} {f['can_id'] & 63}")
            else:
                want.append(f"F ERR {REASON[f['result']]}")
    assert _run(harness, lines) == want


def test_invalid_serial_vectors(harness: Path) -> None:
    lines, want = [], []
    for case in vectors()["invalid_serial"]:
        lines.append(f"S {case['stream']}")
        want += [f"S M {KIND[m['message']]} {_fields(m)}" for m in case["messages"]]
        want.append("S END " + " ".join(str(case["errors"][r]) for r in REASON))
    assert _run(harness, lines) == want


@pytest.mark.parametrize(
    "line",
    [
        "E 4 1 0 0 16384 0 0",  # SensorFrame.upper_um > 14 bits
        "E 4 1 0 0 0 65535 0",  # SensorFrame.lower_um
        "E 4 1 0 0 0 0 16",  # SensorFrame.status
        "E 3 1 16 0 0 0 1",  # CoilCommand.counter
        "E 3 1 0 0 0 0 2",  # CoilCommand.enable
        "E 1 1 0 0 0",  # Control.opcode 0
        "E 1 1 0 7 0",  # Control.opcode 7
        "E 2 1 0 1 5 0 0 0",  # ControlReply.result
        "E 5 1 0 3 0 0 0",  # StatusSummary.state
        "E 4 64 0 0 0 0 0",  # node id
    ],
)
def test_c_encoder_refuses_out_of_range(harness: Path, line: str) -> None:
    assert _run(harness, [line])[0].startswith("E ERR 7")


def test_sanitized_fuzz_matches_python(tmp_path: Path, harness: Path) -> None:
    """A small version of tools/fuzz_protocol.py: same invariants, C == Python exactly."""
    report = fuzz_protocol.fuzz(20_000, seed=12345, with_c=True)
    for mapping in ("serial", "can"):
        figures = report[mapping]
        assert figures["good recovered"] >= figures["good frames"] - figures[
            "crc collisions accepted"]  # fmt: skip
        assert all(figures["refused by reason"].values()), figures  # every reason exercised
    assert report["c"]["c findings"] == 0
