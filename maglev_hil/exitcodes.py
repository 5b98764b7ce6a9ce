"""The documented exit statuses of every maglev-hil command, and what each means.

Each command module declares the statuses its `main` can return (`EXIT_STATUSES`); its
`--help` lists exactly those, with the meanings of `MEANINGS`, so that the help cannot
promise a status the command never gives nor hide one it does (README lists them too).
"""

from __future__ import annotations

import textwrap
from collections.abc import Iterable

OK = 0  # the run completed, or the user stopped it (SIGINT/SIGTERM)
DIVERGED = 1  # the simulated state left its envelope
BAD_INPUT = 2  # a bad config, option or file (argparse's usage errors are 2 as well)
SAFETY_FAULT = 3  # the safety supervisor latched a fault and stopped the run
TRANSPORT_ERROR = 4  # the transport could not be opened or failed (port, bus, version)
LOG_INCOMPLETE = 5  # the run ended but its record is incomplete (log file or logging process)

#: One meaning per status, worded to hold for every command that can return it.
MEANINGS: dict[int, str] = {
    OK: "done: the run or the work completed, or the user stopped it (SIGINT/SIGTERM: "
        "coils commanded 0 V, logs closed)",
    DIVERGED: "diverged: a simulated state left the plant's envelope (tune: on some rig, "
              "with the best gains found)",
    BAD_INPUT: "bad input: a config (one line naming the file and the key), an option, a "
               "file, or a dependency that cannot be imported",
    SAFETY_FAULT: "a safety fault stopped the run (one line naming it; the rig's own faults "
                  "included)",
    TRANSPORT_ERROR: "a link could not be opened or failed: the rig's port or bus (the main "
                     "job sends the safe command first), or study's --scheduler",
    LOG_INCOMPLETE: "the run ended but its record is incomplete (a --log or --record file "
                    "could not be written, or the logging process died); the summary says "
                    "how many rows are missing. Also: the logging process could not start, "
                    "and nothing was run",
}

HELP_WIDTH = 88  # columns of the hand-laid parts of --help (descriptions, epilogs)


def help_text(statuses: Iterable[int]) -> str:
    """The "exit status:" block of a command's --help: the given statuses, in order."""
    lines = ["exit status:"]
    for status in sorted(set(statuses)):
        lines += textwrap.wrap(MEANINGS[status], HELP_WIDTH, initial_indent=f"  {status}  ",
                               subsequent_indent="     ")
    return "\n".join(lines) + "\n"
