"""Plain reads of whole files (parameter and sweep files, reports, source files) and
folders made or removed, a lock file held: the callers word their own errors, so an :class:`OSError` (or
a decoding error) passes through as it is.  Writes go through :mod:`lfo.io.atomic`."""
from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path
from typing import Iterator


def read_text(path: str | Path) -> str:
    return Path(path).read_text()


def read_bytes(path: str | Path) -> bytes:
    return Path(path).read_bytes()


def make_folder(path: str | Path) -> None:
    """``path`` and its parents, unless they exist."""
    Path(path).mkdir(parents=True, exist_ok=True)


def remove_empty_folder(path: str | Path) -> None:
    Path(path).rmdir()


def read_head(path: str | Path, n: int) -> bytes:
    """The first ``n`` bytes of a file (a format's magic)."""
    with open(path, "rb") as fh:
        return fh.read(n)


#: flock's errnos where a file system cannot lock (NFS without lockd, some FUSE): lfo goes on
#: unlocked there (lfo/io/atomic.py's temps, :func:`file_lock`)
NO_LOCKS = frozenset({errno.ENOLCK, errno.EBADF, errno.EOPNOTSUPP, errno.EINVAL,
                      getattr(errno, "ENOTSUP", errno.EOPNOTSUPP)})


@contextlib.contextmanager
def file_lock(path: str | Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the lock file ``path`` (made if missing, with its folder)
    while the block runs; the kernel drops it if this process dies.  Opened for writing, as
    NFS's emulation of flock needs; where the file system cannot lock at all (ENOLCK,
    EOPNOTSUPP) the block runs unlocked."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as exc:
            if exc.errno not in NO_LOCKS:
                raise
        yield
    finally:
        os.close(fd)  # releases the lock


def point_at_null(fd: int) -> None:
    """Make descriptor ``fd`` read /dev/null (end of file from now on)."""
    null = os.open(os.devnull, os.O_RDONLY)
    try:
        os.dup2(null, fd)
    finally:
        os.close(null)
