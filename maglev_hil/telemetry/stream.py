"""The Rerun side of one telemetry output: open its recording stream, send blocks of records
and the end of the run. Imported only on a telemetry thread of the logging process (or of
the offline writer's child), never in the control process.

What a block becomes: the record verbatim (`rr.AnyValues`, SI, every row); one
`rr.Scalars` entity per plot with all its series (`plots`; a live output sends their
min/max envelope); the events as `rr.TextLog` and their markers. One `rr.send_columns`
(one chunk) per entity per send, on the cycle, rig-time (rounded ns) and wall-clock
timelines.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np

from maglev_hil.telemetry import layout, plots
from maglev_hil.telemetry import meta as meta_mod
from maglev_hil.telemetry.options import Output

APPLICATION_ID = "maglev-hil"
#: A served recording is kept in the server's memory for late viewers, at most this much.
SERVER_MEMORY_LIMIT = "512MiB"
#: Event markers on the time plots: legend name, colour, marker shape.
MARKER_STYLE = {"fault": ("fault", [230, 40, 40], "cross"),
                "disarm": ("coils off", [240, 150, 20], "diamond"),
                "deadline": ("deadline miss", [200, 200, 40], "down")}
#: The fault that ends a run drawn larger than the deadline misses around it.
MARKER_SIZE = {"fault": 12.0, "disarm": 9.0}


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


def _limits(meta: dict[str, Any], period_ns: int) -> plots.Limits:
    """The plots' constant lines from the run's configuration (its safety file as
    embedded, the noise setting); a line whose figure is unknown is left out (NaN)."""
    run = meta.get("run", {})
    noise = run.get("noise_std_m")
    u_min = u_max = x1_max = math.nan
    try:
        from maglev_hil.safety import DEFAULT_SAFETY, load_safety

        with meta_mod.ConfigTexts(meta) as paths:
            cfg = load_safety(paths.get("safety", DEFAULT_SAFETY))
        u_min, u_max, x1_max = cfg.min_v, cfg.max_v, cfg.x1_max_m
    except Exception:  # noqa: BLE001 - the lines are cosmetic; the run checked its config
        pass
    return plots.Limits(u_min, u_max, x1_max,
                        float(noise) if isinstance(noise, int | float) else math.nan,
                        period_ns)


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
        self.period_ns = int(round(period_s * 1e9))
        self.free_run = bool(run.get("free_run"))
        self.deriver = layout.Deriver(self.period_ns, self.free_run, _fault_names())
        self.plotter = plots.Plotter(_limits(meta, self.period_ns))
        self.live = output.live
        self.chunks = 0  # send_columns calls: one chunk each
        #: a wall-clock timeline only where rows follow a wall-clock schedule
        self.wall = not self.free_run and meta.get("kind", "run") == "run"
        self.wall0_ns: int | None = None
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
        for p in plots.PLOTS:
            rec.log(p.entity, rr.SeriesLines(names=list(p.series)), static=True)
        for path, _, name in layout.RIG_PLOTS.values():
            rec.log(path, rr.SeriesLines(names=name), static=True)
        for kind, path in layout.MARKERS.items():
            name, color, shape = MARKER_STYLE[kind]
            rec.log(path, rr.SeriesPoints(names=name, colors=color, markers=shape,
                                          marker_sizes=MARKER_SIZE.get(kind, 6.0)),
                    static=True)

    def send(self, block: np.ndarray) -> None:
        """One block of records (consecutive rows, `records.DTYPE`): the record verbatim,
        one chunk per plot (a live output: their min/max envelope), the events and their
        markers."""
        if not block.size:
            return
        rr, d = self.rr, self.deriver
        cyc = block["cycle"].astype(np.int64)
        t_ns = layout.rig_time_ns(block["t_s"])
        wall = self._wall_ns(block)

        def idx(rows: np.ndarray | None = None) -> list[Any]:
            c, tt = (cyc, t_ns) if rows is None else (cyc[rows], t_ns[rows])
            ix = [rr.TimeColumn(layout.CYCLE, sequence=c),
                  rr.TimeColumn(layout.RIG_TIME, duration=tt.astype("timedelta64[ns]"))]
            if wall is not None:
                w = wall if rows is None else wall[rows]
                ix.append(rr.TimeColumn(layout.WALL_TIME,
                                        timestamp=w.astype("datetime64[ns]")))
            return ix

        self._send(layout.RECORD, idx(), rr.AnyValues.columns(
            **{name: block[name] for name in layout.RECORD_FIELDS}))
        ok, err = d.period_error(block)
        for entity, (mask, values) in self.plotter.values(block, ok, err).items():
            rows = np.arange(block.size) if mask is None else np.flatnonzero(mask)
            if self.live:
                sub, values = plots.envelope(values)
                rows = rows[sub]
            if rows.size and not np.all(np.isnan(values)):
                self._send(entity, idx(rows), rr.Scalars.columns(scalars=values))
        self._events(d.events(block))
        d.advance(block)
        self.last = (int(cyc[-1]), float(t_ns[-1]) * 1e-9)

    def _send(self, entity: str, indexes: list[Any], columns: Any) -> None:
        self.rec.send_columns(entity, indexes=indexes, columns=columns)
        self.chunks += 1

    def _wall_ns(self, block: np.ndarray) -> np.ndarray | None:
        """The wall-clock timeline [ns since the epoch]: each row's wake-up (the slot's
        deadline plus its latency), anchored on the clock when the first block arrived
        (so to within the logging process's drain delay, ~20 ms). None in free-run and
        for a simulation (no wall-clock schedule)."""
        if not self.wall:
            return None
        rel = (block["slot"].astype(np.int64) * self.period_ns
               + block["wake_latency_ns"].astype(np.int64))
        if self.wall0_ns is None:
            self.wall0_ns = time.time_ns() - int(rel[-1])
        return self.wall0_ns + rel

    def send_events(self, events: list[layout.Event]) -> None:
        """Events from outside the record (a --trigger that fired) on the events log."""
        self._events(events)

    def _events(self, events: list[layout.Event]) -> None:
        if not events:
            return
        rr = self.rr
        self._send(
            layout.EVENTS,
            [rr.TimeColumn(layout.CYCLE, sequence=[e.cycle for e in events]),
             rr.TimeColumn(layout.RIG_TIME,
                           duration=layout.rig_time_ns([e.t_s for e in events])
                           .astype("timedelta64[ns]"))],
            rr.TextLog.columns(text=[e.text for e in events],
                               level=[e.level for e in events]))
        for kind, entity in layout.MARKERS.items():
            marked = [e for e in events if e.marker == kind]
            if marked:
                self._send(entity, [
                    rr.TimeColumn(layout.CYCLE, sequence=[e.cycle for e in marked]),
                    rr.TimeColumn(layout.RIG_TIME,
                                  duration=layout.rig_time_ns([e.t_s for e in marked])
                                  .astype("timedelta64[ns]"))],
                    rr.Scalars.columns(scalars=np.zeros(len(marked))))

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
            if "t_ns" in cols and prefix != "timing":  # the rig's integer ns, as they are
                index.append(rr.TimeColumn(layout.RIG_TIME, duration=cols["t_ns"].astype(
                    np.int64).astype("timedelta64[ns]")))
            self._send(layout.extra_entity(prefix), index, rr.AnyValues.columns(**cols))
            if prefix == "rig":
                for name, (path, scale, _) in layout.RIG_PLOTS.items():
                    if name in cols:
                        self._send(path, index, rr.Scalars.columns(
                            scalars=cols[name].astype(np.float64) * scale))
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
