"""Hostile recordings (issue 17): crafted stored settings, a file concatenated with itself and a
truncated file are each one line and exit status 2 from `simulate --from` and `metrics`, never
a traceback and never a merged run; a recording written by rerun-sdk 0.41 stays readable.

Before: duration "abc" or a list, x0 an int or 4 values, seed -1 or 1.5, period -1e-3,
discretization "evil" gave tracebacks in `simulate --from`, configs or run given as a list in
`metrics`; negative noise ran silently; a self-concatenated file was one run with every cycle
twice; under rerun-sdk 0.47 a file cut in half was read as a shorter run (exit 0).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from recording_helpers import RUN_041, SIM_041, craft, set_config_text, set_meta, set_run

from maglev_hil import exitcodes
from maglev_hil.telemetry.reader import RecordingError, read


def _cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "maglev_hil", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def _one_line_exit_2(r: subprocess.CompletedProcess[str], *words: str) -> None:
    assert r.returncode == exitcodes.BAD_INPUT, (r.returncode, r.stderr)
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr


@pytest.mark.parametrize("source", [SIM_041, RUN_041], ids=["simulate", "run"])
def test_a_recording_of_rerun_0_41_is_read_and_scored(source: Path):
    rec = read(source)
    assert rec.kind in ("simulate", "run") and rec.rows.size >= 50 and rec.summary
    r = _cli("metrics", source, "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    run = json.loads(r.stdout)["runs"][0]
    assert run["cycles"] == 51 if rec.kind == "simulate" else 50
    assert 0.0 < run["metrics"]["energy_j"] < 0.1


def test_a_recording_of_rerun_0_41_is_re_run_by_simulate_from():
    r = _cli("simulate", "--from", SIM_041, "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    out = json.loads(r.stdout)
    assert out["run"]["duration_s"] == 0.05 and out["run"]["seed"] == 0


SETTINGS: list[tuple[str, Any, str]] = [
    ("duration_s", "abc", "--duration: not a number"),
    ("duration_s", [1, 2], "--duration: expected a value, got list"),
    ("duration_s", -1.0, "--duration: must be a positive number"),
    ("x0", 3, "--x0: expected X1,X2"),
    ("x0", [0.0, 0.0, 0.0, 0.0], "--x0: expected a pair, got list"),
    ("x0", ["a", 0.0], "--x0: expected X1,X2"),
    ("seed", -1, "--seed: must be >= 0"),
    ("seed", 1.5, "--seed: not an integer"),
    ("period_s", -1e-3, "--period-s: must be a positive number"),
    ("discretization", "evil", "--discretization: 'evil' is not one of explicit, implicit"),
    ("mode", {"a": 1}, "--mode: expected a value, got dict"),
    ("noise_std_m", -1e-6, "--noise-std: must be >= 0"),
    ("command_resolution_v", True, "--command-resolution: expected a value, got bool"),
]


@pytest.mark.parametrize("key, value, words", SETTINGS,
                         ids=[f"{k}={v!r}"[:40] for k, v, _ in SETTINGS])
def test_crafted_stored_settings_are_one_line_in_simulate_from(tmp_path: Path, key: str,
                                                               value: Any, words: str):
    # (the noise is an override only where the run was given one)
    path = craft(tmp_path / "crafted.rrd", set_run(key, value, noise_std_given=True))
    _one_line_exit_2(_cli("simulate", "--from", path), f"--from {path}: its stored ", words)


def test_a_crafted_stored_config_is_the_loaders_one_line(tmp_path: Path):
    path = craft(tmp_path / "crafted.rrd", set_config_text("plant", "m_kg: 0.12", "m_kg: 1:30"))
    _one_line_exit_2(_cli("simulate", "--from", path),
                     f"--from {path}: its plant config: model.m_kg: expected float")
    _one_line_exit_2(_cli("metrics", path), f"{path}: its plant config: model.m_kg")


@pytest.mark.parametrize("key, value, words", [
    ("configs", ["plant"], "configs: expected a mapping, got list"),
    ("run", [1, 2], "run: expected a mapping, got list"),
    ("configs", {"plant": "text"}, "configs.plant: expected {file, text} strings"),
    ("kind", 7, "kind: expected a string"),
])
def test_a_malformed_configuration_document_is_one_line_in_metrics(tmp_path: Path, key: str,
                                                                   value: Any, words: str):
    path = craft(tmp_path / "crafted.rrd", set_meta(key, value))
    commands: list[tuple[str | Path, ...]] = [("metrics", path)]
    if key == "run":  # the reader refuses it for every command: two more of them, once
        commands += [("simulate", "--from", path), ("report", path, "--out", tmp_path / "r")]
    for args in commands:
        _one_line_exit_2(_cli(*args), f"{path}: its configuration document is malformed",
                         words)


def test_a_crafted_run_period_is_one_line_in_metrics(tmp_path: Path):
    path = craft(tmp_path / "crafted.rrd", set_run("period_s", "abc"), source=RUN_041)
    _one_line_exit_2(_cli("metrics", path), f"{path}: a stored setting")


@pytest.mark.parametrize("source", [SIM_041, RUN_041], ids=["simulate", "run"])
def test_a_file_concatenated_with_itself_is_refused_not_merged(tmp_path: Path, source: Path):
    twice = tmp_path / "twice.rrd"
    twice.write_bytes(source.read_bytes() * 2)
    with pytest.raises(RecordingError, match="refused, not merged"):  # 0.41 and 0.47 alike
        read(twice)
    for args in (("metrics", twice), ("simulate", "--from", twice)):
        _one_line_exit_2(_cli(*args), str(twice), "refused, not merged")


def test_two_different_recordings_in_one_file_are_refused(tmp_path: Path):
    both = tmp_path / "both.rrd"
    both.write_bytes(SIM_041.read_bytes() + RUN_041.read_bytes())
    _one_line_exit_2(_cli("metrics", both), str(both), "recordings")


@pytest.mark.parametrize("fraction", [0.3, 0.5])
def test_a_truncated_file_is_refused_in_one_line(tmp_path: Path, fraction: float):
    data = SIM_041.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(RecordingError, match="truncated"):
        read(cut)
    for args in (("metrics", cut), ("simulate", "--from", cut)):
        _one_line_exit_2(_cli(*args), str(cut), "truncated")


@pytest.mark.parametrize("fraction", [0.9, 0.99])
def test_a_file_cut_only_where_the_record_is_not_is_read_whole_with_a_warning(
        tmp_path: Path, fraction: float):
    """The fixture's last tenth is plot chunks and Rerun's footer: cut there, the file still
    holds the record, its configuration and its summary, so it is read as a stream (no
    footer), bit for bit the whole file's, and `metrics` says so in one warning line."""
    whole = read(SIM_041)
    data = SIM_041.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * fraction)])
    rec = read(cut)
    assert whole.note is None and rec.note is not None and "no Rerun footer" in rec.note
    assert rec.rows.tobytes() == whole.rows.tobytes()
    assert (rec.meta, rec.summary) == (whole.meta, whole.summary)
    assert rec.extras.keys() == whole.extras.keys()
    assert all(rec.extras[k].tobytes() == whole.extras[k].tobytes() for k in whole.extras)
    got, want = _cli("metrics", cut), _cli("metrics", SIM_041)
    assert (got.returncode, want.returncode) == (exitcodes.OK, exitcodes.OK), got.stderr
    assert got.stdout.replace(str(cut), "F") == want.stdout.replace(str(SIM_041), "F")
    (line,) = got.stderr.splitlines()
    assert line.startswith(f"maglev-hil: warning: {cut}: no Rerun footer"), line
    assert want.stderr == ""


def test_a_recording_without_its_summary_is_refused_as_truncated(tmp_path: Path):
    """A file cut at a frame boundary before the end-of-run summary (whatever the SDK says
    about it): the summary is the last thing a run writes, so its absence is the cut."""
    from maglev_hil.telemetry.options import Output
    from maglev_hil.telemetry.stream import Stream

    rec = read(SIM_041)
    path = tmp_path / "no-summary.rrd"
    s = Stream(Output("record", str(path)), rec.meta, "no-summary")
    s.send(rec.rows[: rec.rows.size // 2])
    s.flush(30.0)
    s.disconnect()
    with pytest.raises(RecordingError, match="truncated: it ends before the run's summary"):
        read(path)


@pytest.mark.parametrize("flaw", ["fewer rows than counted", "a negative cycle",
                                  "two final rows"])
def test_a_record_that_is_not_the_whole_run_is_refused_in_one_line(tmp_path: Path, flaw: str):
    """Written through the project's own stream (footer and all): a summary that counts
    more rows than the file holds, a cycle below 0, or the run's final command twice. The
    reader and `metrics` refuse each in one line, exit 2, never measuring what is there."""
    from maglev_hil import records
    from maglev_hil.telemetry.options import Output
    from maglev_hil.telemetry.stream import Stream

    rows = read(RUN_041).rows.copy()
    n, counted = rows.size, rows.size
    if flaw == "fewer rows than counted":
        counted = n + 40
    elif flaw == "a negative cycle":
        rows["cycle"][0] = -1
    else:
        rows["flags"][-2] |= records.FLAG_FINAL
    path = tmp_path / "flawed.rrd"
    s = Stream(Output("record", str(path)), read(RUN_041).meta, "flawed")
    s.send(rows)
    s.end({"record_rows": counted})
    s.flush(30.0)
    s.disconnect()
    words = {"fewer rows than counted": f"holds {n} of the run's {n + 40} rows",
             "a negative cycle": "a row of cycle -1",
             "two final rows": "2 rows are flagged as the run's final command"}[flaw]
    with pytest.raises(RecordingError, match="incomplete: "):
        read(path)
    _one_line_exit_2(_cli("metrics", path), str(path), words)
