"""Atomic outputs: write to a temporary file beside the target, then rename.

A stage stopped by SIGINT or SIGTERM leaves no partial file: :func:`on_signal` (which
``lfo.cli.main`` installs for both) raises in the main thread, so every temp file is
removed as the exception unwinds; a signal that arrives while a temp file is being
created or a group renamed is held until that is done.
"""
from __future__ import annotations

import contextlib
import os
import signal
import stat
import tempfile
from pathlib import Path
from typing import Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_MODE = (stat.S_IRUSR | stat.S_IWUSR | stat.S_IRGRP | stat.S_IWGRP | stat.S_IROTH | stat.S_IWOTH) & ~_umask()


class Stopped(SystemExit):
    """SIGTERM, raised by :func:`on_signal`: exit status 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(128 + signum)
        self.signum = signum


_held = {"depth": 0, "pending": None, "stopping": False}


def _stop(signum: int) -> None:
    _held["stopping"] = True  # later signals must not break off the clean-up
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Stopped(signum)


def on_signal(signum: int, frame) -> None:
    """Handler for SIGINT (KeyboardInterrupt) and SIGTERM (:class:`Stopped`)."""
    if _held["stopping"]:
        return
    if _held["depth"]:
        _held["pending"] = signum
        return
    _stop(signum)


@contextlib.contextmanager
def _uninterrupted() -> Iterator[None]:
    """Hold :func:`on_signal` until the block is done (a temp file made and recorded)."""
    _held["depth"] += 1
    try:
        yield
    finally:
        _held["depth"] -= 1
    if not _held["depth"] and _held["pending"] is not None:
        signum, _held["pending"] = _held["pending"], None
        _stop(signum)


def _temp_beside(target: Path) -> Path:
    """A new empty temp file in target's directory, with the permissions a plain
    ``open(target, 'w')`` would give (mkstemp's are 0600)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.tmp.", suffix=target.suffix, dir=target.parent)
    os.fchmod(fd, _MODE)
    os.close(fd)
    return Path(tmp)


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; on success it is renamed onto
    ``target`` (atomic on POSIX), on any error it is removed and ``target`` untouched."""
    tmp_path = None
    try:
        with _uninterrupted():
            tmp_path = _temp_beside(Path(target))
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException:
        if tmp_path is not None:
            tmp_path.unlink(missing_ok=True)
        raise


def write_text(target: str | Path, text: str) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(text)


def write_bytes(target: str | Path, data: bytes) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


class AtomicGroup:
    """Several outputs that appear together or not at all: ``path(name)`` gives a temp
    path for each target; ``commit()`` renames them all; ``abort()`` removes them."""

    def __init__(self) -> None:
        self._pending: dict[Path, Path] = {}

    def path(self, target: str | Path) -> Path:
        target = Path(target)
        with _uninterrupted():
            tmp = self._pending[target] = _temp_beside(target)
        return tmp

    def commit(self) -> None:
        with _uninterrupted():
            for target, tmp in self._pending.items():
                os.replace(tmp, target)
            self._pending.clear()

    def abort(self) -> None:
        for tmp in self._pending.values():
            tmp.unlink(missing_ok=True)
        self._pending.clear()

    def __enter__(self) -> "AtomicGroup":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()
