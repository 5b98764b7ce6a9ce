"""Command-line entry: picks the command and parses its arguments; the work is in commands/.

    maglev-hil --transport NAME [options]   the main job: the 1 ms loop against a rig
    maglev-hil COMMAND [options]            simulate, reproduce, study, tune, metrics,
                                            report, rig, identify (`maglev-hil --help`)

Every error a user can cause ends in one line on stderr and a documented exit status
(maglev_hil.exitcodes); never a traceback.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence
from types import ModuleType

from maglev_hil import exitcodes
from maglev_hil.commands import COMMANDS, commands_help
from maglev_hil.commands._common import PROG, Parser, fail
from maglev_hil.config import ConfigError
from maglev_hil.deps import DependencyError


def build_parser(name: str) -> tuple[ModuleType, Parser]:
    """The command's module and its parser, complete: what `main` parses with (and what the
    tests walk)."""
    module = importlib.import_module(COMMANDS[name])
    parser = Parser(prog=PROG if name == "run" else f"{PROG} {name}",
                    description=module.DESCRIPTION, exit_statuses=module.EXIT_STATUSES,
                    more_help=commands_help if name == "run" else None)
    module.add_arguments(parser)
    return module, parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    name = argv[0] if argv and argv[0] in COMMANDS and argv[0] != "run" else "run"
    rest = argv[1:] if name != "run" else argv
    try:  # (a Ctrl-C while the command's modules load is no traceback either)
        module, parser = build_parser(name)
        return module.main(parser.parse_args(rest))
    except (ConfigError, DependencyError) as exc:
        return fail(str(exc))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return exitcodes.OK
    except BrokenPipeError:  # stdout closed early (`| head`): the rest of the output is moot
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return exitcodes.OK


if __name__ == "__main__":
    raise SystemExit(main())
