"""Small report files (JSON metrics) written atomically."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..errors import LfoError
from .atomic import write_text
from .catalog import detail_path  # noqa: F401  (where a report's detail goes)


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if hasattr(v, "item") and callable(v.item) and getattr(v, "ndim", 1) == 0:
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(path: str | Path, data: Any) -> None:
    write_text(path, json.dumps(_clean(data), indent=2, sort_keys=True) + "\n")


def write_timing(path: str | Path, data: dict[str, Any]) -> None:
    """Wall times of a stage run, in a ``*timing.json`` file beside its report: kept
    out of git (.gitignore) and of DVC's metrics, because they differ run to run and the
    tracked metrics must not; the stage logs them to MLflow as well.  Adds the stage
    process's peak resident memory and the largest of its finished worker processes'
    (``getrusage``; MiB)."""
    import resource
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB
    workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    write_json(path, {**data, "peak_rss_mib": round(own, 1), "peak_worker_rss_mib": round(workers, 1)})


def pick(data: dict[str, Any], keys) -> dict[str, Any]:
    """The headline subset of a report: ``keys`` are top-level names, or
    ``"a.b"`` / ``"a.*.b"`` paths (``*``: every key at that level)."""
    out: dict[str, Any] = {}
    for key in keys:
        head, _, rest = key.partition(".")
        heads = list(data) if head == "*" else [head] if head in data else []
        for h in heads:
            if not rest:
                out[h] = data[h]
            elif isinstance(data[h], dict):
                sub = pick(data[h], [rest])
                if sub:
                    _merge(out.setdefault(h, {}), sub)
    return out


def _merge(into: dict, new: dict) -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


def read_json(path: str | Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise LfoError(f"{path}: cannot read JSON: {exc}") from exc
