"""Flip one bit at COUNT seeded random offsets of a recorded mission and run
``lfo extract`` on each copy: every outcome must be *refused* (exit 2, a message naming
the file) or *identical* (exit 0, the same tables as the unflipped file); a *silently
changed* extraction is a failure of the integrity checks.

    python benchmarks/fuzz_mcap.py [--count 200] [--seed 0] [--params params.yaml] [--mission FILE]

Without --mission it records mission 0 of the params (a full-length mission).  Prints
the tally and exits 1 if any extraction changed silently.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import yaml

from lfo import config
from lfo.pipeline.cli import main as cli
from lfo.io.catalog import mission_path
from lfo.world.demonstrations import simulate

TABLES = ("observations", "truth", "attacks")


def extract(params: Path, episodes: Path, out: Path) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli(["extract", "--params", str(params), "--episodes", str(episodes), "--out", str(out),
                  "--metrics", str(out / "metrics.json"), "--workers", "1"])
    return rc, err.getvalue()


def digests(out: Path) -> dict[str, str]:
    return {t: hashlib.sha256((out / f"{t}.parquet").read_bytes()).hexdigest() for t in TABLES}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--mission", default=None, help="a recorded mission_0000.mcap of these params")
    args = ap.parse_args()
    os.environ["LFO_TRACKING"] = "0"  # no MLflow run per extraction
    cfg = config.replace(config.load(args.params), **{"mission.n_missions": 1})
    with tempfile.TemporaryDirectory(prefix="lfo-fuzz-") as tmp:
        root = Path(tmp)
        params = root / "params.yaml"
        params.write_text(yaml.safe_dump(cfg.to_dict()))
        episodes = root / "episodes"
        if args.mission:
            episodes.mkdir()
            mission_path(episodes, 0).write_bytes(Path(args.mission).read_bytes())
        else:
            simulate(cfg, episodes, workers=1)
        victim = mission_path(episodes, 0)
        original = victim.read_bytes()
        rc, err = extract(params, episodes, root / "ref")
        if rc != 0:
            sys.exit(f"the unflipped mission does not extract: {err}")
        ref = digests(root / "ref")
        rng = random.Random(args.seed)
        tally = {"refused": 0, "identical": 0, "silently changed": 0}
        t0 = time.perf_counter()
        for i, offset in enumerate(rng.sample(range(len(original)), args.count)):
            data = bytearray(original)
            data[offset] ^= 1 << rng.randrange(8)
            victim.write_bytes(bytes(data))
            out = root / f"out{i}"
            rc, err = extract(params, episodes, out)
            if rc == 2 and str(victim) in err and "Traceback" not in err:
                kind = "refused"
            elif rc == 0 and digests(out) == ref:
                kind = "identical"
            else:
                kind = "silently changed"
                print(f"offset {offset}: exit {rc}: {err.strip().splitlines()[-1:]}")
            tally[kind] += 1
        victim.write_bytes(original)
    print(f"{len(original)} bytes, {args.count} single-bit flips (seed {args.seed}), "
          f"{time.perf_counter() - t0:.0f} s: " + ", ".join(f"{k} {v}" for k, v in tally.items()))
    return 1 if tally["silently changed"] else 0


if __name__ == "__main__":
    sys.exit(main())
