"""The pre-arm check's verdicts kept between starts, so that a start with configs already
checked does not simulate them again (half a second of CPU in every start of the main job).

Why this is safe: the check is deterministic. Its verdict is a function of the controller
config, the plant config, the period, the horizon and the code that simulates them, and the
key hashes all of these: the configs as loaded (their full `repr`), and the code as the bytes
of every source file of the package, with the versions of Python and numpy. Any change to
any of them is a miss, and the check runs again. An entry is one small JSON file under the
user's cache directory (`$XDG_CACHE_HOME/maglev-hil/prearm/`, else `~/.cache/...`), written
whole through `files.write_text` and read through no link; an entry that cannot be read, or
is not shaped like one, is a miss. A cache that cannot be written costs only the time.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from functools import cache
from pathlib import Path
from typing import Any

from maglev_hil.config import ControllerConfig, PlantConfig
from maglev_hil.prearm import HORIZON_S, PrearmError, PrearmReport, check

PACKAGE = Path(__file__).resolve().parent
#: The most bytes an entry may have (a verdict is a few hundred).
MAX_ENTRY = 64 * 1024
_FORMAT = 1


def cache_root() -> Path:
    """The user's cache directory for maglev-hil (the XDG rule)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "maglev-hil"


@cache
def _code_digest() -> bytes:
    import sys

    import numpy as np

    digest = hashlib.sha256(f"{sys.version}\0{np.__version__}\0".encode())
    for path in sorted(PACKAGE.rglob("*.py")):
        digest.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes())
    return digest.digest()


def key(cc: ControllerConfig, pc: PlantConfig, period_s: float, horizon_s: float) -> str:
    digest = hashlib.sha256(_code_digest())
    digest.update(repr((_FORMAT, cc, pc, float(period_s).hex(), float(horizon_s).hex()))
                  .encode())
    return digest.hexdigest()


def cached_check(cc: ControllerConfig, pc: PlantConfig, period_s: float,
                 horizon_s: float = HORIZON_S, root: Path | None = None) -> PrearmReport:
    """`prearm.check`, or its verdict from an earlier start: the same report, or the same
    PrearmError."""
    path = (root or cache_root()) / "prearm" / f"{key(cc, pc, period_s, horizon_s)}.json"
    entry = _read(path)
    if entry is None:
        try:
            report = check(cc, pc, period_s, horizon_s)
        except PrearmError as exc:
            _write(path, {"format": _FORMAT, "error": str(exc)})
            raise
        _write(path, {"format": _FORMAT, "report": _fields(report)})
        return report
    if "error" in entry:
        raise PrearmError(entry["error"])
    return PrearmReport(**entry["report"])


def _fields(report: PrearmReport) -> dict[str, Any]:
    out = dict(report.__dict__)
    out["warnings"] = list(report.warnings)
    for k in ("worst_final_abs_x1_m", "worst_settling_s"):  # nan and inf as JSON allows
        out[k] = repr(out[k]) if not math.isfinite(out[k]) else out[k]
    return out


def _read(path: Path) -> dict[str, Any] | None:
    """The entry at `path`, or None: missing, a link, too large, or not an entry."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        with os.fdopen(fd, "rb") as fh:
            data = fh.read(MAX_ENTRY + 1)
        entry = json.loads(data) if len(data) <= MAX_ENTRY else None
    except (OSError, ValueError):
        return None
    if not isinstance(entry, dict) or entry.get("format") != _FORMAT:
        return None
    if isinstance(entry.get("error"), str):
        return entry
    report = entry.get("report")
    if not isinstance(report, dict):
        return None
    try:
        fields = dict(report)
        for k in ("worst_final_abs_x1_m", "worst_settling_s"):
            fields[k] = float(fields[k])
        fields["warnings"] = tuple(str(w) for w in fields["warnings"])
        PrearmReport(**fields)
    except (TypeError, ValueError, KeyError):
        return None
    return {"report": fields}


def _write(path: Path, entry: dict[str, Any]) -> None:
    from maglev_hil.files import write_text

    with contextlib.suppress(OSError):
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        write_text(path, json.dumps(entry))
