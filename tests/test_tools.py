"""The tools in tools/: a bad option is one line on stderr and exit status 2, never a
traceback, and never a run that reports success on nothing; --help prints help."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parent.parent / "tools"


def _tool(name: str, *args: str, cwd: Path | None = None,
          env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(TOOLS / name), *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=120)


def _assert_one_line_exit_2(proc: subprocess.CompletedProcess[str]) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-500:], proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].strip(), proc.stderr
    assert "all invariants held" not in proc.stdout


def test_reproduce_paper_help_prints_usage_and_writes_nothing(tmp_path):
    proc = _tool("reproduce_paper.py", "--help", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage:") and "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == []  # no ./--help/ (nor anything else)


@pytest.mark.parametrize("args", [["docs-x", "0"], ["docs-x", "-3"], ["docs-x", "ten"],
                                  ["docs-x", "2", "extra"], ["--runs", "2"]])
def test_reproduce_paper_bad_arguments(tmp_path, args):
    proc = _tool("reproduce_paper.py", *args, cwd=tmp_path)
    _assert_one_line_exit_2(proc)
    assert list(tmp_path.iterdir()) == []


def test_reproduce_paper_unwritable_directory(tmp_path):
    (tmp_path / "file").write_text("x")
    _assert_one_line_exit_2(_tool("reproduce_paper.py", str(tmp_path / "file" / "sub"), "2"))


@pytest.mark.parametrize("args", [
    ["--runs", "0"], ["--runs", "-1"], ["--runs", "many"], ["--ref-runs", "0"],
    ["--duration", "0"], ["--duration", "-1"], ["--duration", "nan"], ["--duration", "inf"],
    ["--controllers", "nosuch"], ["--controllers", ""], ["--controllers", "ppi,"],
    ["--runs", "100000", "--duration", "10000"],
])
def test_bench_sim_bad_options(args):
    _assert_one_line_exit_2(_tool("bench_sim.py", *args))


@pytest.mark.parametrize("args", [
    ["--controller", "nosuch"], ["--controller", "ft_ppi_sim", "--rigs", "0"],
    ["--seeds", "-1"], ["--duration", "1"], ["--duration", "nan"], ["--bias-rate-std", "0"],
    ["--controller", "ppi", "--bias-rate-std", "x"], ["--tables", "force,nosuch"],
])
def test_bench_disturbance_bad_options(args):
    _assert_one_line_exit_2(_tool("bench_disturbance.py", *args))


@pytest.mark.parametrize("args", [["--number", "0"], ["--number", "-5"], ["--number", "1e3"],
                                  ["--repeat", "0"], ["--repeat", "-1"]])
def test_bench_protocol_bad_options(args):
    _assert_one_line_exit_2(_tool("bench_protocol.py", *args))


@pytest.mark.parametrize("args", [["--minutes", "0"], ["--minutes", "nan"],
                                  ["--sides", "both"], ["--sides", ""],
                                  ["--minutes", "0.1", "--warmup-s", "6"]])
def test_bench_rig_memory_bad_options(args):
    _assert_one_line_exit_2(_tool("bench_rig_memory.py", *args))


def test_gen_vectors_out_in_missing_directory():
    _assert_one_line_exit_2(_tool("gen_vectors.py", "--out", "/nonexistent/x"))


def test_gen_vectors_out_is_a_directory(tmp_path):
    _assert_one_line_exit_2(_tool("gen_vectors.py", "--out", str(tmp_path)))
    _assert_one_line_exit_2(_tool("gen_vectors.py", "--check", "--out", str(tmp_path)))


def test_gen_vectors_writes_where_asked(tmp_path):
    out = tmp_path / "v.json"
    proc = _tool("gen_vectors.py", "--out", str(out))
    assert proc.returncode == 0 and out.read_text().startswith("{"), proc.stderr
    assert _tool("gen_vectors.py", "--check", "--out", str(out)).returncode == 0


@pytest.mark.parametrize("args", [["--inputs", "-5"], ["--inputs", "0"], ["--inputs", "x"],
                                  ["--seed", "one"]])
def test_fuzz_protocol_bad_options(args):
    _assert_one_line_exit_2(_tool("fuzz_protocol.py", *args, "--no-c"))


def test_fuzz_protocol_without_gcc_says_so(tmp_path):
    # PATH without gcc: the C run cannot be built; one line pointing to --no-c
    proc = _tool("fuzz_protocol.py", "--inputs", "10", env={"PATH": str(tmp_path)})
    _assert_one_line_exit_2(proc)
    assert "--no-c" in proc.stderr


@pytest.mark.parametrize("inputs", ["2", "3", "200"])
def test_fuzz_protocol_small_runs_pass(inputs):
    # 2 and 3 (seed 1) end the serial stream on a noise input without a delimiter: it must
    # be decided and counted, not left pending and reported as an uncounted input
    proc = _tool("fuzz_protocol.py", "--inputs", inputs, "--no-c")
    assert proc.returncode == 0 and "all invariants held" in proc.stdout, proc.stderr
    assert f"inputs: {inputs}\n" in proc.stdout  # as many as asked, not one more


# -- help texts -------------------------------------------------------------------------------
ARGPARSE_TOOLS = sorted(p.name for p in TOOLS.glob("*.py")  # the tools, not their helpers
                        if "argparse" in (t := p.read_text()) and "__main__" in t)


@pytest.mark.parametrize("name", ARGPARSE_TOOLS)
def test_a_tools_help_carries_its_whole_docstring(name):
    """--help printed only the docstring's first line, cut mid-sentence: now all of it."""
    import ast

    doc = ast.get_docstring(ast.parse((TOOLS / name).read_text()))
    assert doc
    proc = _tool(name, "--help")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    shown = {ln.strip() for ln in proc.stdout.splitlines()}
    missing = [ln.strip() for ln in doc.splitlines() if ln.strip() not in shown]
    assert missing == [], missing
    first = doc.split("\n\n")[0]
    assert first.rstrip().endswith("."), first  # the lead paragraph is whole sentences


def test_check_recording_prints_figures_with_sensible_precision():
    import importlib.util

    spec = importlib.util.spec_from_file_location("check_recording", TOOLS / "check_recording.py")
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.figure(0.1283199999999997, "us") == "0.1283 us"
    assert tool.figure(1234.5678, "us") == "1235 us"
    assert tool.figure(21.0, "us") == "21 us"
    assert tool.figure(None, "us") == "n/a" and tool.figure(float("nan"), "us") == "n/a"


def test_check_viewer_a_run_shorter_than_two_cycles_is_a_bad_option():
    _assert_one_line_exit_2(_tool("check_viewer.py", "--duration", "0.001"))
