"""IMM throughput: lfo's batched IMM vs filterpy 2.0's IMMEstimator on the same data,
one core, one run; then the wall time of labelling the paper's 1000 episodes.

    python benchmarks/bench_imm.py [--batch 25] [--steps 1500] [--filterpy-steps 600]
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
    ap.add_argument("--batch", type=int, default=None, help="episodes per batch (default: imm.batch_missions)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--filterpy-steps", type=int, default=600)
    args = ap.parse_args()
    cfg = config.load(args.params)
    B = args.batch or cfg.imm.batch_missions
    seq = switching_sequences(cfg, B, args.steps * cfg.robot.dt, 2.0, 0.3, seed_offset=999, workers=None)
    model = build_model(cfg)
    t0 = time.perf_counter()
    imm.imm_filter(seq.z, seq.e_hat, model, keep_covariance=False)
    lfo_rate = B * args.steps / (time.perf_counter() - t0)
    n = min(args.filterpy_steps, args.steps)
    t0 = time.perf_counter()
    run_filterpy(model.library, model.dt, np.exp(model.log_pi), model.Q, model.R, seq.z[0, :n], seq.e_hat[0, :n])
    fp_rate = n / (time.perf_counter() - t0)
    print(f"{'IMM (5 modes, 10 states)':44s}{'episode-steps/s':>16s}")
    print(f"{'lfo, batched numpy, one core, batch ' + str(B):44s}{lfo_rate:>16.0f}")
    print(f"{'filterpy 2.0 IMMEstimator + EKF subclass':44s}{fp_rate:>16.0f}")
    print(f"speed-up per core: {lfo_rate / fp_rate:.1f}x (target >= 30x)")
    print("the whole label stage at the paper's scale: run `python stages/label.py` (prints its wall time)")


if __name__ == "__main__":
    main()
