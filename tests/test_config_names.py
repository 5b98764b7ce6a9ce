"""Packaged configs by name from any directory (issue 14, item 6): `--controller ppi`,
`--plant paper`, `--safety default`, `study must-show`, `--rig-plant mismatched`; a path is
still a path; an unknown name is one line listing the packaged names, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from maglev_hil import exitcodes
from maglev_hil.cli import build_parser
from maglev_hil.config import CONFIG_DIR, packaged_names


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "maglev_hil", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def error_line(r: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, r.stderr
    return lines[0]


#: Every config option of every command: (command, option, a packaged name, its folder).
OPTIONS = [
    ("run", "--plant", "paper_delayed", "plant"),
    ("run", "--controller", "ppi", "controllers"),
    ("run", "--safety", "default", "safety"),
    ("run", "--rig-plant", "mismatched", "rigs"),
    ("run", "--rig-plant", "paper_delayed", "plant"),
    ("simulate", "--plant", "paper", "plant"),
    ("simulate", "--controller", "ft_ppi_sim", "controllers"),
    ("simulate", "--rig-plant", "mismatched", "rigs"),
    ("tune", "--plant", "paper_delayed", "plant"),
    ("rig", "--plant", "paper_delayed", "plant"),
    ("study", None, "must-show", "studies"),
]
REQUIRED = {"run": ["--transport", "virtual"], "tune": ["--controller-type", "ppi", "--out",
                                                        "x.yaml"], "study": ["--out", "x"]}


@pytest.mark.parametrize("command, option, name, kind", OPTIONS,
                         ids=[f"{c}-{o or 'config'}-{n}" for c, o, n, _ in OPTIONS])
def test_every_config_option_takes_a_packaged_name(tmp_path, monkeypatch, command, option,
                                                   name, kind):
    monkeypatch.chdir(tmp_path)
    _, parser = build_parser(command)
    given = [option, name] if option else [name]
    args = parser.parse_args([*REQUIRED.get(command, []), *given])
    dest = option.lstrip("-").replace("-", "_") if option else "config"
    assert getattr(args, dest) == CONFIG_DIR / kind / f"{name}.yaml"
    assert name in parser.format_help()  # the help lists the names it takes


def test_the_main_job_and_simulate_run_on_names_from_another_directory(tmp_path):
    r = cli("--transport", "virtual", "--free-run", "--duration", "0.2", "--plant", "paper",
            "--controller", "ppi", "--safety", "default", "--rig-plant", "mismatched",
            "--json", cwd=tmp_path)
    assert r.returncode == exitcodes.OK, r.stderr
    run = json.loads(r.stdout)["run"]
    assert run["controller_file"] == str(CONFIG_DIR / "controllers" / "ppi.yaml")
    assert run["plant_file"] == str(CONFIG_DIR / "plant" / "paper.yaml")
    assert run["safety_file"] == str(CONFIG_DIR / "safety" / "default.yaml")
    r = cli("simulate", "--controller", "ppi", "--rig-plant", "mismatched", "--duration",
            "0.2", "--json", cwd=tmp_path)
    assert r.returncode == exitcodes.OK, r.stderr
    assert json.loads(r.stdout)["run"]["controller"] == "ppi"


def test_study_and_rig_load_what_a_name_names(tmp_path):
    # the study file is read (its own names resolved) before --out is refused
    (tmp_path / "taken").write_text("")
    r = cli("study", "must-show", "--out", "taken", "--no-plots", cwd=tmp_path)
    assert r.returncode == exitcodes.BAD_INPUT and "--out taken" in error_line(r)
    # the plant is loaded before the port is opened
    r = cli("rig", "--plant", "paper_delayed", "--port", "/dev/nonexistent", cwd=tmp_path)
    assert r.returncode == exitcodes.TRANSPORT_ERROR and "/dev/nonexistent" in error_line(r)


def test_an_unknown_name_is_one_line_listing_the_packaged_names(tmp_path):
    r = cli("simulate", "--controller", "pi", cwd=tmp_path)
    assert r.returncode == exitcodes.BAD_INPUT and r.stdout == ""
    line = error_line(r)
    assert "--controller" in line and "'pi'" in line
    for name in packaged_names("controllers"):
        assert name in line
    r = cli("--transport", "virtual", "--rig-plant", "nosuch", cwd=tmp_path)
    line = error_line(r)
    assert r.returncode == exitcodes.BAD_INPUT
    assert all(n in line for n in [*packaged_names("rigs"), *packaged_names("plant")])


def test_a_path_is_still_a_path_and_a_file_in_the_directory_wins(tmp_path):
    r = cli("simulate", "--plant", "nosuch.yaml", cwd=tmp_path)
    assert r.returncode == exitcodes.BAD_INPUT
    assert "nosuch.yaml: no such config file" in error_line(r)
    # a file named like a packaged config, in the current directory: that file is read
    (tmp_path / "ppi").write_text("not: a controller\n")
    r = cli("simulate", "--controller", "ppi", cwd=tmp_path)
    assert r.returncode == exitcodes.BAD_INPUT
    assert error_line(r).startswith("maglev-hil: error: ppi: ")
    rel = Path("sub") / "mine.yaml"
    (tmp_path / "sub").mkdir()
    (tmp_path / rel).write_text((CONFIG_DIR / "controllers" / "ppi.yaml").read_text())
    r = cli("simulate", "--controller", str(rel), "--duration", "0.1", "--json", cwd=tmp_path)
    assert r.returncode == exitcodes.OK, r.stderr
