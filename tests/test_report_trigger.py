"""`report` as an engineer reads it (a faulted run flagged and kept out of the mean, the
differences against the first recording) and `--trigger` (the capture's rows are exactly
the window around the event, read back with the project's reader). Three short free runs
(one faulted, with two triggers) are made once, in parallel, and shared by every test."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from maglev_hil import cli, exitcodes, records
from maglev_hil.commands.metrics import complete_metrics, load_scores
from maglev_hil.metrics import NUMERIC_FIELDS, aggregate, record_metrics
from maglev_hil.records import FLAG_FINAL
from maglev_hil.telemetry.reader import read
from maglev_hil.telemetry.report import COLUMNS, differences, markdown
from maglev_hil.telemetry.scores import plant_of

MAIN = ["--transport", "virtual", "--free-run"]
PY = [sys.executable, "-m", "maglev_hil", *MAIN]
FAULT_PRE, FAULT_POST = 200, 100  # cycles: pre=0.2, post=0.1 at 1 kHz
X1_V, X1_PRE, X1_POST = -0.0002, 20, 30  # x1>-0.0002,pre=0.02,post=0.03


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("trig")
    cmds = {
        "f": [*PY, "--duration", "1.2", "--inject", "stuck@1000", "--record",
              str(d / "f.rrd"), "--log", str(d / "f.npz"), "--json",
              "--trigger", "fault,pre=0.2,post=0.1",
              "--trigger", f"x1>{X1_V},pre=0.02,post=0.03,out={d / 'x1.rrd'}"],
        "s1": [*PY, "--duration", "1", "--seed", "1", "--record", str(d / "s1.rrd")],
    }
    procs = {k: subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k, c in cmds.items()}
    done = {k: (p.communicate(timeout=180), p.returncode) for k, p in procs.items()}
    (f_out, f_err), f_rc = done["f"]
    assert f_rc == exitcodes.SAFETY_FAULT, f_err
    assert done["s1"][1] == exitcodes.OK, done["s1"][0][1]
    return {"dir": d, "summary": json.loads(f_out), "stderr": f_err,
            "log": records.load(d / "f.npz")}


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.size == b.size and all(
        np.array_equal(a[n], b[n], equal_nan=a.dtype[n].kind == "f") for n in records.NAMES)


def test_a_fault_trigger_keeps_the_window_before_the_fault_to_the_run_s_end(runs):
    log = runs["log"]
    i = int(np.flatnonzero(log["fault"] != 0)[0])  # the fault's row; the run ends after it
    rec = read(runs["dir"] / "f.trigger.rrd")
    rows = rec.rows
    assert rows.size == FAULT_PRE + 1 + 1  # 200 before, the fault's, the final safe row
    assert rows["cycle"][0] == log["cycle"][i] - FAULT_PRE
    assert rows["t_s"][0] == log["t_s"][i - FAULT_PRE] and rows["t_s"][-1] == log["t_s"][-1]
    assert rows["flags"][-1] & FLAG_FINAL
    assert _same(rows, log[i - FAULT_PRE:])  # the log's rows, bit for bit
    trig = rec.summary["trigger"]
    assert trig["cycle"] == int(log["cycle"][i]) and trig["cut_by_run_end"] is True
    line = next(t for t in runs["summary"]["telemetry"]["triggers"]
                if t["expression"].startswith("fault"))
    assert line["status"] == "written" and line["rows"] == rows.size
    assert f"{rows.size} rows written to" in runs["stderr"]


def test_a_threshold_trigger_keeps_exactly_pre_and_post(runs):
    log = runs["log"]
    hit = (log["y_m"] > X1_V) & ((log["flags"] & FLAG_FINAL) == 0)
    i = int(np.flatnonzero(hit)[0])
    assert i >= X1_PRE  # the whole pre window exists
    rows = read(runs["dir"] / "x1.rrd").rows
    assert rows.size == X1_PRE + 1 + X1_POST
    assert rows["t_s"][0] == log["t_s"][i - X1_PRE]
    assert rows["t_s"][-1] == log["t_s"][i + X1_POST]
    assert rows["cycle"][X1_PRE] == log["cycle"][i] and rows["y_m"][X1_PRE] > X1_V
    assert not np.any(rows["y_m"][:X1_PRE] > X1_V)
    assert _same(rows, log[i - X1_PRE:i + X1_POST + 1])


def test_a_trigger_marks_the_live_outputs_and_is_fed_in_any_blocks(runs, tmp_path):
    """In the logging process's place: the sinks fed the log in 7-row blocks; the output
    that would be live gets the trigger's event on its log."""
    from rerun.chunk import RrdReader

    from maglev_hil.files import Staged
    from maglev_hil.telemetry.options import Output
    from maglev_hil.telemetry.sink import RerunSink
    from maglev_hil.telemetry.trigger import TriggerSink, parse_trigger

    log = runs["log"]
    meta = read(runs["dir"] / "f.rrd").meta
    view = RerunSink(Output("record", str(tmp_path / "view.rrd")), meta,
                     staged=Staged(tmp_path / "view.rrd"))
    cap = tmp_path / "cap.rrd"
    sink = TriggerSink(parse_trigger(f"u<0.012,pre=0.005,post=0.004,out={cap}"), str(cap),
                       meta, Staged(cap), live=[view])
    for k in range(0, log.size, 7):
        view.write(log[k:k + 7])
        sink.write(log[k:k + 7])
    for s in (sink, view):
        s.close({})
    cyc = (log["flags"] & FLAG_FINAL) == 0
    i = int(np.flatnonzero(cyc & (log["u_cmd_v"] < 0.012))[0])
    assert _same(read(cap).rows, log[max(0, i - 5):i + 5])
    texts = [t for c in RrdReader(str(tmp_path / "view.rrd")).stream().to_chunks()
             if c.entity_path.lstrip("/") == "events"
             for t in c.to_record_batch().to_pydict().get("TextLog:text", [])]
    fired = [t[0] for t in texts if t and "trigger u<0.012 fired" in t[0]]
    assert fired == [f"trigger u<0.012 fired at cycle {int(log['cycle'][i])}, t = "
                     f"{float(log['t_s'][i]):.6f} s: the 0.005 s before and 0.004 s after go "
                     f"to {cap}"]


@pytest.mark.parametrize("expr, says", [
    ("x1>>3", "not a finite number"), ("y>1", "unknown field 'y'"), ("fault,pre=-1", "pre="),
    ("deadline,size=3", "not pre=S"), ("x1=3", "expected EVENT"), ("fault,out=a.npz", ".rrd"),
])
def test_a_bad_trigger_expression_is_one_line(expr, says):
    from maglev_hil.telemetry.options import TelemetryOptionError
    from maglev_hil.telemetry.trigger import parse_trigger

    with pytest.raises(TelemetryOptionError, match=says.replace(".", r"\.")) as e:
        parse_trigger(expr)
    assert "\n" not in str(e.value)


def test_a_bad_trigger_on_the_command_line_is_exit_2_before_the_run(tmp_path, capsys):
    """In-process (the main job stops at its options, before the logging process): one
    line, exit 2, no staged file left; a trigger with nowhere to write likewise."""
    rc = cli.main([*MAIN, "--trigger", "x1>>3", "--record", str(tmp_path / "r.rrd")])
    assert rc == exitcodes.BAD_INPUT
    assert capsys.readouterr().err.splitlines() == [
        "maglev-hil: error: --trigger x1>>3: '>3' is not a finite number (SI units: m, V, m/s)"]
    assert cli.main([*MAIN, "--trigger", "fault", "--record", str(tmp_path / "r.rrd"),
                     "--trigger", f"deadline,out={tmp_path / 'r.trigger.rrd'}"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.endswith("is also --trigger fault's file; give it out=FILE.rrd")
    assert os.listdir(tmp_path) == []  # nothing staged is left behind


def _scores(runs, *names):
    got = load_scores([runs["dir"] / f"{n}.rrd" for n in names])
    assert not isinstance(got, str), got
    return got


def test_a_faulted_run_is_flagged_and_kept_out_of_the_mean(runs, capsys):
    scores = _scores(runs, "s1", "f", "s1")  # the complete run twice: a spread of 0
    assert [bool(s["fault"]) for s in scores] == [False, True, False]
    assert "sensor stuck" in scores[1]["fault"]
    agg = aggregate(complete_metrics(scores))
    for k in NUMERIC_FIELDS:
        v = scores[0]["metrics"][k]
        if v is not None:
            assert agg[k]["n"] == 2 and agg[k]["mean"] == v and agg[k]["std"] == 0.0, k
    std = [s["metrics"]["std_residual_m"] for s in scores]
    assert std[1] != std[0] and agg["std_residual_m"]["mean"] != np.mean(std)
    md = markdown(scores, agg, [])
    row = next(ln for ln in md.splitlines() if ln.startswith("| f |"))
    assert "**FAULTED** (not in the mean)" in row
    mean = next(ln for ln in md.splitlines() if ln.startswith("| **mean ± std** (2 complete)"))
    assert f"| {std[0]:.4g} ± 0 |" in mean
    assert f"- **f**: {scores[1]['fault']}" in md
    assert cli.main(["metrics", *(str(runs["dir"] / f"{n}.rrd") for n in ("s1", "f")),
                     "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["runs"][1]["fault"] == scores[1]["fault"]
    assert out["aggregate"]["std_residual_m"] == {"mean": std[0], "std": None, "min": std[0],
                                                 "max": std[0], "n": 1}


def test_the_ab_table_is_the_difference_of_the_metrics_computed_directly(runs):
    scores = _scores(runs, "s1", "f")  # B faulted: its metrics are still compared
    direct = []
    for n in ("s1", "f"):
        rec = read(runs["dir"] / f"{n}.rrd")
        pc = plant_of(rec)
        direct.append(record_metrics(rec.rows, pc.params, pc.x0[0], 1e-3))
    (d,) = differences(scores)
    assert (d["a"], d["b"]) == ("s1", "f")
    for k, _ in COLUMNS:
        a, b = direct[0][k], direct[1][k]
        assert d["metrics"][k]["diff"] == b - a, k
        assert d["metrics"][k]["rel"] == (b - a) / abs(a), k
    md = markdown(scores, aggregate(complete_metrics(scores)), [])
    k = "std_residual_m"
    diff = direct[1][k] - direct[0][k]
    assert (f"| std residual [m] | {direct[0][k]:.4g} | {direct[1][k]:.4g} | {diff:+.4g} | "
            f"{diff / abs(direct[0][k]) * 100:+.1f} % |") in md
