"""IMM throughput: lfo's batched IMM vs filterpy 2.0's IMMEstimator on the same data,
one core, one run; then the wall time of labelling the paper's 1000 episodes.

    python benchmarks/bench_imm.py [--batches 25,50,100] [--steps 1500] [--filterpy-steps 600]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from lfo import config, imm
from lfo.label import build_model
from lfo.oracle import run_filterpy
from lfo.validation import switching_sequences


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--batches", default=None,
                    help="comma-separated episodes per batch (default: imm.batch_missions, 50, 100)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--filterpy-steps", type=int, default=600)
    args = ap.parse_args()
    cfg = config.load(args.params)
    sizes = [int(b) for b in args.batches.split(",")] if args.batches else [cfg.imm.batch_missions, 50, 100]
    seq = switching_sequences(cfg, max(sizes), args.steps * cfg.robot.dt, 2.0, 0.3, workers=None)
    model = build_model(cfg)
    n = min(args.filterpy_steps, args.steps)
    t0 = time.perf_counter()
    run_filterpy(model.library, model.dt, np.exp(model.log_pi), model.Q, model.R, seq.z[0, :n], seq.e_hat[0, :n])
    fp_rate = n / (time.perf_counter() - t0)
    print(f"{'IMM (5 modes, 10 states), one core':44s}{'episode-steps/s':>16s}{'vs filterpy':>12s}")
    print(f"{'filterpy 2.0 IMMEstimator + EKF subclass':44s}{fp_rate:>16.0f}{1.0:>11.1f}x")
    for B in sizes:
        t0 = time.perf_counter()
        imm.imm_filter(seq.z[:B], seq.e_hat[:B], model, keep_covariance=False)
        rate = B * args.steps / (time.perf_counter() - t0)
        print(f"{'lfo batched IMM, batch of ' + str(B) + ' episodes':44s}{rate:>16.0f}{rate / fp_rate:>11.1f}x")
    print("target: >= 30x filterpy per core; the label stage prints its own wall time at the paper's scale")


if __name__ == "__main__":
    main()
