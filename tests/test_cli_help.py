"""What `--help` promises (issue 14, item 6): every command listed in the main job's help,
each command's exit statuses exactly those its `main` can return, every option explained."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from maglev_hil import exitcodes
from maglev_hil.cli import build_parser
from maglev_hil.commands import COMMANDS, MAIN_JOB, first_sentence

#: What each command's `main` can return, as read from its code (the help must list these).
EXPECTED = {
    "run": (0, 2, 3, 4, 5),
    "simulate": (0, 1, 2, 5),
    "reproduce": (0, 2),
    "study": (0, 2, 4),
    "tune": (0, 1, 2),
    "metrics": (0, 2),
    "report": (0, 2),
    "rig": (0, 2, 4),
    "identify": (0, 2, 3, 4, 5),
    "hub": (0, 2, 4),
}


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "maglev_hil", *args], capture_output=True,
                          text=True, timeout=timeout)


def listed_statuses(help_text: str) -> list[int]:
    """The statuses of the "exit status:" block of a --help."""
    block = help_text.split("\nexit status:\n", 1)[1]
    return [int(m[1]) for m in re.finditer(r"^  (\d)  ", block, re.MULTILINE)]


def test_main_help_lists_every_command_with_its_summary():
    r = cli("--help")
    assert r.returncode == 0 and r.stderr == ""
    block = r.stdout.split("\ncommands (", 1)[1].split("\n\n", 1)[0]
    rows = {ln.split("  ")[1].strip(): ln for ln in block.splitlines()[1:]}
    assert set(rows) == {MAIN_JOB if n == "run" else n for n in COMMANDS}
    for name in COMMANDS:
        module, _ = build_parser(name)
        text = first_sentence(module.DESCRIPTION)
        assert rows[MAIN_JOB if name == "run" else name].endswith(f"  {text}")


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_commands_summary_is_one_short_sentence(name):
    module, _ = build_parser(name)
    text = first_sentence(module.DESCRIPTION)
    assert text.endswith(".") and len(text) <= 70 and ". " not in text, text


def test_every_command_declares_its_statuses():
    assert set(EXPECTED) == set(COMMANDS)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_commands_help_lists_exactly_the_statuses_it_can_return(name):
    module, parser = build_parser(name)
    assert tuple(module.EXIT_STATUSES) == EXPECTED[name]
    text = parser.format_help()
    assert listed_statuses(text) == list(EXPECTED[name])
    for status in EXPECTED[name]:  # each with the one table's meaning
        assert " ".join(exitcodes.MEANINGS[status].split()[:6]) in " ".join(text.split())


def test_the_help_the_user_sees_is_the_parsers():
    r = cli("simulate", "--help")
    assert r.returncode == 0 and listed_statuses(r.stdout) == list(EXPECTED["simulate"])


@pytest.mark.parametrize("args, status", [
    (["--transport", "virtual", "--free-run", "--duration", "1", "--inject", "stuck@200"],
     exitcodes.SAFETY_FAULT),
    (["--transport", "serial", "--port", "/dev/nonexistent"], exitcodes.TRANSPORT_ERROR),
    (["simulate", "--controller", "ppi", "--feedback", "true", "--discretization", "explicit",
      "--duration", "0.1"], exitcodes.DIVERGED),
    (["rig", "--port", "/dev/nonexistent"], exitcodes.TRANSPORT_ERROR),
    (["metrics", "/nonexistent.rrd"], exitcodes.BAD_INPUT),
    (["identify", "/nonexistent.npz"], exitcodes.BAD_INPUT),
], ids=["run-fault", "run-transport", "simulate-diverged", "rig-port", "metrics-file",
        "identify-file"])
def test_a_status_a_command_returns_is_in_its_list(args, status):
    r = cli(*args)
    assert r.returncode == status, r.stderr
    name = args[0] if args[0] in COMMANDS else "run"
    assert status in build_parser(name)[0].EXIT_STATUSES


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_option_has_a_help_text(name):
    _, parser = build_parser(name)
    missing = [a.option_strings or [a.dest] for a in parser._actions
               if not (a.help and a.help.strip())]
    assert missing == []
