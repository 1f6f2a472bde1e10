"""A reference commit's ``lfo/`` for the benchmarks that run it side by side with this tree,
and the params it can read.

The reference is read from git (``git archive <commit> lfo``), never copied into the
repository.  Its config loader refuses keys it does not know (a param added since, e.g.
``train.lr_schedule``), so it gets the params being measured restricted to the keys of its
own commit's params.yaml: the same values wherever both sides have the key.
"""
from __future__ import annotations

import io
import subprocess
import tarfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _restrict(params: dict, known: dict) -> dict:
    out = {}
    for key, value in params.items():
        if key not in known:
            continue
        out[key] = _restrict(value, known[key]) if isinstance(value, dict) and isinstance(known[key], dict) else value
    return out


def reference_tree(commit: str, into: Path, params: Path | None = None) -> Path:
    """``lfo/`` of ``commit`` extracted into ``into`` (from git, not the working tree), and
    ``into/params.yaml``: ``params`` (default: this tree's) with only the keys ``commit``'s
    params.yaml has."""
    data = subprocess.run(["git", "archive", "--format=tar", commit, "lfo"], cwd=ROOT, capture_output=True)
    if data.returncode != 0:
        raise SystemExit(f"git archive {commit}: {data.stderr.decode().strip()}")
    into.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data.stdout)) as tar:
        tar.extractall(into, filter="data")
    theirs = subprocess.run(["git", "show", f"{commit}:params.yaml"], cwd=ROOT, capture_output=True, text=True)
    if theirs.returncode != 0:
        raise SystemExit(f"git show {commit}:params.yaml: {theirs.stderr.strip()}")
    ours = yaml.safe_load(Path(params or ROOT / "params.yaml").read_text())
    (into / "params.yaml").write_text(yaml.safe_dump(_restrict(ours, yaml.safe_load(theirs.stdout)), sort_keys=False))
    return into
