"""Full `dvc repro` from scratch at the params' scale in a fresh copy of the repository,
then a no-op `dvc repro`: wall times printed.  Targets: under 10 minutes, no-op under 3 s.

    python benchmarks/bench_repro.py
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main():
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    with tempfile.TemporaryDirectory() as tmp:
        dst = Path(tmp) / "lfo"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(dst)], check=True)
        for cached in ("dvc.lock",):
            (dst / cached).unlink(missing_ok=True)
        shutil.rmtree(dst / "reports", ignore_errors=True)
        rows = []
        for label in ("full dvc repro", "no-op dvc repro"):
            t0 = time.perf_counter()
            subprocess.run(["dvc", "repro", "-q"], cwd=dst, env=env, check=True)
            rows.append((label, time.perf_counter() - t0))
    for label, sec in rows:
        print(f"{label:20s}{sec:10.1f} s")
    print("targets: full under 600 s, no-op under 3 s")


if __name__ == "__main__":
    main()
