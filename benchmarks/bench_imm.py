"""IMM throughput: lfo's batched IMM vs filterpy 2.0's IMMEstimator on the same data,
one core, one run, for both motion models (nominal, safety-filtered: filterpy with the
same transition, quadprog per mode and step), and the safety-filtered bank's cost beside
the nominal one's at the same batch.

    python benchmarks/bench_imm.py [--batches 25,50,100] [--steps 1500] [--filterpy-steps 600]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from lfo import config
from lfo.inference import imm
from lfo.inference.labelling import build_model
from lfo.inference.validation import switching_sequences

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.oracle
from tests.oracle import run_filterpy  # noqa: E402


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
    n = min(args.filterpy_steps, args.steps)
    print(f"{'IMM (5 modes, 10 states), one core':60s}{'episode-steps/s':>16s}{'vs filterpy':>12s}"
          f"{'vs nominal':>12s}")
    nominal_rate = {}
    for mm in ("nominal", "safety_filtered"):
        model = build_model(config.replace(cfg, **{"imm.motion_model": mm}))
        t0 = time.perf_counter()
        run_filterpy(model.library, model.dt, np.exp(model.log_pi), model.Q, model.R, seq.z[0, :n],
                     seq.e_hat[0, :n], model.barrier)
        fp_rate = n / (time.perf_counter() - t0)
        print(f"{mm + ': filterpy 2.0 IMMEstimator + EKF subclass':60s}{fp_rate:>16.0f}{1.0:>11.1f}x")
        for B in sizes:
            t0 = time.perf_counter()
            imm.imm_filter(seq.z[:B], seq.e_hat[:B], model, keep_covariance=False)
            rate = B * args.steps / (time.perf_counter() - t0)
            nominal_rate.setdefault(B, rate)
            print(f"{mm + ': lfo batched IMM, batch of ' + str(B) + ' episodes':60s}{rate:>16.0f}"
                  f"{rate / fp_rate:>11.1f}x{rate / nominal_rate[B]:>11.2f}x")
    print("the label stage prints its own wall time and rate at the paper's scale (reports/label/timing.json)")


if __name__ == "__main__":
    main()
