"""A full disk for real: a command run with a small tmpfs mounted in a mount namespace of its
own (`unshare -m`; `-r` too when not root), so ENOSPC comes from the kernel, nothing is
mounted for anyone else and the mount goes away with the command."""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

_SCRIPT = """\
set -e
mount -t tmpfs -o size="$SIZE" tmpfs "$DIR"
if [ -n "$EXISTING" ]; then printf '%s' "$EXISTING" > "$DIR/$NAME"; fi
set +e
"$@" > "$OUT/stdout" 2> "$OUT/stderr"
echo $? > "$OUT/rc"
ls -A "$DIR" > "$OUT/ls"
if [ -e "$DIR/$NAME" ]; then cat "$DIR/$NAME" > "$OUT/kept"; fi
"""


@dataclass
class SmallDiskRun:
    returncode: int
    stdout: str
    stderr: str
    listing: list[str]  # the tmpfs's entries after the command
    kept: bytes | None  # NAME's bytes after the command (None: not there)


def run_on_small_disk(argv: list[str], directory: Path, name: str, size: str = "64k",
                      existing: str = "") -> SmallDiskRun:
    """Run argv with `directory` a tmpfs of `size`; `existing`: NAME's contents first."""
    out = directory.parent / f"{directory.name}.out"
    directory.mkdir()
    out.mkdir()
    env = {**os.environ, "DIR": str(directory), "OUT": str(out), "SIZE": size, "NAME": name,
           "EXISTING": existing}
    unshare = ["unshare", "-m", "--propagation", "private"]
    if os.geteuid() != 0:
        unshare.insert(1, "-r")
    p = subprocess.run([*unshare, "sh", "-c", _SCRIPT, "sh", *argv], capture_output=True,
                       text=True, timeout=180, env=env)
    assert p.returncode == 0, p.stderr  # the mount worked and the command ran
    kept = out / "kept"
    return SmallDiskRun(int((out / "rc").read_text()), (out / "stdout").read_text(),
                        (out / "stderr").read_text(), (out / "ls").read_text().split(),
                        kept.read_bytes() if kept.exists() else None)
