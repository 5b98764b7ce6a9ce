"""The Rerun side of one telemetry output: open its recording stream, send blocks of records
and the end of the run. Imported only on a telemetry thread of the logging process (or of
the offline writer's child), never in the control process.

What a block becomes (`layout`): per plotted field an `rr.Scalars` column on the cycle and
rig-time timelines; the derived series; the record verbatim (`rr.AnyValues`); the events as
`rr.TextLog`. One `rr.send_columns` per entity per block.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from maglev_hil.records import FLAG_FINAL, FLAG_FRAME
from maglev_hil.telemetry import layout
from maglev_hil.telemetry import meta as meta_mod
from maglev_hil.telemetry.options import Output

APPLICATION_ID = "maglev-hil"
#: A served recording is kept in the server's memory for late viewers, at most this much.
SERVER_MEMORY_LIMIT = "512MiB"


def import_rerun() -> Any:
    """rerun, with the SDK's own log lines off unless RUST_LOG asks for them (our warnings
    say what happened, in one line each)."""
    os.environ.setdefault("RUST_LOG", "off")
    import rerun

    return rerun


def _fault_names() -> dict[int, str]:
    try:
        from maglev_hil.safety import FaultKind

        return {int(k): k.name for k in FaultKind}
    except Exception:  # noqa: BLE001 - names are cosmetic
        return {}


class Stream:
    """One output's recording stream. The constructor connects (which may take seconds for
    an unreachable viewer: call it on a telemetry thread)."""

    def __init__(self, output: Output, meta: dict[str, Any], recording_id: str,
                 phase: Any = None, file_path: Any = None) -> None:
        """`phase(name)` (optional) is told "connecting" just before the sink is attached
        (which waits for an unreachable viewer) and "sending" once it is. `file_path`: where
        a record output really writes (its staged temporary)."""
        rr = self.rr = import_rerun()
        from maglev_hil.telemetry.blueprint import default_blueprint

        run = meta.get("run", {})
        period_s = float(run.get("period_s") or 1e-3)
        self.deriver = layout.Deriver(int(round(period_s * 1e9)), bool(run.get("free_run")),
                                      _fault_names())
        self.last: tuple[int, float] = (0, 0.0)
        rec = self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        if output.kind == "record":  # into the staged temporary, if one was made
            sink: Any = rr.FileSink(str(file_path or output.target))
        elif output.kind in ("serve", "web"):  # web: the relay its page reads from
            sink = rr.RelayServerSink(bind_ip=output.host, port=output.relay_port,
                                      server_memory_limit=SERVER_MEMORY_LIMIT)
        else:
            sink = rr.GrpcSink(output.url)
        blueprint = default_blueprint(output.live)
        if phase is not None:
            phase("connecting")
        rec.set_sinks(sink, default_blueprint=blueprint)
        if phase is not None:
            phase("sending")
        rec.send_recording_name(_name(meta))
        rec.log(layout.CONFIG, rr.TextDocument(meta_mod.dumps(meta)), static=True)
        for path in layout.plotted_entities():
            rec.log(path, rr.SeriesLines(names=path.rsplit("/", 1)[1]), static=True)

    def send(self, block: np.ndarray) -> None:
        """One block of records (consecutive rows, `records.DTYPE`)."""
        if not block.size:
            return
        rr, rec, d = self.rr, self.rec, self.deriver
        cyc = block["cycle"].astype(np.int64)
        t = np.nan_to_num(block["t_s"].astype(np.float64))
        flags = block["flags"].astype(np.int64)

        def idx(mask: np.ndarray | None = None) -> list[Any]:
            c, tt = (cyc, t) if mask is None else (cyc[mask], t[mask])
            return [rr.TimeColumn(layout.CYCLE, sequence=c),
                    rr.TimeColumn(layout.RIG_TIME, duration=tt)]

        every = idx()
        cycles = (flags & FLAG_FINAL) == 0
        timing = idx(cycles) if not cycles.all() else every

        def scalars(path: str, ix: list[Any], values: np.ndarray) -> None:
            if values.size and not np.all(np.isnan(values)):
                rec.send_columns(path, indexes=ix, columns=rr.Scalars.columns(scalars=values))

        for group, names in layout.PLOTS.items():
            for name in names:
                v = block[name].astype(np.float64)
                if group in layout.TIMING_GROUPS:
                    scalars(layout.entity(group, name), timing, v[cycles])
                else:
                    scalars(layout.entity(group, name), every, v)
        ends = np.array([0, block.size - 1])
        scalars(layout.SETPOINT, idx(np.isin(np.arange(block.size), ends)),
                np.zeros(np.unique(ends).size))
        ok, err = d.period_error(block)
        if ok.any():
            scalars(layout.PERIOD_ERROR, idx(ok), err.astype(np.float64))
        scalars(layout.FRAME, every, ((flags & FLAG_FRAME) != 0).astype(np.float64))
        scalars(layout.SLOTS_SKIPPED, every,
                (block["slot"].astype(np.int64) - cyc).astype(np.float64))
        rec.send_columns(layout.RECORD, indexes=every, columns=rr.AnyValues.columns(
            **{name: block[name] for name in layout.RECORD_FIELDS}))
        self._events(d.events(block))
        d.advance(block)
        self.last = (int(cyc[-1]), float(t[-1]))

    def _events(self, events: list[layout.Event]) -> None:
        if not events:
            return
        rr = self.rr
        self.rec.send_columns(
            layout.EVENTS,
            indexes=[rr.TimeColumn(layout.CYCLE, sequence=[e.cycle for e in events]),
                     rr.TimeColumn(layout.RIG_TIME, duration=[e.t_s for e in events])],
            columns=rr.TextLog.columns(text=[e.text for e in events],
                                       level=[e.level for e in events]))

    def end(self, extra: dict[str, Any]) -> None:
        """The whole-run extras: 1-D arrays named PREFIX_NAME (`layout.EXTRA_PREFIXES`) as
        the entity PREFIX_record, the rest as the summary document (``*_json`` strings
        embedded as JSON); a fault line as an event."""
        rr = self.rr
        groups: dict[str, dict[str, np.ndarray]] = {}
        for k, v in extra.items():
            prefix, _, name = k.partition("_")
            if prefix in layout.EXTRA_PREFIXES and name and np.ndim(v) == 1:
                groups.setdefault(prefix, {})[name] = np.asarray(v)
        for prefix, arrays in groups.items():
            n = min(a.size for a in arrays.values())
            if not n:
                continue
            cols = {k: a[:n] for k, a in arrays.items()}
            index = [rr.TimeColumn(layout.extra_row_timeline(prefix), sequence=np.arange(n))]
            if "t_ns" in cols and prefix != "timing":
                index.append(rr.TimeColumn(layout.RIG_TIME,
                                           duration=cols["t_ns"].astype(np.float64) * 1e-9))
            self.rec.send_columns(layout.extra_entity(prefix), indexes=index,
                                  columns=rr.AnyValues.columns(**cols))
            if prefix == "rig":
                for name, path in layout.RIG_PLOTS.items():
                    if name in cols:
                        self.rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(
                            scalars=cols[name].astype(np.float64)))
        doc = summary_document(extra)
        self.rec.log(layout.SUMMARY, rr.TextDocument(meta_mod.dumps(doc)), static=True)
        if doc.get("fault_line"):
            c, t = self.last
            self._events([layout.Event(c, t, "ERROR", str(doc["fault_line"]))])

    def flush(self, timeout_s: float) -> None:
        """Everything sent so far delivered to the sink; RuntimeError after timeout_s."""
        self.rec.flush(timeout_sec=timeout_s)

    def disconnect(self) -> None:
        self.rec.disconnect()


def summary_document(extra: dict[str, Any]) -> dict[str, Any]:
    """The non-array extras as plain JSON (``NAME_json`` strings parsed, as NAME)."""
    import json

    doc: dict[str, Any] = {}
    for k, v in extra.items():
        if np.ndim(v) != 0:
            continue
        v = v.item() if isinstance(v, np.generic | np.ndarray) else v
        if k.endswith("_json") and isinstance(v, str):
            try:
                doc[k[: -len("_json")]] = json.loads(v)
            except ValueError:
                doc[k] = v
        elif isinstance(v, bool | int | float | str) or v is None:
            doc[k] = v if not (isinstance(v, float) and v != v) else None
    return doc


def _name(meta: dict[str, Any]) -> str:
    run = meta.get("run", {})
    what = run.get("controller") or "run"
    where = run.get("transport") or run.get("mode") or ""
    return f"maglev-hil {meta.get('kind', 'run')}: {what}" + (f" on {where}" if where else "")
