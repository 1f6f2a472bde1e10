"""Stop a real extract stage N times mid-work (SIGTERM and SIGINT in turn) and count
what went wrong: a wrong exit status, a traceback, a file left behind, a worker process
outliving the stage, or a hang (the stage or an orphan worker still holding its pipes
after 20 s).  tests/test_signals.py stops a stage once per signal; a race shows only
over many stops on a loaded machine, which is what this is for.

    python benchmarks/stress_stop.py --stops 40                 # this checkout's lfo (exit 1 if any went wrong)
    python benchmarks/stress_stop.py --stops 40 --code /tmp/old # another checkout, side by side
    python benchmarks/stress_stop.py --max-delay 0              # every stop right after the pool forks

Measured (2 cores, a DVC sweep running beside; stops at once, --max-delay 0, the only
mode then): the tree before the fixes in lfo.parallel and lfo.io.atomic went wrong in 2 of
30 stops (a SIGINT lost in logging's at-fork hook: a traceback and exit 0; an orphan worker
holding the stage's pipes: a hang); after them 0 of 80.
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import yaml

ROOT = Path(__file__).resolve().parents[1]


def missions(root: Path) -> Path:
    from lfo import config
    from lfo.world.demonstrations import simulate
    cfg = config.replace(config.load(ROOT / "params.yaml"),
                         **{"mission.episodes_per_mission": 2, "mission.n_missions": 3})
    (root / "params.yaml").write_text(yaml.safe_dump(cfg.to_dict()))
    simulate(cfg, root / "episodes", workers=1)
    return root / "params.yaml"


def stop_once(root: Path, code: Path, i: int, signum: int, delay: float = 0.0) -> str | None:
    """None if the stop was clean, else what went wrong; the stop lands ``delay`` s after
    the stage has its temp files and its workers."""
    out = root / f"obs{i}"
    env = {**os.environ, "PYTHONPATH": str(code), "LFO_TRACKING": "0"}
    proc = subprocess.Popen([sys.executable, str(code / "stages" / "extract.py"), "--params", str(root / "params.yaml"),
                             "--episodes", str(root / "episodes"), "--out", str(out), "--metrics",
                             str(root / f"m{i}.json"), "--workers", "2"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stage, t0 = psutil.Process(proc.pid), time.monotonic()
    while not (list(out.glob(".*.lfo-tmp.*")) and stage.children()) and proc.poll() is None \
            and time.monotonic() - t0 < 60:
        time.sleep(0.002)
    time.sleep(delay)
    if proc.poll() is not None:
        return "ended before the stop (not counted)"
    workers = stage.children(recursive=True)
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        alive = [p for p in [stage, *workers] if p.is_running()]
        for p in alive:
            p.kill()
        proc.communicate()
        return f"hang: {'stage' if stage in alive else 'no stage'}, {len(alive) - (stage in alive)} worker(s) alive"
    _, alive = psutil.wait_procs(workers, timeout=10)
    left = sorted(p.name for p in out.iterdir()) if out.exists() else []
    problems = [f"exit {proc.returncode}"] if proc.returncode != 128 + signum else []
    problems += ["traceback"] if "Traceback" in err or "Exception ignored" in err else []
    problems += [f"left {left}"] if left else []
    problems += [f"{len(alive)} worker(s) outlived it"] if alive else []
    return "; ".join(problems) or None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stops", type=int, default=40)
    ap.add_argument("--code", type=Path, default=ROOT, help="checkout whose stages/extract.py is stopped")
    ap.add_argument("--max-delay", type=float, default=1.0,
                    help="each stop lands a uniform 0..this many s after the stage has its temp files and "
                         "workers (0: always at once, right after the pool forks)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the delays")
    args = ap.parse_args()
    delays = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        missions(root)
        counted = bad = 0
        for i in range(args.stops):
            signum = (signal.SIGTERM, signal.SIGINT)[i % 2]
            what = stop_once(root, args.code.resolve(), i, signum, delays.uniform(0.0, args.max_delay))
            if what and what.startswith("ended before"):
                continue
            counted += 1
            if what:
                bad += 1
                print(f"stop {i} ({signal.Signals(signum).name}): {what}", flush=True)
        print(f"{args.code}: {bad} of {counted} stops went wrong (delays 0-{args.max_delay:g} s, seed {args.seed})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
