"""Plain reads of whole files (parameter and sweep files, reports, source files) and
folders made or removed, a folder locked: the callers word their own errors, so an :class:`OSError` (or
a decoding error) passes through as it is.  Writes go through :mod:`lfo.io.atomic`."""
from __future__ import annotations

import contextlib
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


@contextlib.contextmanager
def folder_lock(folder: str | Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``folder`` (made if missing) while the block runs; the
    kernel drops it if this process dies."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def point_at_null(fd: int) -> None:
    """Make descriptor ``fd`` read /dev/null (end of file from now on)."""
    null = os.open(os.devnull, os.O_RDONLY)
    try:
        os.dup2(null, fd)
    finally:
        os.close(null)
