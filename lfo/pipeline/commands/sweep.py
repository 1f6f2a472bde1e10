"""`lfo sweep`: queue one DVC experiment per point of each sweep file, run the queue,
then gather the tables (`lfo compare`).

Each point becomes ``dvc exp run --queue -n <study>-<k> -S key=value ... <stages>``;
``dvc queue start -j <jobs>`` runs them in temporary copies of the repository, with the
DVC run-cache restoring every stage whose inputs an earlier run already produced (so
a study that varies only the IMM re-runs only the label stage).  Experiments of the
same names on the current commit are replaced.  Commit code changes first: queued
experiments see the repository as git does, plus the workspace's uncommitted changes,
which is why a sweep refuses to start while params.yaml, dvc.yaml or its sweep files
differ from the commit (a leftover ``dvc exp run -S`` override would enter every point).
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from ...errors import LfoError
from ...io import catalog
from ..command import Command
from ..sweeps import DVC, dvc


def finished_experiments(baseline: str = "HEAD") -> set[str]:
    """Names of the finished experiments of a baseline commit."""
    return {line.strip() for line in dvc("exp", "list", "--rev", baseline, "--name-only").splitlines()
            if line.strip()}


def queue_busy() -> bool:
    """Some task of the DVC queue is still queued or running."""
    for line in dvc("queue", "status").splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[-1] in ("Queued", "Running"):
            return True
    return False


def uncommitted(paths) -> list[str]:
    """Those of ``paths`` whose workspace or staged content differs from HEAD.  DVC 3.67's
    queue (and ``--temp``) runs a copy of the workspace *with* its uncommitted changes, so
    a leftover override in params.yaml would enter every point of a sweep."""
    out = subprocess.run(["git", "diff", "--name-only", "HEAD", "--", *paths], capture_output=True, text=True)
    return out.stdout.split()


def stage_names() -> set[str]:
    import yaml

    from ...io.files import read_text
    return set((yaml.safe_load(read_text(catalog.DVC_YAML)) or {}).get("stages", {}))


def run(args) -> int:
    from tqdm import tqdm

    from .. import sweeps as sw
    from ..tracking import git_commit
    from . import compare
    sweeps = [sw.load(path, args.params) for path in args.sweeps]  # all checked before anything runs
    known = stage_names()
    for s in sweeps:
        bad = [st for st in s.stages if st not in known]
        if bad:
            raise sw.SweepError(f"{s.path}: stages {bad} are not stages of dvc.yaml ({sorted(known)})")
    names = [s.experiment(p) for s in sweeps for p in s.points]
    if len(set(names)) != len(names):
        raise sw.SweepError("two sweep files share a study name: " + ", ".join(sorted(
            {n for n in names if names.count(n) > 1})))
    if queue_busy():
        raise LfoError("the DVC experiment queue is busy (`dvc queue status`); wait or `dvc queue kill`")
    baseline = git_commit(Path.cwd())  # the experiments hang off this commit, even if HEAD moves
    if baseline == "unknown":
        raise LfoError("lfo sweep needs a git repository with a commit: DVC experiments hang off one")
    dirty = uncommitted((catalog.PARAMS, catalog.DVC_YAML, *args.sweeps))
    if dirty:
        raise LfoError(f"{', '.join(dirty)} differ from the commit: a queued experiment would silently include "
                       "the change (e.g. a plain `dvc exp run -S` or `dvc exp apply` leaves its override in "
                       "params.yaml); commit it or `git checkout -- " + " ".join(dirty) + "` first")
    stale = sorted(finished_experiments(baseline) & set(names))
    if stale:
        dvc("exp", "remove", *stale)
    for s in sweeps:
        for p in s.points:
            dvc("exp", "run", "--queue", "-n", s.experiment(p),
                *[a for o in sw.set_overrides(p) for a in ("-S", o)], *s.stages)
    print(f"lfo sweep: queued {len(names)} experiments ({', '.join(s.study for s in sweeps)})", file=sys.stderr)
    if args.queue_only:
        print("lfo sweep: run them with `dvc queue start -j N`, then `lfo compare` the same files")
        return 0
    worker = subprocess.Popen([*DVC, "queue", "start", "-j", str(args.jobs)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    bar = tqdm(total=len(names), desc="sweep", unit="exp", file=sys.stderr)
    done: set[str] = set()
    while True:
        time.sleep(args.poll)
        now = finished_experiments(baseline) & set(names)
        bar.update(len(now - done))
        done = now
        if done == set(names) or (worker.poll() is not None and not queue_busy()):
            break
    bar.close()
    worker.wait()
    finished = finished_experiments(baseline)
    failed = [n for n in names if n not in finished]
    if failed:
        for n in failed:
            print(f"lfo sweep: experiment {n} failed; its log (`dvc queue logs {n}`):\n"
                  + dvc("queue", "logs", n, check=False)[-3000:], file=sys.stderr)
        return 1
    if args.no_compare:
        return 0
    return compare.run(args)


def add_arguments(p) -> None:
    import argparse
    p.add_argument("sweeps", nargs="+", help="sweep definitions (sweeps/*.yaml)")
    p.add_argument("--jobs", type=int, default=1, help="experiments run at once (dvc queue start -j)")
    p.add_argument("--queue-only", action="store_true", help="only queue; run with `dvc queue start`")
    p.add_argument("--no-compare", action="store_true", help="do not gather the tables afterwards")
    p.add_argument("--poll", type=float, default=5.0, help="s between two looks at the queue")
    p.add_argument("--out", default=catalog.ABLATIONS, help="folder of the study tables")
    p.add_argument("--exp-json", default=None, help=argparse.SUPPRESS)


COMMAND = Command("sweep", "ablations: queue and run one DVC experiment per sweep point, then compare", add_arguments,
                  run)
main = COMMAND.main
