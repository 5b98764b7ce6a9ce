"""One module per command: each has `DESCRIPTION`, `EXIT_STATUSES` (the statuses its `main`
can return: its --help lists exactly those), `add_arguments(parser)` and
`main(args) -> exit status`. `maglev_hil.cli` only dispatches.

The first sentence of a DESCRIPTION is the command's one-line summary in `maglev-hil --help`
(`first_sentence`), so it is short and has no ". " inside."""

from __future__ import annotations

import importlib

#: command name -> module (the main job has no name: it is what runs without one)
COMMANDS = {
    "run": "maglev_hil.commands.run",
    "simulate": "maglev_hil.commands.simulate",
    "reproduce": "maglev_hil.commands.reproduce",
    "study": "maglev_hil.commands.study",
    "tune": "maglev_hil.commands.tune",
    "metrics": "maglev_hil.commands.metrics",
    "report": "maglev_hil.commands.report",
    "rig": "maglev_hil.commands.rig",
    "identify": "maglev_hil.commands.identify",
    "hub": "maglev_hil.commands.hub",
}

#: How the main job is invoked (it has no command name), as the commands block shows it.
MAIN_JOB = "--transport NAME"


def first_sentence(description: str) -> str:
    """The first sentence of a command's DESCRIPTION."""
    first, sep, _ = description.partition(". ")
    return first + "." if sep else description


def commands_help() -> str:
    """The "commands:" block of the main job's --help, made from COMMANDS and each module's
    DESCRIPTION (so a new command is listed, and a changed one described, without an edit
    here). Imports every command module: call it only when the help is shown."""
    rows = [(MAIN_JOB if name == "run" else name,
             first_sentence(importlib.import_module(module).DESCRIPTION))
            for name, module in COMMANDS.items()]
    width = max(len(label) for label, _ in rows)
    lines = ["commands ('maglev-hil COMMAND --help' shows each one's options):"]
    lines += [f"  {label:<{width}}  {text}" for label, text in rows]
    return "\n".join(lines) + "\n"
