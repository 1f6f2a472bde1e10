"""The policy file: a trained Phi in one numpy-only file, ``policy.npz`` (docs/data.md,
"The policy file"), with its one writer (:func:`write_policy`) and its one reader
(:func:`read_policy`).  lfo (:class:`lfo.learning.imitator.MLPPolicy`), MLflow's model
(lfo/learning/serving.py logs this very file as its artifact) and the Robotarium
runtime (lfo/testbed/export.py copies the file and this module into an export) all
read it here.

The file is numpy's ``.npz`` layout, without pickles, written deterministically
(entries sorted, fixed entry times: the same arrays give the same bytes):

* ``meta``: a 0-d unicode array, the JSON metadata: ``format`` (:data:`FORMAT`),
  ``variant``, ``layout`` (``features``, ``sort_intruders``, ``n_robots``,
  ``n_intruders``), ``columns`` (the feature names, in order), ``hidden``,
  ``activation``, ``controllers``, ``layers`` (how many linear layers);
* ``mean``, ``std`` [feature], float64: the training split's standardisation;
* ``W0``, ``b0``, ``W1``, ``b1``, ...: the linear layers (``h @ W.T + b``), as trained
  (float32 from torch).

The reader (:func:`read_policy`) opens the zip itself and reads each entry's ``.npy``
header (:func:`npy_header`) before its data: an object dtype (a pickle) is refused, never
unpickled, and a shape claiming more or fewer bytes than the entry holds is refused before
anything of that size is allocated; nothing in the file is ever executed.  It gives every
array as float64 (exact from float32).  Numpy and the standard
library only, and the package imported only where it is one (``__package__``): this
file runs as it is in lfo, in MLflow's model (beside serving.py) and on the Robotarium.
"""
from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np

if __package__:
    from ..errors import LfoError, size_text
else:  # this file alone: MLflow's model code imports it from the model's code/ folder
    LfoError = ValueError

    def size_text(n: int) -> str:
        return f"{n} bytes"

FORMAT = "lfo-policy-2"
META = "meta"
#: the metadata fields the writer needs from its caller (format and layers it adds)
FIELDS = ("variant", "layout", "columns", "hidden", "activation", "controllers")
_LAYOUT = {"features": list, "sort_intruders": bool, "n_robots": int, "n_intruders": int}


class PolicyFileError(LfoError):
    """A saved policy cannot be used here; the message names the file and the problem."""


class ArrayFileError(ValueError):
    """A ``.npy`` array that is not read (:func:`npy_header`); the caller names the file."""


_NPY_HEADERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}


def npy_header(fp, size: int) -> tuple[np.dtype, tuple, bool]:
    """(dtype, shape, fortran order) of the ``.npy`` array of ``size`` bytes whose header
    ``fp`` is at; ``fp`` is left at its data.  Raises :class:`ArrayFileError` for an
    object dtype (a pickle: never unpickled, loading one can run code) and for a shape
    that claims other than the bytes the array holds after its header: nothing is
    allocated for a claim before it is checked (docs/data.md, Hostile files)."""
    try:
        version = np.lib.format.read_magic(fp)
        if version not in _NPY_HEADERS:
            raise ArrayFileError(f"npy format version {version[0]}.{version[1]}, not 1.0 or 2.0")
        shape, fortran, dtype = _NPY_HEADERS[version](fp)  # numpy's literal parser: no code run
    except ArrayFileError:
        raise
    except (ValueError, OSError, EOFError) as exc:
        raise ArrayFileError(f"not a numpy array ({exc})") from exc
    if dtype.hasobject:
        raise ArrayFileError(f"dtype {dtype}: Python objects, a pickle: refused, never unpickled "
                             f"(loading one can run code)")
    claimed, held = math.prod(shape) * dtype.itemsize, size - fp.tell()
    if claimed != held:
        raise ArrayFileError(f"header claims shape {shape} of {dtype} ({size_text(claimed)}), but "
                             f"{size_text(held)} follow it")
    return dtype, shape, fortran


class PolicyFile(NamedTuple):
    meta: dict[str, Any]  # the JSON metadata (FIELDS, format, layers)
    mean: np.ndarray  # [feature] float64
    std: np.ndarray  # [feature] float64
    layers: tuple  # ((W [out, in], b [out]), ...) float64


def encode_policy(meta: dict[str, Any], mean: np.ndarray, std: np.ndarray,
                  layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> bytes:
    """The bytes of a policy file (see the module's docstring); ``meta`` holds
    :data:`FIELDS`."""
    missing = [k for k in FIELDS if k not in meta]
    if missing:
        raise ValueError(f"policy metadata lacks {missing}")
    text = json.dumps({**{k: meta[k] for k in FIELDS}, "format": FORMAT, "layers": len(layers)}, sort_keys=True)
    arrays = {META: np.array(text), "mean": np.asarray(mean), "std": np.asarray(std)}
    for i, (W, b) in enumerate(layers):
        arrays[f"W{i}"], arrays[f"b{i}"] = np.asarray(W), np.asarray(b)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            entry = io.BytesIO()
            a = arrays[name]  # (ascontiguousarray would make the 0-d meta 1-d)
            np.lib.format.write_array(entry, a if a.ndim == 0 else np.ascontiguousarray(a), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, entry.getvalue())
    return buf.getvalue()


def write_policy(path: str | Path, meta: dict[str, Any], mean: np.ndarray, std: np.ndarray,
                 layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
    """Write a policy file atomically (:func:`encode_policy`)."""
    from .atomic import write_bytes
    write_bytes(path, encode_policy(meta, mean, std, layers))


def read_policy_bytes(path: str | Path) -> bytes:
    """A policy file's bytes (to hand to :func:`read_policy` elsewhere, e.g. in a worker)."""
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise PolicyFileError(f"{path}: cannot read policy: {exc}") from exc


def _layout(path, meta) -> dict[str, Any]:
    lay = meta.get("layout")
    if not isinstance(lay, dict) or set(lay) != set(_LAYOUT) or \
            not all(isinstance(lay[k], t) and not (t is int and isinstance(lay[k], bool)) for k, t in _LAYOUT.items()):
        raise PolicyFileError(f"{path}: meta layout = {lay!r}: expected {{{', '.join(_LAYOUT)}}}")
    return lay


def _open(path, data: bytes) -> zipfile.ZipFile:
    if data[:4] != b"PK\x03\x04":
        what = "a pickle: refused, never unpickled (loading one can run code)" if data[:1] == b"\x80" \
            else "not a zip of .npy entries"
        raise PolicyFileError(f"{path}: not an lfo policy file (format {FORMAT!r}): {what}")
    try:
        return zipfile.ZipFile(io.BytesIO(data))
    except Exception as exc:  # noqa: BLE001 - any unreadable zip
        raise PolicyFileError(f"{path}: cannot load policy: {exc}") from exc


def _entry(path, zf: zipfile.ZipFile, name: str) -> np.ndarray:
    """Entry ``name`` (its ``.npy``), header checked before its data is read
    (:func:`npy_header`); the zip's CRC of the entry is checked as it is read."""
    try:
        info = zf.getinfo(f"{name}.npy")
    except KeyError:
        raise PolicyFileError(f"{path}: entry {name} missing") from None
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise PolicyFileError(f"{path}: entry {name}: zip compression {info.compress_type}, not stored or deflated")
    try:
        with zf.open(info) as fp:
            dtype, shape, fortran = npy_header(fp, info.file_size)
            want = info.file_size - fp.tell()
            raw = fp.read(want)  # grows with what the entry really holds, never past the size it claims
    except ArrayFileError as exc:
        raise PolicyFileError(f"{path}: entry {name}: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - a corrupted entry (bad CRC, cut short, ...)
        raise PolicyFileError(f"{path}: cannot load policy: entry {name}: {exc}") from exc
    if len(raw) != want:
        raise PolicyFileError(f"{path}: cannot load policy: entry {name} holds {size_text(len(raw))}, "
                              f"its header claims {size_text(want)}")
    return np.frombuffer(raw, dtype).reshape(shape, order="F" if fortran else "C")


def _array(path, zf: zipfile.ZipFile, name: str, ndim: int) -> np.ndarray:
    a = _entry(path, zf, name)
    if a.ndim != ndim or a.dtype not in (np.float32, np.float64):
        raise PolicyFileError(f"{path}: entry {name} is {a.dtype} of shape {a.shape}, expected a "
                              f"{ndim}-d float32 or float64 array")
    if not np.isfinite(a).all():
        raise PolicyFileError(f"{path}: entry {name} holds non-finite values")
    return a.astype(np.float64)


def read_policy(path: str | Path, data: bytes | None = None, controllers: Sequence[str] | None = None,
                layout: dict[str, Any] | None = None) -> PolicyFile:
    """Read a policy file (from ``data``, its bytes, when given: ``path`` then only names
    it).  With ``controllers`` and ``layout`` (a layout's ``as_dict()``), the file must
    have been saved for them.  Anything else than a policy file this code wrote raises
    :class:`PolicyFileError`, one line naming the file and the problem."""
    if data is None:
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise PolicyFileError(f"{path}: cannot load policy: {exc}") from exc
    with _open(path, data) as z:
        if f"{META}.npy" not in z.namelist():
            raise PolicyFileError(f"{path}: not an lfo policy file (format {FORMAT!r})")
        text = _entry(path, z, META)
        try:
            meta = json.loads(str(text[()])) if text.dtype.kind == "U" and text.ndim == 0 else None
        except ValueError as exc:
            raise PolicyFileError(f"{path}: cannot load policy: entry {META}: {exc}") from exc
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise PolicyFileError(f"{path}: not an lfo policy file (format {FORMAT!r})")
        missing = [k for k in (*FIELDS, "layers") if k not in meta]
        if missing:
            raise PolicyFileError(f"{path}: meta lacks {', '.join(missing)}")
        lay = _layout(path, meta)
        if layout is not None and lay != {**layout, "features": list(layout["features"])}:
            saved = {k: lay[k] for k in _LAYOUT}  # in FeatureLayout.as_dict()'s order
            raise PolicyFileError(f"{path}: saved for feature layout {saved}, but this run needs {dict(layout)}; "
                                  f"re-train")
        if controllers is not None and list(meta["controllers"]) != list(controllers):
            raise PolicyFileError(f"{path}: saved for controllers {meta['controllers']}, not {list(controllers)}")
        try:
            mean, std = _array(path, z, "mean", 1), _array(path, z, "std", 1)
            layers = tuple((_array(path, z, f"W{i}", 2), _array(path, z, f"b{i}", 1))
                           for i in range(int(meta["layers"])))
        except PolicyFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupted entry
            raise PolicyFileError(f"{path}: cannot load policy: {exc}") from exc
    width = len(meta["columns"])
    if mean.shape != (width,) or std.shape != (width,):
        raise PolicyFileError(f"{path}: mean, std of shapes {mean.shape}, {std.shape}; the file names {width} "
                              f"columns")
    bad = np.flatnonzero(~(std > 1e-12))  # (finite: _array); training writes 1 where a feature's std is below 1e-12
    if bad.size:  # training never writes one (a constant feature's std is 1): a dividing by zero policy
        raise PolicyFileError(f"{path}: std[{bad[0]}] ({meta['columns'][bad[0]]}) = {float(std[bad[0]])!r}: not above 1e-12 "
                              "(standardising by it divides by zero or overflows; training writes 1 there)")
    hidden = [int(h) for h in meta["hidden"]]
    if [W.shape[0] for W, _ in layers] != hidden + [len(meta["controllers"])]:
        raise PolicyFileError(f"{path}: layer widths {[W.shape[0] for W, _ in layers]}, expected hidden "
                              f"{hidden} then one logit per controller ({len(meta['controllers'])})")
    inputs = [width] + hidden
    for i, (W, b) in enumerate(layers):
        if W.shape[1] != inputs[i] or b.shape != (W.shape[0],):
            raise PolicyFileError(f"{path}: W{i} of shape {W.shape} and b{i} of shape {b.shape} do not follow "
                                  f"a layer of width {inputs[i]}")
    if meta["activation"] not in ("tanh", "relu"):
        raise PolicyFileError(f"{path}: activation = {meta['activation']!r}: not tanh or relu")
    return PolicyFile(meta, mean, std, layers)
