"""Plain reads of whole files (parameter and sweep files, reports, source files): the
callers word their own errors, so an :class:`OSError` (or a decoding error) passes
through as it is.  Writes go through :mod:`lfo.io.atomic`."""
from __future__ import annotations

from pathlib import Path


def read_text(path: str | Path) -> str:
    return Path(path).read_text()


def read_bytes(path: str | Path) -> bytes:
    return Path(path).read_bytes()
