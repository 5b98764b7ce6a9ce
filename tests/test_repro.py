"""`maglev-hil reproduce`: every figure and table is written, and the numbers are the sim's."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from maglev_hil import repro
from maglev_hil.sim import RunSpec, simulate

FIGURES = ("fig03_ft_state.png", "fig04_ft_input.png", "fig05_ppi_state.png",
           "fig06_ppi_input.png", "fig07_ft_state_zoom.png", "fig08_ppi_state_zoom.png",
           "fig12_ft_new_gains_state.png", "fig13_ft_new_gains_input.png")


@pytest.fixture(scope="module")
def reproduce_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    proc = subprocess.run([sys.executable, "-m", "maglev_hil.cli", "reproduce", "--out",
                           str(out), "--runs", "2"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out, proc


@pytest.fixture(scope="module")
def reproduced(reproduce_run):
    return reproduce_run[0]


def test_every_figure_is_a_png(reproduced):
    for name in FIGURES:
        data = (reproduced / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name


def test_tables_hold_the_simulators_numbers(reproduced, plant_cfg, controllers):
    r = json.loads((reproduced / "results.json").read_text())
    assert r["continuous"]["ft_ppi_sim"]["below_1e-20_from_s"] < 0.1
    for name in ("ft_ppi_sim", "ft_ppi_experiment", "ppi"):
        assert r["sampled_true"][name]["explicit"]["diverged"] is True
        assert r["sampled_true"][name]["implicit"]["diverged"] is False
    rec = simulate(plant_cfg, controllers["ppi"], RunSpec(duration_s=10.0, seed=0))
    assert r["table_ii"]["ppi"]["final_abs_x1_m"] == pytest.approx(abs(rec.x1[-1]), rel=1e-12)
    assert r["table_iii"]["ppi"]["std_residual_m"]["n"] == 2
    md = (reproduced / "results.md").read_text()
    assert "| settling_time_s [s] |" in md and "0.27" in md  # ours beside the paper's


def test_unwritable_output_is_one_line(tmp_path):
    target = tmp_path / "file"
    target.write_text("x")
    proc = subprocess.run([sys.executable, "-m", "maglev_hil.cli", "reproduce", "--out",
                           str(target / "sub")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


@pytest.mark.parametrize("runs", ["0", "-3", "x"])
def test_bad_runs_is_one_line(tmp_path, runs):
    proc = subprocess.run([sys.executable, "-m", "maglev_hil.cli", "reproduce", "--out",
                           str(tmp_path), "--runs", runs], capture_output=True, text=True)
    assert proc.returncode == 2 and "--runs" in proc.stderr and "Traceback" not in proc.stderr


def test_tables_depend_only_on_the_inputs(reproduce_run, tmp_path):
    # A full reproduce takes ~10 s, too long to run twice here; instead: results.md is a
    # function of results.json alone (which holds no clock), and writing it again gives the
    # same bytes. (Two full runs on one machine were compared by hand: identical.)
    out, proc = reproduce_run
    r = json.loads((out / "results.json").read_text())
    assert "seconds" not in r and r["runs"] == 2
    assert (out / "results.md").read_text() == repro.render_markdown(r)
    repro.write_tables(tmp_path, r)
    for name in ("results.md", "results.json"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name
    # the wall time is reported, on stdout, and nowhere in the tables
    assert re.search(r"results\.json to .* in \d+\.\d s$", proc.stdout.strip()), proc.stdout
    assert "took" not in (out / "results.md").read_text()


def test_figures_have_their_panels(reproduced):
    # the input figures carry a zoomed panel and the 1 ms figure three labelled panels:
    # taller images than one panel would make (7 x 2.6 in per panel at 110 dpi)
    def height(name: str) -> int:
        data = (reproduced / name).read_bytes()
        return int.from_bytes(data[20:24], "big")  # PNG IHDR height

    for name in ("fig04_ft_input.png", "fig06_ppi_input.png", "fig13_ft_new_gains_input.png",
                 "sampled_1ms_implicit.png"):
        assert height(name) >= int(3 * 2.6 * 110) - 2, name


def test_table_ii_is_quoted_once_as_the_paper_prints_it():
    """Table II's mean residuals are 2.32e-5 (FT) and 4.87e-5 m (P-PI); the tuner's
    references, the study's bounds and the documents quote maglev_hil.paper, some once
    quoted them ten times too small."""
    from pathlib import Path

    from maglev_hil.paper import PAPER_TABLE_II
    from maglev_hil.tuning import TARGETS

    ft, pi = PAPER_TABLE_II["ft_ppi_experiment"], PAPER_TABLE_II["ppi"]
    assert (ft["mean_residual_m"], pi["mean_residual_m"]) == (2.32e-5, 4.87e-5)
    assert repro.PAPER_TABLE_II is PAPER_TABLE_II
    assert TARGETS["ft_ppi"] == (ft["settling_time_s"], 6.0e-6, ft["mean_residual_m"])
    assert TARGETS["ppi"] == (pi["settling_time_s"], pi["std_residual_m"],
                              pi["mean_residual_m"])
    docs = Path(__file__).resolve().parent.parent / "docs"
    study = (docs / "control-study.md").read_text()
    assert "(target: 2.32e-5, 1.00e-5 (6e-6), 0.27)" in study
    assert "(target: 4.87e-5, 9.13e-6, 0.22)" in study
    assert "| mean_residual_m [m] | -2.46e-09 | 2.32e-05 | -6.31e-09 | 4.87e-05 |" in (
        docs / "paper" / "results.md").read_text()
