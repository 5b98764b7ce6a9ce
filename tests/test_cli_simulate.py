"""`maglev-hil simulate` end to end: the real CLI in a subprocess, short runs.

Each sampled 1 s run takes a fraction of a second; the 10 s runs (needed for the 8..10 s
residual statistics) under a second each.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import yaml

from maglev_hil import exitcodes, records
from maglev_hil.config import CONFIG_DIR, DEFAULT_PLANT

CONTROLLERS = CONFIG_DIR / "controllers"
PPI = CONTROLLERS / "ppi.yaml"
METRIC_KEYS = ("settling_time_s", "mean_residual_m", "std_residual_m", "energy_j",
               "overshoot_m", "final_abs_x1_m")
SERIES = list(records.NAMES)  # the one record schema, as the main job's --log
OPTIONS = ("--plant", "--controller", "--mode", "--feedback", "--duration", "--period-s",
           "--discretization", "--noise-std", "--seed", "--x0", "--out", "--json")


def simulate(*args: str | Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "maglev_hil.cli", "simulate", *map(str, args)],
        capture_output=True, text=True, timeout=timeout, check=False,
    )


def _no_nan(token: str) -> float:
    raise AssertionError(f"non-finite number {token} in the JSON output")


def parse_json(stdout: str) -> dict:
    """The whole of stdout must be exactly one JSON object with only finite numbers."""
    obj = json.loads(stdout, parse_constant=_no_nan)
    assert isinstance(obj, dict)
    assert stdout.strip().count("\n") == 0, "more than one line on stdout"
    return obj


def assert_bad_input(r: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit 2, nothing on stdout, one error line on stderr (argparse's usage aside)."""
    assert r.returncode == exitcodes.BAD_INPUT, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    errors = [ln for ln in lines if "error" in ln]
    assert len(errors) == 1, r.stderr
    # the only other lines allowed are argparse's usage block
    others = [ln for ln in lines if ln not in errors]
    if others:
        assert others[0].startswith("usage:") and all(
            ln.startswith(" ") for ln in others[1:]), r.stderr
    for n in needles:
        assert n in errors[0], (n, errors[0])
    return errors[0]


# -- JSON output and exit statuses ---------------------------------------------------------
@pytest.mark.parametrize("name", ["ft_ppi_experiment", "ft_ppi_sim", "ppi"])
def test_stable_sampled_run_json(name):
    r = simulate("--controller", CONTROLLERS / f"{name}.yaml", "--duration", "1", "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    assert "Traceback" not in r.stderr
    out = parse_json(r.stdout)
    assert out["diverged"] is False
    assert out["diverged_at_s"] is None
    m = out["metrics"]
    for k in METRIC_KEYS:
        assert k in m, k
    # 1 s does not cover the 8..10 s window: residual stats are null, not NaN
    assert m["mean_residual_m"] is None and m["std_residual_m"] is None
    # the paper's 5 mm step settles well inside 1 s (NOTES.md: 0.045 .. 0.08 s continuous)
    assert isinstance(m["settling_time_s"], float) and 0.0 < m["settling_time_s"] < 0.3
    assert 0.0 <= m["final_abs_x1_m"] < 2.5e-4  # inside the 5 % band at the end
    assert m["energy_j"] is not None and math.isfinite(m["energy_j"])
    assert out["run"]["controller"] == name


def test_continuous_run_reaches_the_origin():
    # (7)+(15) explicitly: the default controller is the tuned one since issue 11
    r = simulate("--controller", str(CONFIG_DIR / "controllers" / "ft_ppi_experiment.yaml"),
                 "--mode", "continuous", "--duration", "0.1", "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    out = parse_json(r.stdout)
    assert out["diverged"] is False
    assert out["run"]["mode"] == "continuous" and out["run"]["feedback"] == "true"
    m = out["metrics"]
    assert 0.03 < m["settling_time_s"] < 0.06  # NOTES.md: 0.045 s for (7)+(15)
    assert m["final_abs_x1_m"] < 1e-15  # measured 9.9e-26 m at 0.1 s (finite-time law)


def test_explicit_ppi_at_1ms_diverges_without_nan():
    r = simulate("--controller", PPI, "--mode", "sampled", "--feedback", "true",
                 "--discretization", "explicit", "--duration", "1", "--json")
    assert r.returncode == exitcodes.DIVERGED, r.stderr
    assert "Traceback" not in r.stderr
    out = parse_json(r.stdout)  # raises on NaN / Infinity anywhere
    assert out["diverged"] is True
    assert isinstance(out["diverged_at_s"], float)
    assert 0.0 < out["diverged_at_s"] <= 0.01  # NOTES.md: within a few ms
    for k in METRIC_KEYS:
        assert k in out["metrics"], k


def test_diverged_csv_is_cut_at_the_divergence(tmp_path):
    path = tmp_path / "div.csv"
    r = simulate("--controller", PPI, "--feedback", "true", "--discretization", "explicit",
                 "--duration", "1", "--json", "--out", path)
    assert r.returncode == exitcodes.DIVERGED
    out = parse_json(r.stdout)
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == SERIES
    assert len(rows) - 1 == round(out["diverged_at_s"] / 1e-3)


def test_human_summary_of_a_diverged_run():
    r = simulate("--controller", PPI, "--feedback", "true", "--discretization", "explicit",
                 "--duration", "1")
    assert r.returncode == exitcodes.DIVERGED
    assert "DIVERGED" in r.stdout and "Traceback" not in r.stderr


def test_human_summary_mentions_settling_time():
    r = simulate("--duration", "1")
    assert r.returncode == exitcodes.OK, r.stderr
    assert "settling time" in r.stdout.lower()
    with pytest.raises(json.JSONDecodeError):
        json.loads(r.stdout)


# -- bad input: exit 2, one line, no traceback ----------------------------------------------
def _bad_controller(tmp_path: Path) -> Path:
    data = yaml.safe_load(PPI.read_text())
    data["gains"]["k4"] = 1.0
    path = tmp_path / "bad_controller.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _bad_plant(tmp_path: Path) -> Path:
    data = yaml.safe_load(DEFAULT_PLANT.read_text())
    del data["model"]["a"]
    path = tmp_path / "bad_plant.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _syntax_error(tmp_path: Path) -> Path:
    path = tmp_path / "syntax.yaml"
    path.write_text("name: [unclosed\n")
    return path


@pytest.mark.parametrize(
    "make_args, needles",
    [
        (lambda tp: ["--controller", _bad_controller(tp)], ["bad_controller.yaml", "gains.k4"]),
        (lambda tp: ["--plant", _bad_plant(tp)], ["bad_plant.yaml", "model.a"]),
        (lambda tp: ["--controller", _syntax_error(tp)], ["syntax.yaml"]),
        (lambda tp: ["--controller", tp / "missing.yaml"], ["missing.yaml"]),
        (lambda tp: ["--plant", tp / "missing.yaml"], ["missing.yaml"]),
        (lambda tp: ["--x0", "1,2,3"], ["--x0"]),
        (lambda tp: ["--x0", "abc"], ["--x0"]),
        (lambda tp: ["--x0", "nan,0"], ["--x0"]),
        (lambda tp: ["--duration", "-1"], ["--duration"]),
        (lambda tp: ["--duration", "0"], ["--duration"]),
        (lambda tp: ["--duration", "inf"], ["--duration"]),
        (lambda tp: ["--period-s", "0"], ["--period-s"]),
        (lambda tp: ["--noise-std", "-1"], ["--noise-std"]),
        (lambda tp: ["--noise-std", "x"], ["--noise-std"]),
        (lambda tp: ["--seed", "abc"], ["--seed"]),
        (lambda tp: ["--mode", "bogus"], ["--mode"]),
        (lambda tp: ["--feedback", "maybe"], ["--feedback"]),
        (lambda tp: ["--discretization", "tustin"], ["--discretization"]),
        (lambda tp: ["--out", tp / "file.txt"], ["--out", ".txt"]),
        (lambda tp: ["--out", tp / "no_such_dir" / "x.csv"], ["--out"]),
        (lambda tp: ["--x0", "0.02,0"], ["--x0"]),
        (lambda tp: ["--x0", "-0.01,0"], ["--x0"]),
        # an initial velocity outside envelope.x2_mps (5 m/s) is refused like a position
        (lambda tp: ["--x0", "0,10"], ["--x0"]),
        (lambda tp: ["--bogus-option"], ["--bogus-option"]),
    ],
    ids=["bad-controller", "bad-plant", "syntax-error", "missing-controller", "missing-plant",
         "x0-three", "x0-abc", "x0-nan", "duration-negative", "duration-zero", "duration-inf",
         "period-zero", "noise-negative", "noise-nan-text", "seed-text", "mode-bogus",
         "feedback-bogus", "tustin", "out-txt", "out-no-dir", "x0-outside-envelope",
         "x0-on-envelope", "v0-outside-envelope", "unknown-option"],
)
def test_bad_input_exits_2_with_one_line(tmp_path, make_args, needles):
    r = simulate("--duration", "0.05", *make_args(tmp_path), "--json")
    assert_bad_input(r, *needles)


def test_bad_out_suffix_writes_nothing(tmp_path):
    path = tmp_path / "file.txt"
    assert_bad_input(simulate("--duration", "0.05", "--out", path))
    assert not path.exists()


# -- time series files -------------------------------------------------------------------------
def test_out_csv_reads_back(tmp_path):
    path = tmp_path / "x.csv"
    r = simulate("--duration", "1", "--json", "--out", path)
    assert r.returncode == exitcodes.OK, r.stderr
    out = parse_json(r.stdout)
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == SERIES
    assert rows[1][SERIES.index("cycle")] == "0"  # integer columns are written as integers
    data = records.load(path)
    assert data.shape == (1001,)  # duration / period + 1
    for name in ("t_s", "y_m", "x1_true_m", "x2_true_mps", "u_cmd_v", "z"):
        assert np.all(np.isfinite(data[name])), name
    np.testing.assert_allclose(data["t_s"], np.arange(1001) * 1e-3, rtol=0, atol=1e-12)
    assert data["x1_true_m"][0] == -5.0e-3 and data["x2_true_mps"][0] == 0.0  # the paper's x0
    assert abs(data["x1_true_m"][-1]) == pytest.approx(out["metrics"]["final_abs_x1_m"],
                                                       rel=1e-12)
    assert np.array_equal(data["cycle"], np.arange(1001)) and data["cycle"].dtype == np.int64


def test_out_npz_reads_back(tmp_path):
    path = tmp_path / "x.npz"
    r = simulate("--duration", "1", "--out", path, "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    parse_json(r.stdout)
    with np.load(path) as z:
        assert set(SERIES) <= set(z.files)
        assert {"diverged", "diverged_at_s"} <= set(z.files)
        for name in SERIES:
            assert z[name].shape == (1001,), name
        assert z["cycle"].dtype == np.int64 and z["enable"].dtype == np.bool_
        assert not bool(z["diverged"])
        np.testing.assert_allclose(z["t_s"], np.arange(1001) * 1e-3, rtol=0, atol=1e-12)


def test_out_rows_follow_the_period(tmp_path):
    path = tmp_path / "p.npz"
    r = simulate("--duration", "0.5", "--period-s", "5e-4", "--out", path, "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    assert parse_json(r.stdout)["run"]["period_s"] == 5e-4
    with np.load(path) as z:
        assert z["t_s"].shape == (1001,)
        assert z["t_s"][-1] == pytest.approx(0.5)


def test_summary_mentions_the_written_file(tmp_path):
    path = tmp_path / "s.csv"
    r = simulate("--duration", "0.2", "--out", path)
    assert r.returncode == exitcodes.OK, r.stderr
    assert str(path) in r.stdout and path.exists()


# -- help ---------------------------------------------------------------------------------------
def test_help_lists_every_option_and_the_exit_statuses():
    r = simulate("--help")
    assert r.returncode == 0
    assert r.stderr == ""
    for opt in OPTIONS:
        assert opt in r.stdout, opt
    text = r.stdout.lower()
    assert "exit status" in text
    for status, word in ((0, "completed"), (1, "diverged"), (2, "bad input")):
        assert any(ln.strip().startswith(str(status)) and word in ln
                   for ln in text.splitlines()), (status, word)


def test_console_script_points_at_the_cli():
    eps = [ep for ep in metadata.entry_points(group="console_scripts") if ep.name == "maglev-hil"]
    assert len(eps) == 1 and eps[0].value == "maglev_hil.cli:main"


# -- seeds ---------------------------------------------------------------------------------------
def test_same_seed_same_json_different_seed_different_noise():
    # 10 s, so that the 8..10 s residual statistics exist
    a = simulate("--duration", "10", "--seed", "3", "--json")
    b = simulate("--duration", "10", "--seed", "3", "--json")
    c = simulate("--duration", "10", "--seed", "4", "--json")
    for r in (a, b, c):
        assert r.returncode == exitcodes.OK, r.stderr
    assert a.stdout == b.stdout
    ja, jc = parse_json(a.stdout), parse_json(c.stdout)
    sa, sc = ja["metrics"]["std_residual_m"], jc["metrics"]["std_residual_m"]
    assert isinstance(sa, float) and isinstance(sc, float)
    assert sa != sc
    # the measured residual cannot be quieter than the sensor (sigma = 4.32e-6 m) by much,
    # nor (for the Kalman-fed finite-time law) an order above it; measured 4.8e-6 m (seed 1)
    for s in (sa, sc):
        assert 3e-6 < s < 2e-5


def test_noise_std_zero_removes_the_seed_dependence():
    a = parse_json(simulate("--duration", "0.3", "--noise-std", "0", "--seed", "1",
                            "--json").stdout)
    b = parse_json(simulate("--duration", "0.3", "--noise-std", "0", "--seed", "2",
                            "--json").stdout)
    assert a["metrics"] == b["metrics"]
    assert a["run"]["noise_std_m"] == 0.0


@pytest.mark.parametrize(
    "args, needles",
    [(["--seed", "-1"], ["--seed"]),
     (["--duration", "1e300"], ["--duration", "samples"]),
     (["--period-s", "1e-13"], ["samples"]),
     (["--period-s", "5", "--duration", "1"], ["--period-s", "longer"])],
    ids=["seed-negative", "duration-huge", "step-tiny", "period-over-duration"],
)
def test_impossible_runs_are_refused_before_they_start(args, needles):
    assert_bad_input(simulate(*args, "--json"), *needles)


# -- a rig that is not the model: its own sensor, its own coil -----------------------------------
def _rig_file(tmp_path: Path, noise_std_m: float) -> Path:
    d = yaml.safe_load((CONFIG_DIR / "rigs" / "mismatched.yaml").read_text())
    d["sensor"]["noise_std_m"] = noise_std_m
    path = tmp_path / f"rig_{noise_std_m:g}.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def test_the_rig_files_sensor_noise_is_the_rigs_unless_noise_std_overrides_it(tmp_path):
    """--rig-plant FILE: the disc's sensor has the file's noise (the model's is the
    estimator's); 4.32e-6 and 4.32e-5 m once gave the same figures."""
    quiet, loud = _rig_file(tmp_path, 4.32e-6), _rig_file(tmp_path, 4.32e-5)
    jq = parse_json(simulate("--rig-plant", quiet, "--seed", "2", "--json").stdout)
    jl = parse_json(simulate("--rig-plant", loud, "--seed", "2", "--json").stdout)
    sq, sl = jq["metrics"]["std_residual_m"], jl["metrics"]["std_residual_m"]
    assert 4e-6 < sq < 6e-6 and 4e-5 < sl < 6e-5  # each the sensor's own noise, and a bit
    assert (jq["run"]["sensor_noise_std_m"], jl["run"]["sensor_noise_std_m"]) == (4.32e-6,
                                                                                  4.32e-5)
    over = parse_json(simulate("--rig-plant", loud, "--seed", "2", "--noise-std", "4.32e-6",
                               "--json").stdout)
    assert over["metrics"] == jq["metrics"]  # --noise-std: the user's, on the rig's sensor


def test_simulate_and_simulate_family_agree_on_a_rigs_energy(pc_and_ft):
    """The energy (16) of a --rig-plant run: the rig's own coil force (its a, gap, sign) on
    its effective input after the coil's lag, as simulate_family scores it (the model's law
    on the commanded voltage gave 1.4e-3 J against the family's 1.0e-2 J)."""
    from maglev_hil.config import load_rig_plant
    from maglev_hil.sim import RigFamily, RunSpec, simulate_family

    pc, cc = pc_and_ft
    path = CONFIG_DIR / "rigs" / "mismatched.yaml"
    rig = load_rig_plant(path)
    p, q = pc.params, rig.params
    fam = RigFamily(m_scale=q.m_kg / p.m_kg, a_scale=q.a / p.a, mu_scale=q.mu / p.mu,
                    gap_scale=q.gap0_m / p.gap0_m, force_rel=rig.force_n / (p.m_kg * p.g0_mps2),
                    coil_tau_s=rig.coil_tau_s)
    r = simulate_family(pc, cc, fam, [0], RunSpec(seed=0), rig_sensor=rig.sensor)
    j = parse_json(simulate("--rig-plant", path, "--controller", cc.source, "--seed", "0",
                            "--json").stdout)
    e_cli, e_fam = j["metrics"]["energy_j"], float(r.energy_j[0])
    assert 1e-3 < e_fam < 0.1  # (1.0e-2 J with the old default, 3.7e-2 J with the re-tuned one)
    # the same run and coil law; settling is taken on the true position here, on the measured
    # one there, so the sums may end a sample or two apart (here one: 0.5 %)
    assert e_cli == pytest.approx(e_fam, rel=1e-2)


def test_command_resolution_rounds_what_the_coil_gets(tmp_path):
    out = tmp_path / "r.npz"
    j = parse_json(simulate("--duration", "0.5", "--command-resolution", "0.001", "--out",
                            out, "--json").stdout)
    assert j["run"]["command_resolution_v"] == 0.001
    u = records.load(out)["u_cmd_v"]
    assert np.array_equal(u, np.round(u * 1000.0) * 1e-3) and np.unique(u).size > 5
    exact = parse_json(simulate("--duration", "0.5", "--json").stdout)
    assert exact["run"]["command_resolution_v"] == 0.0 and exact["metrics"] != j["metrics"]


@pytest.fixture(scope="module")
def pc_and_ft():
    from maglev_hil.config import load_controller, load_plant

    return load_plant(DEFAULT_PLANT), load_controller(CONTROLLERS / "ft_ppi_tuned.yaml")
