"""Reading a recording back: its configuration document, the record (rows of
`records.DTYPE`, exactly as the run handed them over) and the whole-run extras (the loop's
timing record, the summary document), with `rerun.chunk.RrdReader`.

Every way a file can be wrong is a `RecordingError` whose str() is one line naming the file:
missing, not a regular file, not an .rrd, an .rrd that maglev-hil did not write, one without
the record, a truncated one, one holding two recordings (a file concatenated with another:
Rerun reads that as one stream, with every cycle twice), one whose configuration document is
malformed. The completeness check is our own, so it holds under every rerun-sdk: a run's
summary document is the last thing its recording gets (`stream.RerunStream.end`), so a file
without it was cut short. A file without Rerun's footer (rerun-sdk 0.47 warns of it) is a
stream someone saved, `rerun --save` most often, which never writes one: it is read when it
holds the whole run. Every recording's summary counts the rows the run gave its output
(`record_rows`), and a file that holds another number is refused rather than measured with
rows missing (a live stream that dropped blocks, at its start, middle or end); a file
older than that count must hold its cycles from 0 to the last.
"""

from __future__ import annotations

import json
import os
import stat
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil import records
from maglev_hil.telemetry import layout
from maglev_hil.telemetry import meta as meta_mod

#: The first bytes of every .rrd file (Rerun's stream header).
RRD_MAGIC = (b"RRF2", b"RRF0", b"RRIS")


class RecordingError(Exception):
    """A file that is not a readable maglev-hil recording (one line)."""


@dataclass
class Recording:
    path: Path
    meta: dict[str, Any]
    rows: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # timing_*, rig_* arrays
    summary: dict[str, Any] = field(default_factory=dict)
    #: A line for the user when the file was read as a saved stream (no Rerun footer)
    note: str | None = None

    @property
    def timing(self) -> dict[str, np.ndarray]:
        """The loop's timing record (``timing_*`` arrays; empty for a simulation)."""
        return {k: v for k, v in self.extras.items() if k.startswith("timing_")}

    @property
    def kind(self) -> str:
        return str(self.meta.get("kind", "?"))

    @property
    def run(self) -> dict[str, Any]:
        return dict(self.meta.get("run") or {})


def check_file(path: str | Path) -> Path:
    """The path if it is a regular file that starts like an .rrd; else RecordingError."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{p}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise RecordingError(f"{p}: is a directory, not a recording")
    if not stat.S_ISREG(st.st_mode):
        raise RecordingError(f"{p}: not a regular file")
    try:
        with open(p, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise RecordingError(f"{p}: {exc.strerror or exc}") from None
    if head not in RRD_MAGIC:
        raise RecordingError(f"{p}: not a Rerun recording (.rrd)")
    return p


def read(path: str | Path) -> Recording:
    """The whole recording; RecordingError (one line) for anything but a complete
    maglev-hil recording."""
    p = check_file(path)
    from maglev_hil.telemetry.stream import import_rerun

    import_rerun()
    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings(record=True) as caught:  # Rerun's, said in our words
            warnings.simplefilter("always")
            reader = RrdReader(str(p))
            stores = reader.recordings()
            if not stores:
                raise RecordingError(f"{p}: a Rerun file without a recording")
            if len(stores) > 1:
                raise RecordingError(f"{p}: holds {len(stores)} recordings (files "
                                     "concatenated?); give each run's file on its own")
            wanted = [layout.CONFIG, layout.RECORD, layout.SUMMARY,
                      *(layout.extra_entity(x) for x in layout.EXTRA_PREFIXES)]
            chunks = reader.stream(store=stores[0]).filter(
                content=[f"/{e}" for e in wanted]).to_chunks()
    except RecordingError:
        raise
    except Exception as exc:  # noqa: BLE001 - the SDK's errors for a damaged file
        whole = str(exc).strip()  # matched whole: a long path must not push the words out
        first = (whole.splitlines() or [type(exc).__name__])[0][:160]
        if "trailer starts" in whole:  # 0.47: a footer before the end, another after it
            raise RecordingError(f"{p}: not a readable Rerun recording: holds more than one "
                                 "(files concatenated?): refused, not merged") from None
        if "exceeds file size" in whole or "unexpected end" in whole.lower():
            raise RecordingError(f"{p}: not a readable Rerun recording: truncated "
                                 f"(Rerun: {first})") from None
        raise RecordingError(f"{p}: not a readable Rerun recording ({first})") from None
    no_footer = any("footer" in str(w.message).lower() or "truncat" in str(w.message).lower()
                    for w in caught)
    by_entity: dict[str, list[Any]] = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path.lstrip("/"), []).append(c)
    meta = _document(by_entity.get(layout.CONFIG, []))
    if no_footer and meta is None:
        raise RecordingError(f"{p}: not a readable Rerun recording: truncated, or not one "
                             f"maglev-hil wrote (no Rerun footer, and no /{layout.CONFIG} "
                             "document)")
    if not meta_mod.is_ours(meta):
        raise RecordingError(f"{p}: a Rerun recording, but not one maglev-hil wrote "
                             f"(no /{layout.CONFIG} document of format {meta_mod.FORMAT!r})")
    assert isinstance(meta, dict)
    if meta.get("format_version") != meta_mod.FORMAT_VERSION:
        raise RecordingError(f"{p}: recording format version {meta.get('format_version')!r};"
                             f" this maglev-hil reads version {meta_mod.FORMAT_VERSION}")
    if (problem := meta_mod.malformed(meta)) is not None:
        raise RecordingError(f"{p}: its configuration document is malformed: {problem}")
    if _documents(by_entity.get(layout.CONFIG, [])) > 1:
        raise RecordingError(f"{p}: holds two recordings of one run (a file concatenated "
                             "with itself or a copy?): refused, not merged")
    rows = _rows(by_entity.get(layout.RECORD, []))
    if rows is None and no_footer:
        raise RecordingError(f"{p}: not a readable Rerun recording: truncated (no Rerun "
                             f"footer, and no /{layout.RECORD}: cut before its first row)")
    if rows is None:
        raise RecordingError(f"{p}: a maglev-hil recording without its record "
                             f"(/{layout.RECORD}): the run wrote no cycle")
    if (dup := _duplicate_cycle(rows)) is not None:
        raise RecordingError(f"{p}: cycle {dup} is recorded twice (two recordings in one "
                             "file?): refused, not merged")
    summary = _document(by_entity.get(layout.SUMMARY, []))
    if summary is None:
        raise RecordingError(f"{p}: truncated: it ends before the run's summary (the file "
                             f"was cut short, or the run's writer died; {rows.size} rows "
                             "read)")
    if (why := _incomplete(rows, summary, no_footer)) is not None:
        raise RecordingError(f"{p}: incomplete: {why}: refused, not measured with rows "
                             "missing")
    extras: dict[str, np.ndarray] = {}
    for prefix in layout.EXTRA_PREFIXES:
        cols = _columns(by_entity.get(layout.extra_entity(prefix), []),
                        index=layout.extra_row_timeline(prefix), prefix=f"{prefix}_")
        cols.pop(layout.extra_row_timeline(prefix), None)
        extras.update(cols)
    note = None
    if no_footer:
        note = (f"{p}: no Rerun footer (a stream saved by `rerun --save`, or a file cut "
                "short): read as a stream, its configuration, summary and all "
                f"{rows.size} rows of the record whole")
    return Recording(p, meta, rows, extras, summary if isinstance(summary, dict) else {},
                     note)


def _incomplete(rows: np.ndarray, summary: Any, no_footer: bool) -> str | None:
    """What the record lacks, or None. The summary's `record_rows` (the rows the run gave
    this output) must be the rows read; a file older than that count, without a footer,
    must hold its cycles from 0 to the last, each once. At most one final row, either way
    (rows are in cycle order, no cycle twice: `_duplicate_cycle`)."""
    final = (rows["flags"] & records.FLAG_FINAL) != 0
    if rows.size and int(rows["cycle"].min()) < 0:
        return f"a row of cycle {int(rows['cycle'].min())} (cycles count from 0)"
    if (n_final := int(final.sum())) > 1:
        return f"{n_final} rows are flagged as the run's final command (one at most)"
    want = summary.get("record_rows") if isinstance(summary, dict) else None
    if isinstance(want, int) and not isinstance(want, bool):
        return None if rows.size == want else (f"holds {rows.size} of the run's {want} rows "
                                               "(a stream that dropped blocks, or a file cut "
                                               "short)")
    cyc = rows["cycle"][~final]
    if no_footer and cyc.size and (cyc[0] != 0 or cyc[-1] != cyc.size - 1):
        return (f"holds {cyc.size} cycles, but they are numbered from {int(cyc[0])} to "
                f"{int(cyc[-1])} (a stream that dropped blocks, or a file cut short)")
    return None


def stream_rows(path: str | Path) -> np.ndarray:
    """The record rows of any .rrd holding one maglev-hil stream, whole or not: what a
    viewer saved of a live output (`rerun --save`: no footer), or a recording cut short.
    No completeness check (`read` is the reader for recordings); RecordingError if there
    is no record at all."""
    p = check_file(path)
    from maglev_hil.telemetry.stream import import_rerun

    import_rerun()
    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a saved stream has no footer: expected here
            reader = RrdReader(str(p))
            stores = reader.recordings()
            chunks = [] if len(stores) != 1 else reader.stream(store=stores[0]).filter(
                content=[f"/{layout.RECORD}"]).to_chunks()
    except Exception as exc:  # noqa: BLE001 - the SDK's errors for a damaged file
        raise RecordingError(f"{p}: not a readable Rerun file ({type(exc).__name__})") from None
    rows = _rows(chunks)
    if rows is None:
        raise RecordingError(f"{p}: no maglev-hil record in it")
    return rows


def _document(chunks: list[Any]) -> Any:
    """The (last) TextDocument of an entity, parsed as JSON; None if absent or not JSON."""
    text = None
    for c in chunks:
        rb = c.to_record_batch()
        if "TextDocument:text" in rb.schema.names:
            col = rb.column(rb.schema.get_field_index("TextDocument:text")).to_pylist()
            for v in col:
                if v:
                    text = v[0]
    if text is None:
        return None
    try:
        return json.loads(text)
    except ValueError:
        return None


def _documents(chunks: list[Any]) -> int:
    """How many TextDocuments an entity holds (a recording logs its configuration once)."""
    n = 0
    for c in chunks:
        rb = c.to_record_batch()
        if "TextDocument:text" in rb.schema.names:
            col = rb.column(rb.schema.get_field_index("TextDocument:text")).to_pylist()
            n += sum(1 for v in col if v)
    return n


def _duplicate_cycle(rows: np.ndarray) -> int | None:
    """A cycle number that two rows of the record share (rows are in cycle order), if any;
    the final row (`records.FLAG_FINAL`) repeats its cycle by design and is not counted."""
    cyc = rows["cycle"][(rows["flags"] & records.FLAG_FINAL) == 0]
    same = np.flatnonzero(np.diff(cyc) == 0)
    return int(cyc[same[0]]) if same.size else None


def _columns(chunks: list[Any], index: str = layout.CYCLE,
             prefix: str = "") -> dict[str, np.ndarray]:
    """An AnyValues entity's components (one value per row) as arrays in the order of the
    `index` timeline, which is returned under its own name."""
    parts: dict[str, list[np.ndarray]] = {}
    for c in chunks:
        rb = c.to_record_batch()
        for i, name in enumerate(rb.schema.names):
            col = rb.column(i)
            if name == index and not hasattr(col.type, "value_type"):
                parts.setdefault(index, []).append(col.to_numpy(zero_copy_only=False))
            elif hasattr(col.type, "value_type") and name != "rerun.controls.RowId":
                parts.setdefault(prefix + name, []).append(
                    col.flatten().to_numpy(zero_copy_only=False))
    if not parts or index not in parts:
        return {}
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    order = np.argsort(cat[index], kind="stable")
    return {k: v[order] for k, v in cat.items()}


def _rows(chunks: list[Any]) -> np.ndarray | None:
    cols = _columns(chunks)
    if not cols:
        return None
    cyc = cols.pop(layout.CYCLE)
    n = cyc.size
    if any(v.size != n for v in cols.values()):
        return None  # a component missing from some rows: not one of ours
    return records.build(n, cycle=cyc,
                         **{k: v for k, v in cols.items() if k in records.NAMES})
