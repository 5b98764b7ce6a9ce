"""The dependencies that only some commands use, imported when those commands need them.

matplotlib (report, reproduce, study's plots), Dask (study), pycma (tune) and scipy
(identify) are ordinary
dependencies of maglev-hil, so `pip install .` brings them; they are imported late so that
the main job never pays for them. A missing or broken one (removed by hand, a half-upgraded
environment) is one line naming the package to install and exit status 2 (the CLI catches
`DependencyError`), before the command has done any work, never a traceback halfway.
"""

from __future__ import annotations

import importlib
from types import ModuleType


class DependencyError(ImportError):
    """A dependency cannot be imported: the message is one line naming the package."""


def require(module: str, package: str) -> ModuleType:
    """`module`, imported; DependencyError naming `package` (what pip installs) if it
    cannot be."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        why = " ".join(str(exc).split()) or type(exc).__name__
        raise DependencyError(f"{module} cannot be imported ({why}); it is a dependency of "
                              f"maglev-hil: pip install '{package}'") from None


def pyplot() -> ModuleType:
    """matplotlib.pyplot on the Agg backend (files only: no display is needed or opened)."""
    matplotlib = require("matplotlib", "matplotlib>=3.8")
    matplotlib.use("Agg")
    return require("matplotlib.pyplot", "matplotlib>=3.8")
