"""A recording's configuration: how it was made, carried inside the recording (`layout.CONFIG`,
one JSON document), so that a file alone says what ran and can be scored or run again.

The document: ``format`` (`FORMAT`), ``format_version``, ``kind`` ("run", "simulate", or
later "rig"), ``version`` (maglev-hil's), ``command`` (maglev-hil and its arguments),
``schema`` (the record's field names), ``configs`` (name -> {"file", "text"}: the plant,
controller and safety YAML as read when the run started) and ``run`` (the command's own
settings: transport, seed, rate, duration, simulate's mode ...). Building it reads the
config files (cheap, no Rerun).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from maglev_hil import __version__
from maglev_hil.records import NAMES

FORMAT = "maglev-hil-recording"
FORMAT_VERSION = 1
#: A config text larger than this is not embedded (the loader caps config files far lower).
MAX_CONFIG_BYTES = 1 << 20


def build(kind: str, configs: Mapping[str, str | Path | None], run: Mapping[str, Any],
          argv: list[str] | None = None) -> dict[str, Any]:
    """The configuration document of a recording; `configs` maps a name (plant, controller,
    safety) to the file that was loaded (its text is embedded). Plain JSON types only."""
    docs: dict[str, dict[str, str]] = {}
    for name, path in configs.items():
        if path is None:
            continue
        try:
            with open(path, "rb") as fh:
                data = fh.read(MAX_CONFIG_BYTES + 1)
        except OSError:
            continue  # the loader already read it; a file gone since is not embedded
        if len(data) <= MAX_CONFIG_BYTES:
            docs[name] = {"file": str(path), "text": data.decode("utf-8", "replace")}
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind,
            "version": __version__,
            "command": ["maglev-hil", *(sys.argv[1:] if argv is None else argv)],
            "schema": list(NAMES), "configs": docs, "run": _plain(dict(run))}


def dumps(meta: Mapping[str, Any]) -> str:
    return json.dumps(meta, indent=2, allow_nan=False, default=str)


def is_ours(meta: Any) -> bool:
    return isinstance(meta, dict) and meta.get("format") == FORMAT


def malformed(meta: Mapping[str, Any]) -> str | None:
    """What is wrong with the document's shape (None: nothing): `configs` a mapping of
    name -> {"file", "text"} strings, `run` a mapping, `kind` a string. The values are
    checked where they are used, by the command line's own validators (`simulate --from`)
    and the config loaders."""
    configs, run = meta.get("configs", {}), meta.get("run", {})
    if not isinstance(meta.get("kind", ""), str):
        return f"kind: expected a string, got {type(meta['kind']).__name__}"
    if not isinstance(run, Mapping):
        return f"run: expected a mapping, got {type(run).__name__}"
    if not isinstance(configs, Mapping):
        return f"configs: expected a mapping, got {type(configs).__name__}"
    for name, doc in configs.items():
        if not (isinstance(doc, Mapping) and isinstance(doc.get("text"), str)
                and isinstance(doc.get("file", ""), str)):
            return f"configs.{str(name)[:40]}: expected {{file, text}} strings"
    return None


class ConfigTexts:
    """The embedded configs as files again (a temporary directory, removed on exit), so the
    ordinary loaders and their checks read them: ``with ConfigTexts(meta) as paths:``."""

    def __init__(self, meta: Mapping[str, Any]) -> None:
        self._meta = meta
        self._tmp: tempfile.TemporaryDirectory[str] | None = None

    def __enter__(self) -> dict[str, Path]:
        self._tmp = tempfile.TemporaryDirectory(prefix="maglev-hil-config-")
        out: dict[str, Path] = {}
        for name, doc in (self._meta.get("configs") or {}).items():
            if not (isinstance(doc, dict) and isinstance(doc.get("text"), str)):
                continue
            p = Path(self._tmp.name) / f"{Path(str(name)).name}.yaml"
            p.write_text(doc["text"], encoding="utf-8")
            out[str(name)] = p
        return out

    def __exit__(self, *exc: object) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    """JSON-safe: paths as strings, tuples as lists, non-finite floats as None."""
    def conv(v: Any) -> Any:
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v
    return {str(k): conv(v) for k, v in d.items()}
