"""Hostile files for the readers' tests (tests/test_policy_file.py, test_testbed.py): a
pickle whose loading would create a marker file, a ``.npy`` whose header claims far
more than it holds, and a check that a refusal allocated nothing of the claimed size."""
from __future__ import annotations

import io
import pickle
import tracemalloc

import numpy as np


class Payload:
    """Unpickled, it opens ``marker`` for writing (creating the file): code run by a load."""

    def __init__(self, marker) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def pickled(marker) -> bytes:
    """A bare pickle of :class:`Payload` (what ``torch.save`` or ``pickle.dump`` leave)."""
    return pickle.dumps({"W0": Payload(marker)})


def object_npy(marker) -> bytes:
    """A ``.npy`` of an object array holding :class:`Payload` (``np.save(allow_pickle=True)``)."""
    buf = io.BytesIO()
    np.save(buf, np.array([Payload(marker)], dtype=object), allow_pickle=True)
    return buf.getvalue()


def npy_claiming(shape: tuple, descr: str = "<f8", data: bytes = b"\0" * 16) -> bytes:
    """A ``.npy`` whose header claims ``shape`` of ``descr``, followed by only ``data``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue() + data


def peak_bytes(fn) -> tuple[int, BaseException | None]:
    """(Python's peak allocation, tracemalloc: bytes, numpy arrays) while ``fn()`` runs, and
    the exception it raised (None if none)."""
    tracemalloc.start()
    try:
        fn()
        raised = None
    except BaseException as exc:  # noqa: BLE001 - handed back to the test
        raised = exc
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak, raised


def assert_payload_is_live(marker) -> None:
    """The payload does run when unpickled (so a test that finds no marker means something)."""
    pickle.loads(pickled(marker))
    assert marker.exists()
