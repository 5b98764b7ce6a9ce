"""The one record schema: a row per control cycle, shared by the loop's log, `simulate --out`
and telemetry.

Each field has a name (with its unit where it has one), a numpy dtype and a `struct` code of
the same width, so a row can be written into shared memory with one `struct.pack_into` and
read back as a numpy structured array without conversion. Integer columns are integers.
Files: ``.npz`` (one array per field, plus whole-run extras) or ``.csv`` (a header line,
integers printed as integers, floats with 17 significant digits).
"""

from __future__ import annotations

import csv
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maglev_hil.files import staged


@dataclass(frozen=True)
class Field:
    name: str
    code: str  # struct format code; numpy uses the same width
    doc: str


#: The record, in order. NaN marks a value that does not exist in that cycle.
FIELDS: tuple[Field, ...] = (
    Field("cycle", "q", "the executed cycle's index"),
    Field("slot", "q", "the scheduler slot it ran in (slot - cycle = slots skipped so far)"),
    Field("t_s", "d", "the rig's timestamp of the sensor sample [s]"),
    Field("y_m", "d", "the measured position x1 [m] (NaN: no sample)"),
    Field("x1_hat_m", "d", "the position fed to the controller [m]"),
    Field("x2_hat_mps", "d", "the velocity fed to the controller [m/s]"),
    Field("z", "d", "the controller's integrator state after the update"),
    Field("u_ctrl_v", "d", "the controller's output [V] (NaN where it did not run)"),
    Field("u_cmd_v", "d", "the voltage commanded, after the safety supervisor [V]"),
    Field("x1_true_m", "d", "the true position where the transport knows it (virtual) [m]"),
    Field("x2_true_mps", "d", "the true velocity where the transport knows it [m/s]"),
    Field("wake_latency_ns", "q", "wake-up time minus the cycle's deadline [ns]"),
    Field("read_ns", "q", "the transport's read [ns]"),
    Field("compute_ns", "q", "sample in hand to command written [ns]"),
    Field("enable", "?", "the command's enable bit"),
    Field("fault", "h", "safety.FaultKind value, 0 = none"),
    Field("flags", "B", "FLAG_* bits"),
)
NAMES: tuple[str, ...] = tuple(f.name for f in FIELDS)
ROW = struct.Struct("<" + "".join(f.code for f in FIELDS))
DTYPE = np.dtype([(f.name, "<" + f.code if f.code != "?" else "?") for f in FIELDS])
assert DTYPE.itemsize == ROW.size  # packed: one row is the same bytes in both views

FLAG_FRAME = 1  # a new sensor sample was used this cycle
FLAG_FINAL = 2  # the safe command written when the run ended

_FILL = {"q": 0, "h": 0, "B": 0, "?": False, "d": np.nan}


def empty(n: int) -> np.ndarray:
    """n rows with every float NaN and every integer 0."""
    rows = np.empty(n, DTYPE)
    for f in FIELDS:
        rows[f.name] = _FILL[f.code]
    return rows


def build(n: int, **columns: np.ndarray | float | int) -> np.ndarray:
    """n rows from the given columns (by name); the rest keep `empty`'s fill."""
    unknown = set(columns) - set(NAMES)
    if unknown:
        raise KeyError(f"not record fields: {', '.join(sorted(unknown))}")
    rows = empty(n)
    for name, values in columns.items():
        rows[name] = values
    return rows


def save(rows: np.ndarray, path: str | Path,
         extra: Mapping[str, np.ndarray | float | int | str] | None = None) -> Path:
    """Write rows to .npz (fields plus `extra` arrays) or .csv (fields only); ValueError for
    another suffix. Staged (`files.staged`): never half a file, an existing one kept until
    the new one is whole."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".npz":
        with staged(p, "wb") as fh:
            write_npz(fh, rows, extra)
    elif suffix == ".csv":
        with staged(p, "w", newline="", encoding="utf-8") as fh:
            write_csv_header(fh)
            write_csv_rows(fh, rows)
    else:
        raise ValueError(f"{p}: unknown format {p.suffix!r} (use .npz or .csv)")
    return p


def write_npz(fh, rows: np.ndarray,  # noqa: ANN001 - a binary file
              extra: Mapping[str, np.ndarray | float | int | str] | None = None) -> None:
    """The .npz of `save` into an open binary file."""
    # numpy's stub: mypy matches a **dict against savez's allow_pickle: bool too
    np.savez(fh, **{n: rows[n] for n in NAMES}, **dict(extra or {}))  # type: ignore[arg-type]


def write_csv_header(fh) -> None:  # noqa: ANN001 - a text file
    fh.write(",".join(NAMES) + "\n")


def write_csv_rows(fh, rows: np.ndarray) -> None:  # noqa: ANN001 - a text file
    w = csv.writer(fh, lineterminator="\n")
    for r in rows.tolist():
        w.writerow(repr(v) if isinstance(v, float) else int(v) for v in r)


def load(path: str | Path) -> np.ndarray:
    """The rows of a .npz or .csv written by `save` (or a sink)."""
    p = Path(path)
    if p.suffix.lower() == ".npz":
        with np.load(p) as d:
            n = d[NAMES[0]].size
            return build(n, **{name: d[name] for name in NAMES})
    with open(p, encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
        if tuple(header) != NAMES:
            raise ValueError(f"{p}: not a maglev-hil record (header {header[:3]}...)")
        data = list(csv.reader(fh))
    rows = empty(len(data))
    for i, f in enumerate(FIELDS):
        col = [r[i] for r in data]
        rows[f.name] = np.asarray(col, dtype=np.float64 if f.code == "d" else np.int64)
    return rows
