"""Crafted recordings: a real recording (tests/data, written by rerun-sdk 0.41) re-written with
the project's own writer (`telemetry.stream.Stream`) and its configuration document changed,
so each case differs from a good file in exactly the stored settings under test."""

from __future__ import annotations

import copy
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

DATA = Path(__file__).resolve().parent / "data"
#: Written by rerun-sdk 0.41 before the move to 0.47 (`maglev-hil simulate --duration 0.05
#: --record ...` and `maglev-hil --transport virtual --free-run --duration 0.05 --record ...`)
SIM_041 = DATA / "simulate-rerun-0.41.rrd"
RUN_041 = DATA / "run-rerun-0.41.rrd"


def craft(path: Path, mutate: Callable[[dict[str, Any]], None], source: Path = SIM_041) -> Path:
    """`source` re-written to `path` with `mutate` applied to its configuration document."""
    from maglev_hil.telemetry.options import Output
    from maglev_hil.telemetry.reader import read
    from maglev_hil.telemetry.stream import Stream

    rec = read(source)
    meta = _Crafted(copy.deepcopy(rec.meta), good=rec.meta)
    mutate(meta)
    s = Stream(Output("record", str(path)), meta, str(uuid.uuid4()))
    s.send(rec.rows)
    s.end(dict(rec.summary))
    s.flush(30.0)
    s.disconnect()
    return path


class _Crafted(dict):  # type: ignore[type-arg]
    """The crafted document as written (json reads the dict itself), while the writer's own
    look-ups (`get`: the run's period, its name) see the good one: a writer never produces
    such a file, only a crafted one has it."""

    def __init__(self, data: dict[str, Any], good: dict[str, Any]) -> None:
        super().__init__(data)
        self._good = good

    def get(self, key: Any, default: Any = None) -> Any:
        return self._good.get(key, default)


def set_run(key: str, value: Any, **more: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(meta: dict[str, Any]) -> None:
        meta["run"][key] = value
        meta["run"].update(more)

    return mutate


def set_meta(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(meta: dict[str, Any]) -> None:
        meta[key] = value

    return mutate


def set_config_text(name: str, old: str, new: str) -> Callable[[dict[str, Any]], None]:
    def mutate(meta: dict[str, Any]) -> None:
        text = meta["configs"][name]["text"]
        assert old in text, (name, old)
        meta["configs"][name]["text"] = text.replace(old, new, 1)

    return mutate
