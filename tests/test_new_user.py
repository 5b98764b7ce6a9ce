"""What a new user hit (issue 7, point 6): each of these failed before and passes now."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
import venv
from pathlib import Path

import yaml

from maglev_hil import exitcodes
from maglev_hil.config import DEFAULT_PLANT

ROOT = Path(__file__).resolve().parent.parent


def cli(*args: str, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "maglev_hil", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd)


def one_error_line(r: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, r.stderr
    return lines[0]


def test_simulate_from_rest_at_the_set_point_is_not_a_traceback():
    r = cli("simulate", "--x0", "0,0", "--duration", "1", "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    out = json.loads(r.stdout)
    assert out["diverged"] is False and out["metrics"]["settling_time_s"] is None
    assert out["metrics"]["std_residual_m"] is None or out["metrics"]["std_residual_m"] >= 0


def test_a_plant_starting_at_x1_zero_is_not_a_traceback(tmp_path: Path):
    cfg = yaml.safe_load(DEFAULT_PLANT.read_text())
    cfg["initial_state"]["x1_m"] = 0.0
    plant = tmp_path / "zero.yaml"
    plant.write_text(yaml.safe_dump(cfg))
    r = cli("simulate", "--plant", plant, "--duration", "0.5")
    assert r.returncode == exitcodes.OK and "Traceback" not in r.stderr, r.stderr
    r = cli("--transport", "virtual", "--free-run", "--duration", "0.5", "--plant", plant,
            "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    assert json.loads(r.stdout)["metrics"]["settling_time_s"] is None


def test_negative_x0_is_accepted_as_written_in_the_help():
    r = cli("simulate", "--x0", "-5e-3,0", "--duration", "0.2", "--json")
    assert r.returncode == exitcodes.OK, r.stderr
    assert json.loads(r.stdout)["run"]["x0"][0] == -5e-3


def test_inject_help_lists_every_kind_and_an_index_past_the_run_is_refused():
    from maglev_hil.rig.injections import INJECTIONS

    r = cli("--help")
    assert r.returncode == 0
    flat = re.sub(r"-\s+", "-", " ".join(r.stdout.split()))  # argparse wraps at hyphens
    for kind in INJECTIONS:
        assert kind.name in flat, kind.name
    r = cli("--transport", "virtual", "--free-run", "--duration", "1", "--inject", "stuck@5000")
    assert r.returncode == exitcodes.BAD_INPUT
    assert "past the end of the run" in one_error_line(r)


def test_usage_shows_transport_as_required():
    r = cli("--help")
    usage = " ".join(r.stdout.split("\n\n")[0].split())
    assert "--transport NAME" in usage and "[--transport NAME]" not in usage
    r = cli()
    assert r.returncode == exitcodes.BAD_INPUT
    assert "required: --transport" in one_error_line(r)


def test_continuous_mode_does_not_call_the_true_residual_measured():
    r = cli("simulate", "--mode", "continuous", "--duration", "10", "--period-s", "1e-3")
    assert r.returncode == exitcodes.OK, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if "residual" in ln]
    assert lines and all("(true)" in ln and "measured" not in ln for ln in lines)
    r = cli("simulate", "--mode", "continuous", "--duration", "10", "--period-s", "1e-3",
            "--json")
    out = json.loads(r.stdout)
    # the ideal sensor's residual is the converged state's, far below the sensor noise
    assert out["run"]["residual_of"] == "true" and abs(out["metrics"]["std_residual_m"]) < 1e-9


def test_a_closed_stdout_is_no_broken_pipe_traceback():
    for args in (["simulate", "--duration", "0.5"],
                 ["--transport", "virtual", "--free-run", "--duration", "0.5"]):
        p = subprocess.run(f"{sys.executable} -m maglev_hil {' '.join(args)} | head -1",
                           shell=True, capture_output=True, text=True, timeout=120)
        assert "BrokenPipe" not in p.stderr and "Traceback" not in p.stderr, p.stderr
        assert len(p.stdout.splitlines()) == 1


def test_a_second_ctrl_c_is_no_traceback_and_the_log_is_complete(tmp_path: Path):
    log = tmp_path / "run.npz"
    p = subprocess.Popen([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                          "--free-run", "--duration", "600", "--progress", "--log", str(log)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stderr is not None
    while "cycles" not in (line := p.stderr.readline()):  # the loop runs: a progress line
        assert line, "the run ended before its first progress line"
    p.send_signal(signal.SIGINT)
    time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == exitcodes.OK, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert f"{log} (" in out and log.exists()
    assert "(SIGINT)" in out


def test_log_says_where_it_wrote(tmp_path: Path):
    log = tmp_path / "run.csv"
    r = cli("--transport", "virtual", "--free-run", "--duration", "0.3", "--log", log)
    assert r.returncode == exitcodes.OK, r.stderr
    assert f"log               {log} (301 rows, written)" in r.stdout


def test_a_non_editable_install_runs_from_another_directory(tmp_path: Path):
    """`pip install .` (not -e): the wheel built the way pip builds it for a user, in a fresh
    virtual environment without the `wheel` package (pip's isolated build, with only what
    [build-system] requires); installed, the main job and simulate run from an unrelated
    directory with the packaged default configs."""
    build = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]
    assert not any(r.split(">")[0].strip() == "wheel" for r in build["requires"])
    builder = tmp_path / "builder"  # a new user's venv: pip and nothing else
    venv.create(builder, with_pip=True)
    bpy = builder / "bin" / "python"
    no_wheel = subprocess.run([bpy, "-c", "import wheel"], capture_output=True)
    assert no_wheel.returncode != 0  # (ensurepip installs no `wheel`)
    dist = tmp_path / "dist"
    r = subprocess.run([bpy, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist),
                        str(ROOT)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = dist.glob("maglev_hil-*.whl")
    # installed where the dependencies are (the system site), the project from its wheel
    # (--ignore-installed: the system site's editable install of the same version is not it)
    env_dir = tmp_path / "venv"
    # (with the builder's pip, `--python`: a second ensurepip would only cost time)
    venv.create(env_dir, system_site_packages=True, with_pip=False)
    py = env_dir / "bin" / "python"
    r = subprocess.run([bpy, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                        "--ignore-installed", str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    where = subprocess.run([py, "-c", "import maglev_hil, sys; print(maglev_hil.__file__)"],
                           capture_output=True, text=True, cwd=elsewhere, env=env, check=True)
    assert str(env_dir) in where.stdout, where.stdout  # not the source tree
    script = env_dir / "bin" / "maglev-hil"
    for args in (["--transport", "virtual", "--free-run", "--duration", "0.5", "--json"],
                 ["simulate", "--duration", "0.5", "--json"]):
        r = subprocess.run([script, *args], capture_output=True, text=True, cwd=elsewhere,
                           env=env, timeout=120)
        assert r.returncode == exitcodes.OK, r.stderr
        assert json.loads(r.stdout)["diverged"] is False


def test_version_matches_the_package():
    from maglev_hil import __version__

    for args in ([], ["simulate"], ["reproduce"]):
        r = cli(*args, "--version")
        assert r.returncode == 0 and r.stdout.strip() == f"maglev-hil {__version__}"


def test_a_safety_config_wider_than_the_plant_or_the_watchdog_exits_2(tmp_path: Path):
    for name, text in (("volts", "voltage: {max_v: 1.0e6}\n"),
                       ("blind", "sensor: {timeout_s: 1000.0}\n"),
                       ("envelope", "position: {x1_max_m: 0.02}\n")):
        f = tmp_path / f"{name}.yaml"
        f.write_text(text)
        r = cli("--transport", "virtual", "--free-run", "--duration", "0.1", "--safety", f)
        assert r.returncode == exitcodes.BAD_INPUT and str(f) in one_error_line(r)
        assert r.stdout == ""


def test_ctrl_c_during_start_up_arms_nothing_and_is_no_traceback(tmp_path: Path):
    """SIGINT while the pre-flight check runs (after the real-time set-up's last line, before
    Arm): one line saying nothing was armed, exit 0, no traceback, no summary."""
    log = tmp_path / "run.npz"
    p = subprocess.Popen([sys.executable, "-m", "maglev_hil", "--transport", "virtual",
                          "--duration", "5", "--log", str(log)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stderr is not None
    seen = []
    while not (line := p.stderr.readline()).startswith("rt: gc"):  # the pre-flight is next
        assert line, f"the run ended before its real-time set-up: {seen}"
        seen.append(line)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == exitcodes.OK, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert ("maglev-hil: stopped during start-up (SIGINT): nothing was armed, the coils were "
            "never driven") in err.splitlines()
    assert out == ""
