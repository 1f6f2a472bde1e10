"""Test and closed-loop imitation accuracy of trained policies with 95% cluster-bootstrap
intervals, and the paired difference of a second set of policies minus the first
(docs/learning.md's old-vs-new table).

Test accuracy: the variant's own labels on the test episodes (``split_episodes`` at the
params' fractions and seed), whole test episodes resampled; imitation accuracy: the
evaluation recordings' steps where the policy's choice equals F's, whole missions
resampled (``lfo.evaluation.metrics.mission_bootstrap``, 10 000 resamples, seed 0).

    python benchmarks/train_intervals.py MODELS EPISODES [MODELS2 EPISODES2] [--params params.yaml] [--data data]

MODELS holds ``<variant>/policy.npz``; EPISODES is an evaluate stage's ``--episodes-out``
(``phi_<variant>/mission_NNNN.mcap``).  Prints JSON.
"""
from __future__ import annotations

import argparse
import glob
import json

import numpy as np

from lfo import config
from lfo.evaluation.metrics import mission_bootstrap, paired_bootstrap
from lfo.io.episodes import read_mission
from lfo.learning.datasets import VARIANTS, build_dataset
from lfo.learning.imitator import TEST, MLPPolicy, layout_from_config, split_episodes


def test_counts(models: str, variant: str, ds, split, layout) -> tuple[np.ndarray, np.ndarray]:
    """Correct and total test rows per test episode."""
    pred = MLPPolicy(f"{models}/{variant}/policy.npz", layout).logits(ds.X).argmax(-1)
    t = split == TEST
    _, inv = np.unique(ds.keys[t], return_inverse=True)
    return np.bincount(inv, weights=(pred[t] == ds.y[t])), np.bincount(inv)


def imitation_counts(episodes: str, policy: str) -> tuple[np.ndarray, np.ndarray]:
    """Steps agreeing with F's choice and steps, per evaluation mission."""
    ok, n = [], []
    for f in sorted(glob.glob(f"{episodes}/{policy}/mission_*.mcap")):
        r = read_mission(f).record
        ok.append(int((r.controller == r.expert_choice).sum()))
        n.append(len(r.controller))
    return np.array(ok), np.array(n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+", help="MODELS EPISODES [MODELS2 EPISODES2]")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--data", default="data", help="folder holding observations/ and labels/")
    args = ap.parse_args()
    if len(args.dirs) not in (2, 4):
        ap.error("give MODELS EPISODES, optionally a second MODELS EPISODES")
    cfg = config.load(args.params)
    layout = layout_from_config(cfg)
    pairs = [tuple(args.dirs[i:i + 2]) for i in range(0, len(args.dirs), 2)]
    out: dict = {}
    for v in VARIANTS:
        ds = build_dataset(v, layout, f"{args.data}/observations/observations.parquet",
                           f"{args.data}/observations/truth.parquet", f"{args.data}/labels/labels.parquet")
        split = split_episodes(ds.keys, cfg.train.validation_fraction, cfg.train.test_fraction, cfg.train.seed)
        tc = [test_counts(m, v, ds, split, layout) for m, _ in pairs]
        ic = [imitation_counts(e, f"phi_{v}") for _, e in pairs]
        out[v] = []
        for (m, e), (tok, tn), (iok, inn) in zip(pairs, tc, ic):
            b, c = mission_bootstrap(tok, tn, 10000, 0), mission_bootstrap(iok, inn, 10000, 0)
            out[v].append({"models": m, "episodes": e,
                           "test_accuracy": b.estimate, "test_ci95_episode_bootstrap": [b.lo, b.hi],
                           "imitation_accuracy": c.estimate, "imitation_ci95_mission_bootstrap": [c.lo, c.hi]})
        if len(pairs) == 2:
            d = paired_bootstrap(tc[1][0], tc[1][1], tc[0][0], tc[0][1], 10000, 0)
            e = paired_bootstrap(ic[1][0], ic[1][1], ic[0][0], ic[0][1], 10000, 0)
            out[v].append({"second_minus_first_test": [d.estimate, d.lo, d.hi],
                           "second_minus_first_imitation": [e.estimate, e.lo, e.hi]})
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
