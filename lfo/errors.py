"""The one type of expected failure: bad input a user can fix (a malformed parameter
file, a corrupted or misplaced mission file, a table with a missing column).  Its
message is one line naming the file, the field and the value.  ``lfo`` prints it and
exits with status 2; every other exception is a bug and keeps its traceback.

It subclasses ValueError, which the callers of the older per-module types caught.
"""
from __future__ import annotations


class LfoError(ValueError):
    """Bad input; ``str(exc)`` is one line: ``<file>: <field> = <value>: <problem>``."""


def size_text(n: int) -> str:
    """A byte count for a message: ``512 bytes``, ``3.1 MB``, ``2.0 TB`` (powers of 1000)."""
    if n < 1000:
        return f"{n} bytes"
    for unit in ("kB", "MB", "GB", "TB", "PB"):
        n /= 1000
        if n < 999.95:
            return f"{n:.1f} {unit}"
    return f"{n / 1000:.1f} EB"
