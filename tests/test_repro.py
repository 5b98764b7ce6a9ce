"""`maglev-hil reproduce`: every figure and table is written, and the numbers are the sim's."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from maglev_hil.sim import RunSpec, simulate

FIGURES = ("fig03_ft_state.png", "fig04_ft_input.png", "fig05_ppi_state.png",
           "fig06_ppi_input.png", "fig07_ft_state_zoom.png", "fig08_ppi_state_zoom.png",
           "fig12_ft_new_gains_state.png", "fig13_ft_new_gains_input.png")


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    proc = subprocess.run([sys.executable, "-m", "maglev_hil.cli", "reproduce", "--out",
                           str(out), "--runs", "2"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out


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
