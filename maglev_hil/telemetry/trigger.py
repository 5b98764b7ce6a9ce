"""`--trigger`: a single-shot capture, as on a scope. The first event that matches keeps the
rows from `pre` seconds before it to `post` seconds after it as a recording of its own, and
is marked on the live outputs (a WARN line on their `events` log).

Grammar (docs/telemetry.md): ``EVENT[,pre=S][,post=S][,out=FILE.rrd]`` where EVENT is
``fault`` (the first cycle with a safety fault), ``deadline`` (the first cycle after one or
more skipped slots), or ``FIELD>V`` / ``FIELD<V`` (the first cycle whose FIELD, in SI units,
is past V; NaN never is). FIELD is a float field of the record (`records.FIELDS`) or one of
the short names in `ALIASES`. The window is counted in cycles, ``round(S / T)`` each side of
the event's cycle, so it holds exactly ``pre_n + 1 + post_n`` rows unless the run began
later or ended sooner (a fault ends the run: the final safe-command row closes the window).

A `TriggerSink` is a sink of the logging process (`logging.sinks.Sink`): its `write` only
compares and slices numpy arrays of the block it is handed, so the control loop, which
never waits on the logging process, never waits on it either. The capture is written by a
`RerunSink` of its own (a telemetry thread of the logging process) into a file staged
before the run (`files.Staged`), renamed into place when complete.
"""

from __future__ import annotations

import contextlib
import json
import math
import operator
import re
import sys
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maglev_hil.records import FIELDS, FLAG_FINAL
from maglev_hil.telemetry.options import Output, TelemetryOptionError

#: Short names for the fields a user thinks in (x1 is what the rig measures).
ALIASES = {"x1": "y_m", "x1_hat": "x1_hat_m", "x1_true": "x1_true_m", "x2": "x2_hat_mps",
           "u": "u_cmd_v", "u_ctrl": "u_ctrl_v"}
FLOAT_FIELDS = tuple(f.name for f in FIELDS if f.code == "d")
DEFAULT_PRE_S = DEFAULT_POST_S = 0.5
MAX_WINDOW_S = 60.0
SYNTAX = "EVENT[,pre=S][,post=S][,out=FILE.rrd] with EVENT fault, deadline, FIELD>V or FIELD<V"
_THRESHOLD = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*([<>])\s*(\S+)$")
#: How long close() waits for a capture to be in its file (as a --record file's close).
WRITE_WAIT_S = 25.0


@dataclass(frozen=True)
class Trigger:
    """One parsed --trigger: what fires it and the window it keeps."""

    text: str  # as given
    event: str  # fault, deadline or threshold
    field: str = ""  # threshold: the record field
    op: str = ""  # ">" or "<"
    value: float = math.nan
    pre_s: float = DEFAULT_PRE_S
    post_s: float = DEFAULT_POST_S
    out: str | None = None  # the file; None: beside --record (`default_out`)

    @property
    def what(self) -> str:
        return self.text.split(",", 1)[0].strip()


def _seconds(key: str, text: str, given: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not 0.0 <= v <= MAX_WINDOW_S:  # nan fails too
        raise TelemetryOptionError(f"--trigger {given}: {key}= must be seconds from 0 to "
                                   f"{MAX_WINDOW_S:g}, got {text!r}")
    return v


def parse_trigger(text: str) -> Trigger:
    """A --trigger expression (`SYNTAX`); TelemetryOptionError (one line) if it is not one."""
    head, *opts = [p.strip() for p in text.split(",")]
    kw: dict[str, Any] = {}
    for opt in opts:
        key, eq, val = opt.partition("=")
        if not eq or key not in ("pre", "post", "out") or key in kw:
            raise TelemetryOptionError(f"--trigger {text}: {opt!r} is not pre=S, post=S or "
                                       f"out=FILE.rrd (given once each); expected {SYNTAX}")
        if key == "out":
            if Path(val).suffix.lower() != ".rrd":
                raise TelemetryOptionError(f"--trigger {text}: out= must end in .rrd, got "
                                           f"{val!r}")
            kw["out"] = val
        else:
            kw[f"{key}_s"] = _seconds(key, val, text)
    if head in ("fault", "deadline"):
        return Trigger(text, head, **kw)
    m = _THRESHOLD.match(head)
    if m is None:
        raise TelemetryOptionError(f"--trigger {text}: expected {SYNTAX}")
    name, op, val = m.groups()
    field = ALIASES.get(name, name)
    if field not in FLOAT_FIELDS:
        raise TelemetryOptionError(
            f"--trigger {text}: unknown field {name!r}; give one of "
            f"{', '.join(sorted(ALIASES))} or a record field ({', '.join(FLOAT_FIELDS)})")
    try:
        value = float(val)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise TelemetryOptionError(f"--trigger {text}: {val!r} is not a finite number (SI "
                                   "units: m, V, m/s)")
    return Trigger(text, "threshold", field, op, value, **kw)


def default_out(record: str | None) -> str | None:
    """Beside --record FILE.rrd: FILE.trigger.rrd."""
    if record is None:
        return None
    p = Path(record)
    return str(p.with_name(p.stem + ".trigger.rrd"))


def first_event(trig: Trigger, block: np.ndarray, prev: tuple[int, int, int] | None
                ) -> int | None:
    """The index in `block` of the first row that fires `trig`, or None. `prev`: the
    cycle, slot and fault of the row before the block (None: the run's first block)."""
    cycles = (block["flags"] & FLAG_FINAL) == 0
    if trig.event == "fault":
        hit = block["fault"] != 0
    elif trig.event == "deadline":
        cyc, slot = block["cycle"].astype(np.int64), block["slot"].astype(np.int64)
        pc = np.concatenate(([prev[0] if prev else -2], cyc[:-1]))
        ps = np.concatenate(([prev[1] if prev else 0], slot[:-1]))
        hit = cycles & (cyc == pc + 1) & (slot - ps > 1)
    else:
        cmp: Callable[[Any, Any], Any] = operator.gt if trig.op == ">" else operator.lt
        with np.errstate(invalid="ignore"):
            hit = cycles & cmp(block[trig.field], trig.value)
    idx = np.flatnonzero(hit)
    return int(idx[0]) if idx.size else None


class TriggerSink:
    """One --trigger in the logging process (the module docstring has the contract)."""

    def __init__(self, trig: Trigger, out: str, meta: dict[str, Any], staged: Any,
                 live: Sequence[Any] = ()) -> None:
        """`staged`: the capture's `files.Staged`, made before the run; `live`: the live
        `RerunSink`s to mark the event on."""
        period_s = float((meta.get("run") or {}).get("period_s") or 1e-3)
        self.trigger, self.path, self.staged, self.live = trig, Path(out), staged, list(live)
        spec = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(trig).items()}  # JSON: no nan
        self.meta = {**meta, "trigger": spec | {"out": out}}
        self.pre_n = round(trig.pre_s / period_s)
        self.post_n = round(trig.post_s / period_s)
        self._before: deque[np.ndarray] = deque()
        self._before_rows = 0
        self._window: list[np.ndarray] = []
        self._post = 0
        self._prev: tuple[int, int, int] | None = None
        self.fired: dict[str, Any] | None = None  # cycle, t_s, row
        self.status = "armed"
        self.rows = 0
        self.error: str | None = None
        self._writer: threading.Thread | None = None

    def write(self, block: np.ndarray) -> None:
        """Look for the event, or collect the window after it: slices, never a wait."""
        if not block.size or self.status not in ("armed", "capturing"):
            return
        if self.status == "armed":
            i = first_event(self.trigger, block, self._prev)
            r = block[-1]
            self._prev = (int(r["cycle"]), int(r["slot"]), int(r["fault"]))
            if i is None:
                self._keep(block)
                return
            self._fire(block, i)
            block = block[i:]  # the event's row opens the post window
            self._window.append(block[:1 + self.post_n])
            self._post = block[:1 + self.post_n].size - 1
        else:
            take = block[:self.post_n - self._post]
            self._window.append(take)
            self._post += take.size
        if self._post >= self.post_n:
            self._emit(cut=False)

    def _keep(self, block: np.ndarray) -> None:
        """The last pre_n rows, as the blocks they came in (old blocks dropped whole)."""
        if not self.pre_n:
            return
        self._before.append(block)
        self._before_rows += block.size
        while self._before and self._before_rows - self._before[0].size >= self.pre_n:
            self._before_rows -= self._before.popleft().size

    def _fire(self, block: np.ndarray, i: int) -> None:
        self._keep(block[:i])
        before = np.concatenate(self._before) if self._before else block[:0]
        self._window = [before[max(0, before.size - self.pre_n):]]
        self._before.clear()
        r = block[i]
        t = float(r["t_s"])
        self.fired = {"cycle": int(r["cycle"]), "t_s": t if math.isfinite(t) else None}
        self.status = "capturing"
        text = (f"trigger {self.trigger.what} fired at cycle {int(r['cycle'])}"
                + (f", t = {t:.6f} s" if math.isfinite(t) else "")
                + f": the {self.trigger.pre_s:g} s before and {self.trigger.post_s:g} s "
                f"after go to {self.path}")
        for sink in self.live:
            mark = getattr(sink, "mark", None)
            if mark is not None:
                mark(int(r["cycle"]), t if math.isfinite(t) else 0.0, "WARN", text)

    def _emit(self, cut: bool) -> None:
        """Hand the window to a recording of its own, written on a telemetry thread."""
        from maglev_hil.telemetry.sink import RerunSink

        rows = np.concatenate(self._window)
        self._window = []
        self.rows = int(rows.size)
        self.status = "writing"
        assert self.fired is not None
        info = {**self.fired, "expression": self.trigger.text, "rows": self.rows,
                "first_cycle": int(rows["cycle"][0]), "last_cycle": int(rows["cycle"][-1]),
                "cut_by_run_end": cut}
        sink = RerunSink(Output("record", str(self.path)), self.meta, staged=self.staged)

        def write() -> None:
            try:
                sink.write(rows)
                sink.close({"trigger_json": json.dumps(info)})
                self.status = "written"
            except Exception as exc:  # noqa: BLE001 - the capture's failure, not the run's
                self.status, self.error = "failed", str(exc) or type(exc).__name__

        self._writer = threading.Thread(target=write, name="maglev-trigger", daemon=True)
        self._writer.start()

    def close(self, extra: dict[str, np.ndarray]) -> None:
        """A window the run's end cut short is written as it is; wait for the file."""
        if self.status == "capturing":
            self._emit(cut=True)
        if self._writer is not None:
            self._writer.join(WRITE_WAIT_S)
            if self._writer.is_alive():
                self.status, self.error = "failed", "not written in time"
        elif self.staged is not None:
            self.staged.discard()  # never fired: no file, an earlier one kept
        self._say()

    def _say(self) -> None:
        t = self.trigger
        if self.status == "written":
            msg = f"telemetry: --trigger {t.what}: {self.rows} rows written to {self.path}"
        elif self.status == "armed":
            msg = f"telemetry: --trigger {t.what}: never fired; nothing written"
        else:
            msg = f"warning: telemetry: --trigger {t.what}: {self.path}: {self.error}"
        with contextlib.suppress(OSError, ValueError):
            print(f"maglev-hil: {msg}", file=sys.stderr, flush=True)

    def report(self) -> dict[str, Any]:
        """The summary's line for this trigger (`options.summary`: "triggers")."""
        return {"kind": "trigger", "expression": self.trigger.text, "path": str(self.path),
                "status": self.status, "rows": self.rows, "error": self.error,
                **(self.fired or {"cycle": None, "t_s": None})}

    def abandoned(self) -> dict[str, Any]:
        """In the control process after the logging process died: the temporary removed
        unless the capture was put in place."""
        if self.staged is not None and not self.staged.committed():
            self.staged.discard()
        return self.report()
