"""Output files written safely: a private temporary beside the target, renamed onto it only
when it is complete.

    out = Staged("run.npz")        # .run.npz.<random>.tmp, created O_EXCL, mode 0600
    ... write out.temp ...
    out.commit()                   # fsync, the umask's mode, rename onto run.npz
    # or out.discard(): the temporary removed, run.npz as it was

    with staged("study.md") as f:  # the same, for one file written at once
        f.write(...)

Why: an existing file must stay as it was until its replacement is whole (a run that fails
at connect, a full disk), and nothing may be written through a name someone else planted:
the temporary's name is random and created exclusively (`tempfile.mkstemp`, never through a
link), and a rename replaces a symlinked target itself, never the file it points to.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: Where a temporary's name comes from: `.NAME.` + random + `.tmp` (hidden, in the target's
#: directory, so the rename never crosses a file system).
TEMP_SUFFIX = ".tmp"


def _umask() -> int:
    """The process's umask, without changing it (Linux: /proc; elsewhere set and restored)."""
    with contextlib.suppress(OSError, ValueError), open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _no_follow(path: str, flags: int) -> int:
    return os.open(path, flags | os.O_NOFOLLOW, 0o600)


class Staged:
    """One output file on its way: `temp` (ours alone) until `commit()` or `discard()`.

    Made where a bad directory should fail early (before a run); committing or discarding
    may happen in another process (the logging process is forked after this is made)."""

    def __init__(self, target: str | os.PathLike[str]) -> None:
        self.target = Path(target)
        if self.target.is_dir() and not self.target.is_symlink():  # fails now, not at commit
            raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(target))
        fd, name = tempfile.mkstemp(dir=self.target.parent or Path("."),
                                    prefix=f".{self.target.name}.", suffix=TEMP_SUFFIX)
        os.close(fd)
        self.temp = Path(name)
        st = os.stat(self.temp)
        self._id = (st.st_dev, st.st_ino)  # to tell later whether the target is this file
        self.done = False

    def open(self, mode: str = "wb", **open_kw: Any) -> IO[Any]:
        """The temporary, opened by name but never through a link."""
        return open(self.temp, mode, opener=_no_follow, **open_kw)  # noqa: SIM115

    def commit(self) -> None:
        """Make the temporary the target: flushed to disk, given the mode a new file gets
        (0666 less the umask), renamed (a link at the target is replaced, not followed)."""
        if self.done:
            return
        fd = os.open(self.temp, os.O_RDONLY | os.O_NOFOLLOW)
        try:
            os.fsync(fd)
            os.fchmod(fd, 0o666 & ~_umask())
        finally:
            os.close(fd)
        os.replace(self.temp, self.target)
        self.done = True

    def discard(self) -> None:
        """Remove the temporary (if it is still there); the target is left as it was."""
        self.done = True
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.temp)

    def committed(self) -> bool:
        """Whether the target is this file (committed, here or by another process)."""
        try:
            st = os.stat(self.target, follow_symlinks=False)
        except OSError:
            return False
        return (st.st_dev, st.st_ino) == self._id


@contextlib.contextmanager
def staged(target: str | os.PathLike[str], mode: str = "w",
           **open_kw: Any) -> Iterator[IO[Any]]:
    """`open(target, mode)` as a staged file: committed when the block ends without an
    exception, discarded otherwise (the exception goes on)."""
    out = Staged(target)
    try:
        with out.open(mode, **open_kw) as fh:
            yield fh
    except BaseException:
        out.discard()
        raise
    try:
        out.commit()
    except BaseException:
        out.discard()
        raise


#: What may appear in a directory manifest: plain names, never a path or a hidden file.
_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def plain_name(name: str) -> bool:
    """A file name of a manifest we write: no directory part, no dot file, no `..`."""
    return bool(_PLAIN_NAME.fullmatch(name)) and ".." not in name


def remove_owned(directory: Path, names: set[str]) -> list[str]:
    """Remove these plain names from `directory` where they are files or links (a link is
    removed, never followed); the names removed."""
    gone = []
    for name in sorted(names):
        if not plain_name(name):
            continue
        p = directory / name
        try:
            if stat.S_ISDIR(os.lstat(p).st_mode):
                continue
        except OSError:
            continue
        with contextlib.suppress(FileNotFoundError):
            os.unlink(p)
            gone.append(name)
    return gone


def write_text(target: str | os.PathLike[str], text: str) -> Path:
    """`Path.write_text`, staged."""
    with staged(target, "w", encoding="utf-8") as fh:
        fh.write(text)
    return Path(target)


def save_figure(fig: Any, target: str | os.PathLike[str], **savefig_kw: Any) -> Path:
    """`fig.savefig(target)`, staged (the format from the target's suffix)."""
    p = Path(target)
    with staged(p, "wb") as fh:
        fig.savefig(fh, format=p.suffix.lstrip(".") or "png", **savefig_kw)
    return p


def check_writable(target: str | os.PathLike[str]) -> None:
    """Fail now (OSError) if `target`'s directory cannot take a staged file; nothing left."""
    Staged(target).discard()
