"""Plain reads of whole files (parameter and sweep files, reports, source files) and
folders made or removed: the callers word their own errors, so an :class:`OSError` (or
a decoding error) passes through as it is.  Writes go through :mod:`lfo.io.atomic`."""
from __future__ import annotations

from pathlib import Path


def read_text(path: str | Path) -> str:
    return Path(path).read_text()


def read_bytes(path: str | Path) -> bytes:
    return Path(path).read_bytes()


def make_folder(path: str | Path) -> None:
    """``path`` and its parents, unless they exist."""
    Path(path).mkdir(parents=True, exist_ok=True)


def remove_empty_folder(path: str | Path) -> None:
    Path(path).rmdir()
