"""docs/json-summary.md describes every field the main job's `--json` summary has, and the
`rig` object has the same keys on every transport."""

from __future__ import annotations

import re
from pathlib import Path

from loop_helpers import run_json

from maglev_hil.transport.base import RIG_SUMMARY_KEYS, rig_summary

DOC = Path(__file__).resolve().parent.parent / "docs" / "json-summary.md"
#: Objects whose keys are data (reasons, Status page fields), not fields of the summary.
OPEN_OBJECTS = {"link.bad_frames", "rig.status"}
#: The keys of a statistics object, which its own row names as "p50/p99/max" and the like.
STATISTICS = {"p50", "p99", "p999", "max", "mean", "n"}


def _rows() -> list[str]:
    return [ln for ln in DOC.read_text().splitlines() if ln.startswith("| `")]


def _documented(path: str, rows: list[str]) -> bool:
    """`a.b.c` named in a row's first cell, or `c` named in the row of `a.b` (or `a.b.*`)."""
    parent, _, leaf = path.rpartition(".")
    for row in rows:
        first = row.split("|")[1]
        names = set(re.findall(r"`([^`]+)`", first))
        if path in names:
            return True
        if parent and ({parent, f"{parent}.*"} & names) and f"`{leaf}`" in row:
            return True
    return False


def _paths(d: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        p = f"{prefix}{k}"
        out.append(p)
        if isinstance(v, dict) and p not in OPEN_OBJECTS and not set(v) <= STATISTICS:
            out += _paths(v, p + ".")
        if isinstance(v, list) and v and isinstance(v[0], dict):
            out += _paths(v[0], p + ".")
    return out


def test_every_field_of_a_run_summary_is_documented(tmp_path: Path):
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "1",
                             "--record", str(tmp_path / "r.rrd"),
                             "--inject", "stuck@600"])
    assert rc == 3, err  # a fault, so that `safety.faults` holds one to read the keys of
    rows = _rows()
    missing = [p for p in _paths(out) if not _documented(p, rows)]
    assert missing == []


def test_the_rig_object_has_one_shape_on_every_transport():
    wire = rig_summary(protocol="2.0", state=2, faults=0x11, watchdog_ms=250,
                       watchdog="enforce", status={"state": 2})
    assert tuple(wire) == RIG_SUMMARY_KEYS
    assert wire["state"] == "faulted" and wire["fault_names"] == ["watchdog", "bad_stream"]
    rc, out, err = run_json(["--transport", "virtual", "--free-run", "--duration", "0.2"])
    assert rc == 0, err
    assert tuple(out["rig"]) == RIG_SUMMARY_KEYS and out["rig"]["state"] == "idle"
