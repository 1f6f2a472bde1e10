"""Atomic outputs: write to a temporary file beside the target, then rename.

A stage stopped by SIGINT or SIGTERM leaves no partial file: :func:`on_signal` (which
``lfo.pipeline.cli.main`` installs for both) raises in the main thread, so every temp file is
removed as the exception unwinds; a signal that arrives while a temp file is being
created or a group renamed is held until that is done.

Python runs a signal handler between any two bytecodes, also inside callbacks whose
exceptions it only prints ("Exception ignored in ...": at-fork hooks, ``__del__``,
weakref callbacks): a stop raised there would be lost and the stage would finish as
if never stopped.  So a received stop is remembered, :func:`raise_if_stopped` raises it
again (the parallel map calls it between tasks), every commit of an output calls it
first, and :func:`stoppable` keeps the lost raise from printing a traceback.

SIGKILL (or a power cut) runs no clean-up: its temp files stay.  So every temp file and
folder is named ``.<name>.lfo-tmp.<8 hex digits>`` (and the target's suffix) and held under an
exclusive ``flock`` by the process writing it, for as long as it exists (a folder through its
lock file beside it); the first time a process makes a temp in a
folder it sweeps that folder's temps whose lock it can take (their writer is gone: the
kernel drops a dead process's locks).  A temp that a live writer holds is never touched,
so two stages may write into one folder.  DVC ignores the pattern (.dvcignore), so a
stray that no later run swept is never cached as part of an output.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import secrets
import shutil
import signal
import stat
import sys
import threading
from pathlib import Path
from typing import Iterable, Iterator, Mapping

from ..errors import LfoError
from .files import NO_LOCKS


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


_held = {"depth": 0, "pending": None, "stopping": False, "received": None}


def _raise(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Stopped(signum)


def _stop(signum: int) -> None:
    _held["stopping"] = True  # later signals must not break off the clean-up
    _held["received"] = signum
    _raise(signum)


def raise_if_stopped() -> None:
    """Raise the stop :func:`on_signal` received, if one was (and got lost on its way)."""
    if _held["received"] is not None:
        _raise(_held["received"])


@contextlib.contextmanager
def stoppable() -> Iterator[None]:
    """While the block runs, SIGTERM and SIGINT go to :func:`on_signal` (in the main
    thread; elsewhere Python cannot set handlers and this does nothing), and a stop
    raised where Python can only print it (an unraisable exception) prints nothing,
    :func:`raise_if_stopped` raising it again (and a further signal raising at once).
    The block starts with no stop received; afterwards the handlers, the hook and the
    stop state are as they were (so that one in-process ``lfo.pipeline.cli.main`` call that was
    stopped does not stop the next)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before_hook = sys.unraisablehook

    def hook(unraisable) -> None:
        if isinstance(unraisable.exc_value, (KeyboardInterrupt, Stopped)) and _held["received"] is not None:
            # the stop is lost: no clean-up is under way, so a further signal must raise
            # at once (not wait for the next checkpoint, minutes away in a training run)
            _held["stopping"] = False
            return
        before_hook(unraisable)

    state = dict(_held)
    _held.update(pending=None, stopping=False, received=None)
    before = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    sys.unraisablehook = hook
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        sys.unraisablehook = before_hook
        _held.update(state)


def on_signal(signum: int, frame) -> None:
    """Handler for SIGINT (KeyboardInterrupt) and SIGTERM (:class:`Stopped`)."""
    if _held["stopping"]:
        return
    if _held["depth"]:
        _held["pending"] = signum
        return
    _stop(signum)


@contextlib.contextmanager
def uninterrupted() -> Iterator[None]:
    """Hold :func:`on_signal` until the block is done (a temp file made and recorded, a
    task submitted and its worker processes forked and recorded)."""
    _held["depth"] += 1
    try:
        yield
    finally:
        _held["depth"] -= 1
    if not _held["depth"] and _held["pending"] is not None:
        signum, _held["pending"] = _held["pending"], None
        _stop(signum)


#: the errnos of an exhausted resource: no space left, a file-size limit (RLIMIT_FSIZE, the
#: file system's own), a disk quota
RESOURCE_ERRNOS = frozenset({errno.ENOSPC, errno.EFBIG, errno.EDQUOT})


class ResourceError(LfoError):
    """An output (or its temp file) could not be written: the disk is full or a size limit
    was hit.  One line naming the output and the errno; nothing was left."""


def resource_error(exc: BaseException, target: str | Path) -> ResourceError | None:
    """``exc`` as the :class:`ResourceError` of writing ``target`` (a temp path: its target),
    if it is an exhausted resource; else None."""
    if isinstance(exc, ResourceError):
        return exc
    if not isinstance(exc, OSError) or exc.errno not in RESOURCE_ERRNOS:
        return None
    target = _targets.get(Path(target), Path(target))
    code = errno.errorcode.get(exc.errno, str(exc.errno))
    return ResourceError(f"{target}: {os.strerror(exc.errno)} ({code}, errno {exc.errno}) while writing it: "
                         "it was not written (no partial file is left; outputs written before it are whole); free space "
                         "on its disk (or raise the file-size limit) and re-run")


#: what marks a temp's name: ``.<stem>.lfo-tmp.<8 hex digits><suffix>`` (a file; its target's
#: suffix) or ``.<name>.lfo-tmp.<8 hex digits>`` (a folder, beside its lock file, the same name
#: and ``.lock``)
TEMP_MARK = ".lfo-tmp."
_TEMP_NAME = re.compile(r"^\..+\.lfo-tmp\.[0-9a-f]{8}(\.[^/]+)?$")  # (any target's suffix)
_TEMP_FOLDER = re.compile(r"^\..+\.lfo-tmp\.[0-9a-f]{8}$")
_LOCK_SUFFIX = ".lock"
_OPEN = os.O_RDWR | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)

#: the temps this process holds: path -> (the descriptor holding its lock, a folder's lock file)
_held_temps: dict[Path, tuple[int, Path | None]] = {}
#: the temps' targets: temp path -> the output it becomes
_targets: dict[Path, Path] = {}
#: the folders this process has swept
_swept: set[Path] = set()


def is_temp(name: str) -> bool:
    """Whether a file or folder name is one of this module's temps (or a temp folder's lock)."""
    return bool(_TEMP_NAME.match(name))


def _lock(fd: int) -> bool | None:
    """Try an exclusive lock on ``fd``: True (held), None (another process holds it), False
    (this file system cannot lock)."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return None
    except OSError as exc:
        if exc.errno in NO_LOCKS:  # writers go on unlocked, the sweep leaves every temp alone
            return False
        raise


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` is still the file open as ``fd`` (a sweep may have removed it)."""
    try:
        a, b = os.fstat(fd), os.stat(path, follow_symlinks=False)
    except FileNotFoundError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _new_held_file(folder: Path, stem: str, suffix: str) -> tuple[Path, int]:
    """A new empty file ``.<stem>.lfo-tmp.<random><suffix>`` in ``folder``, open and locked
    (the permissions of a plain ``open(target, 'w')``).  Locked on the descriptor that made
    it, then checked still there: a sweep that took it in between (it looked dead) is met
    by another name."""
    for _ in range(100):
        path = folder / f".{stem}{TEMP_MARK}{secrets.token_hex(4)}{suffix}"
        try:
            fd = os.open(path, _OPEN | os.O_CREAT | os.O_EXCL, _MODE)
        except FileExistsError:
            continue
        try:
            if _lock(fd) is not None and _same_file(fd, path):
                return path, fd
        except BaseException:
            os.close(fd)
            path.unlink(missing_ok=True)
            raise
        os.close(fd)
    raise FileExistsError(f"{folder}: no free temp name for .{stem}{TEMP_MARK}...{suffix}")


def _release(path: Path) -> None:
    """Drop this process's hold of temp ``path`` (renamed onto its target, or removed); a
    temp folder's lock file goes with it."""
    _targets.pop(path, None)
    fd, lock = _held_temps.pop(path, (None, None))
    if lock is not None:
        lock.unlink(missing_ok=True)
    if fd is not None:
        os.close(fd)


def _after_fork_in_child() -> None:
    """A forked process (a pool worker) writes none of its parent's temps: it must not keep
    their locks alive (or a sweep would take a dead stage's temp for a live one)."""
    for fd, _ in _held_temps.values():
        try:
            os.close(fd)
        except OSError:
            pass
    _held_temps.clear()
    _targets.clear()


os.register_at_fork(after_in_child=_after_fork_in_child)


def _take_dead(path: Path) -> int | None:
    """Open and lock the temp file ``path`` if no live process holds it: the descriptor
    (the caller removes the temp, then closes it), else None."""
    try:
        fd = os.open(path, _OPEN)
    except OSError:  # gone meanwhile, a symlink, not ours to open: not ours to judge
        return None
    try:
        if _lock(fd) is True and _same_file(fd, path):
            return fd
    except OSError:
        pass
    os.close(fd)  # held by its live writer, or no locks here: left alone
    return None


def sweep(folder: str | Path) -> list[Path]:
    """Remove the temps in ``folder`` that no live process holds (left by a writer killed
    before it could clean up); the removed paths, sorted.  Only names this module makes
    (:func:`is_temp`) are looked at; on a file system without locks nothing is removed."""
    folder = Path(folder)
    removed = []
    try:
        names = sorted(os.listdir(folder))
    except (FileNotFoundError, NotADirectoryError, PermissionError):
        return removed
    for name in names:
        path = folder / name
        if not is_temp(name) or path in _held_temps:
            continue
        if _TEMP_FOLDER.match(name) and path.is_dir() and not path.is_symlink():
            lock = path.with_name(name + _LOCK_SUFFIX)
            fd = _take_dead(lock) if lock.exists() else -1  # no lock file: its writer is gone
            if fd is None:  # its writer is alive
                continue
            shutil.rmtree(path, ignore_errors=True)
            if fd >= 0:
                lock.unlink(missing_ok=True)
                os.close(fd)
            removed.append(path)
        elif path.is_file() and not path.is_symlink():
            fd = _take_dead(path)
            if fd is None:  # its writer is alive
                continue
            path.unlink(missing_ok=True)
            os.close(fd)
            removed.append(path)
            if name.endswith(_LOCK_SUFFIX):  # a temp folder's lock: the folder, if it was made
                made = path.with_name(name[:-len(_LOCK_SUFFIX)])
                if made.is_dir() and not made.is_symlink():
                    shutil.rmtree(made, ignore_errors=True)
    return removed


def _sweep_once(folder: Path) -> None:
    if folder not in _swept:
        sweep(folder)
        _swept.add(folder)


def _temp_beside(target: Path) -> Path:
    """A new empty temp file in target's directory, held (locked) until :func:`_release`,
    with the permissions a plain ``open(target, 'w')`` would give.  The directory's stale
    temps are swept first (once per process)."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise resource_error(exc, target.parent) or exc
    _sweep_once(target.parent.resolve())
    try:
        tmp, fd = _new_held_file(target.parent, target.stem, target.suffix)
    except OSError as exc:  # no space even for an empty file (the inodes are gone)
        raise resource_error(exc, target) or exc
    _held_temps[tmp] = (fd, None)
    _targets[tmp] = target
    return tmp


def _temp_folder_beside(target: Path, mode: int) -> Path:
    """A new empty temp folder beside ``target``, held through its lock file (made first,
    removed last: a temp folder without one is a dead writer's)."""
    lock, fd = _new_held_file(target.parent, target.name, _LOCK_SUFFIX)
    folder = lock.with_name(lock.name[:-len(_LOCK_SUFFIX)])
    try:
        os.mkdir(folder, mode)
    except BaseException:
        lock.unlink(missing_ok=True)
        os.close(fd)
        raise
    _held_temps[folder] = (fd, lock)
    return folder


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; on success it is renamed onto
    ``target`` (atomic on POSIX), on any error it is removed and ``target`` untouched."""
    tmp_path = None
    try:
        with uninterrupted():
            tmp_path = _temp_beside(Path(target))
        yield tmp_path
        with uninterrupted():
            raise_if_stopped()  # a stop that was lost: the output must not appear
            os.replace(tmp_path, target)
            _release(tmp_path)
    except BaseException as exc:
        if tmp_path is not None:
            tmp_path.unlink(missing_ok=True)
            _release(tmp_path)
        full = resource_error(exc, target)
        if full is not None and full is not exc:
            raise full from exc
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
        with uninterrupted():
            tmp = self._pending[target] = _temp_beside(target)
        return tmp

    def commit(self) -> None:
        with uninterrupted():
            raise_if_stopped()
            for target, tmp in self._pending.items():
                os.replace(tmp, target)
                _release(tmp)
            self._pending.clear()

    def abort(self) -> None:
        for tmp in self._pending.values():
            tmp.unlink(missing_ok=True)
            _release(tmp)
        self._pending.clear()

    def __enter__(self) -> "AtomicGroup":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        pending = list(self._pending)
        self.abort()
        if isinstance(exc, OSError) and len(pending) == 1:  # the one output it can only be
            full = resource_error(exc, pending[0])
            if full is not None:
                raise full from exc


def write_texts(files: Iterable[tuple[str | Path, str]]) -> None:
    """Several text files (target, text) that appear together or not at all
    (:class:`AtomicGroup`); an :class:`OSError` passes through, nothing written."""
    with AtomicGroup() as group:
        for target, text in files:
            tmp = group.path(target)
            try:
                tmp.write_text(text)
            except OSError as exc:
                raise resource_error(exc, target) or exc


def write_folder(target: str | Path, files: Mapping[str, str | bytes], mode: int = 0o755) -> None:
    """A folder that appears whole: ``files`` (path inside it -> text or bytes) written
    into a temp folder beside ``target``, which then replaces ``target`` (an existing one
    is removed first: the caller has made sure it may be).  On any error the temp
    folder is removed; ``target`` is as it was, unless removing it or the rename itself
    failed."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    _sweep_once(target.parent.resolve())
    tmp = None
    try:
        with uninterrupted():
            tmp = _temp_folder_beside(target, 0o700)
        for name, content in files.items():
            path = tmp / name
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                if isinstance(content, bytes):
                    path.write_bytes(content)
                else:
                    path.write_text(content)
            except OSError as exc:
                raise resource_error(exc, target / name) or exc
        os.chmod(tmp, mode)
        with uninterrupted():
            raise_if_stopped()
            if target.exists():
                shutil.rmtree(target)
            os.replace(tmp, target)
            _release(tmp)
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            _release(tmp)
        raise
