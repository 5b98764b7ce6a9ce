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
import stat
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
    directory = _own_directory((root or cache_root()) / "prearm")
    name = f"{key(cc, pc, period_s, horizon_s)}.json"
    entry = None if directory is None else _read(directory, name, period_s, horizon_s)
    if entry is None:
        try:
            report = check(cc, pc, period_s, horizon_s)
        except PrearmError as exc:
            _write(directory, name, {"format": _FORMAT, "error": str(exc)})
            raise
        _write(directory, name, {"format": _FORMAT, "report": _fields(report)})
        return report
    if isinstance(entry, str):
        raise PrearmError(entry)
    return entry


def _fields(report: PrearmReport) -> dict[str, Any]:
    out = dict(report.__dict__)
    out["warnings"] = list(report.warnings)
    for k in ("worst_final_abs_x1_m", "worst_settling_s"):  # nan and inf as JSON allows
        out[k] = repr(out[k]) if not math.isfinite(out[k]) else out[k]
    return out


def _owned(st: os.stat_result) -> bool:
    """This user's, and writable by nobody else (another user's entry is never believed)."""
    return st.st_uid == os.geteuid() and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def _own_directory(path: Path) -> Path | None:
    """`path`, made if missing (0700); None unless it is a directory (not a link) of this
    user's that no one else can write."""
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir(mode=0o700, exist_ok=True)
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return path if stat.S_ISDIR(st.st_mode) and _owned(st) else None


def _read(directory: Path, name: str, period_s: float,
          horizon_s: float) -> PrearmReport | str | None:
    """The verdict stored as `name`: a report, a refusal's line, or None (a miss): missing,
    not a regular file of this user's, too large, or not shaped exactly like an entry of
    this period and horizon."""
    try:
        fd = os.open(directory / name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        with os.fdopen(fd, "rb") as fh:
            st = os.fstat(fh.fileno())
            if not stat.S_ISREG(st.st_mode) or not _owned(st) or st.st_size > MAX_ENTRY:
                return None
            entry = json.loads(fh.read(MAX_ENTRY + 1))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(entry, dict) or type(entry.get("format")) is not int \
            or entry["format"] != _FORMAT or len(entry) != 2:
        return None
    if isinstance(entry.get("error"), str):
        return entry["error"]
    r = entry.get("report")
    if not isinstance(r, dict) or set(r) != set(PrearmReport.__dataclass_fields__):
        return None
    try:
        floats = {k: _number(r[k]) for k in ("horizon_s", "period_s", "elapsed_s",
                                              "worst_final_abs_x1_m", "worst_settling_s")}
    except ValueError:
        return None
    cases, warnings = r["cases"], r["warnings"]
    if (type(cases) is not int or cases < 1 or not isinstance(warnings, list)
            or not all(isinstance(w, str) and w.isprintable() for w in warnings)
            or floats["period_s"] != period_s or floats["horizon_s"] != horizon_s):
        return None
    return PrearmReport(cases=cases, warnings=tuple(warnings), **floats)


def _number(v: Any) -> float:
    """A stored float: a JSON number, or the repr of nan / inf (`_fields`)."""
    if isinstance(v, str) and v in ("nan", "inf", "-inf"):
        return float(v)
    if type(v) not in (int, float):
        raise ValueError(v)
    return float(v)


def _write(directory: Path | None, name: str, entry: dict[str, Any]) -> None:
    from maglev_hil.files import write_text

    if directory is not None:
        with contextlib.suppress(OSError):
            write_text(directory / name, json.dumps(entry))
