"""IMM throughput in one run, BLAS threads pinned to 1: this tree's IMM (the fused kernels
and its numpy path) beside filterpy 2.0's IMMEstimator (one core, the same data: for the
safety-filtered models filterpy with the same transition, quadprog per mode and step) and
beside a reference commit's IMM (its own lfo from ``git archive <commit> lfo``, in a
subprocess), for both motion models; then one label batch (``imm.batch_missions``
demonstration missions of data/observations, their first ``--label-steps`` steps) through
``label_batch`` in both trees, and ``label_missions`` on two batches with 1 and 2 workers.

    python benchmarks/bench_imm.py [--reference 983cde5] [--batch 25] [--steps 1500]
        [--filterpy-steps 400] [--label-steps 2000] [--observations data/observations/observations.parquet]

The reference's mu, x_hat and log-likelihoods on the same sequences are compared with
this tree's (max abs differences printed).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference import reference_tree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = "983cde5"  # the last commit before the fused IMM step (issue 25 item 3)
PINNED = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")

#: what each side runs with its own lfo (PYTHONPATH): the IMM on the switching sequences,
#: then label_batch on real missions; arrays saved for the comparison
MEASURE = r"""
import inspect, json, sys, time
import numpy as np
from lfo import config
from lfo.inference import imm, labelling
from lfo.inference.validation import switching_sequences
from lfo.io.tables import ObservationReader
params, out, batch, steps, label_steps, obs_path, kernel = sys.argv[1:8]
batch, steps, label_steps = int(batch), int(steps), int(label_steps)
cfg = config.load(params)
kw = {"kernel": kernel} if "kernel" in inspect.signature(imm.imm_filter).parameters else {}
if kernel != "-" and not kw:
    raise SystemExit("this lfo has no kernel argument")
seq = switching_sequences(cfg, batch, steps * cfg.robot.dt, 2.0, 0.3, workers=None)
res, arrays = {}, {}
for mm in ("nominal", "safety_filtered"):
    model = labelling.build_model(config.replace(cfg, **{"imm.motion_model": mm}))
    imm.imm_filter(seq.z[:, :20], seq.e_hat[:, :20], model, keep_covariance=False, **kw)  # warm-up (compile)
    best = float("inf")
    for _ in range(2):
        t0 = time.perf_counter()
        r = imm.imm_filter(seq.z, seq.e_hat, model, keep_covariance=False, **kw)
        best = min(best, time.perf_counter() - t0)
    res[mm] = batch * steps / best
    arrays.update({f"{mm}_mu": r.mu, f"{mm}_x_hat": r.x_hat, f"{mm}_log_lik": r.log_lik})
rd = ObservationReader(obs_path, cfg.team.n_robots, cfg.intruders.n_intruders)
obs = [o._replace(z=o.z[:label_steps], e_hat=o.e_hat[:label_steps], episode=o.episode[:label_steps])
       for o in rd.read(rd.missions[:cfg.imm.batch_missions])]
import os
if kw:
    os.environ["LFO_IMM_KERNEL"] = kernel
labelling.label_batch([o._replace(z=o.z[:20], e_hat=o.e_hat[:20], episode=o.episode[:20]) for o in obs], cfg)
t0 = time.perf_counter()
labs, _ = labelling.label_batch(obs, cfg)
res["label_batch"] = sum(len(o.z) for o in obs) / (time.perf_counter() - t0)
for i, l in enumerate(labs):
    arrays[f"label_mu_{i}"] = l.mu
    arrays[f"label_smoothed_{i}"] = l.labels["smoothed"]
    arrays[f"label_online_{i}"] = l.labels["online"]
two = obs + [o._replace(mission=o.mission + 1000) for o in obs]  # two batches
for w in (1, 2):
    t0 = time.perf_counter()
    for _ in labelling.label_missions(cfg, two, workers=w):
        pass
    res[f"label_{w}_workers"] = sum(len(o.z) for o in two) / (time.perf_counter() - t0)
np.savez(out, **arrays)
print(json.dumps(res))
"""


def _pinned_env(pythonpath: Path) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(pythonpath))
    for var in PINNED:
        env[var] = "1"
    env.pop("LFO_IMM_KERNEL", None)
    return env


def measure(tree: Path, out: Path, args, kernel: str, params: Path | None = None) -> dict:
    cmd = [sys.executable, "-c", MEASURE, str(Path(params or args.params).resolve()), str(out), str(args.batch),
           str(args.steps), str(args.label_steps), str(Path(args.observations).resolve()), kernel]
    r = subprocess.run(cmd, env=_pinned_env(tree), capture_output=True, text=True, cwd=tree)  # tree first on sys.path
    if r.returncode != 0:
        raise SystemExit(f"bench_imm: the run with lfo from {tree} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def filterpy_rates(args) -> dict:
    """filterpy on one sequence, in a pinned subprocess of this tree (the oracle of the tests)."""
    code = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[3])
from lfo import config
from lfo.inference.labelling import build_model
from lfo.inference.validation import switching_sequences
from tests.oracle import run_filterpy
cfg = config.load(sys.argv[1]); n = int(sys.argv[2])
seq = switching_sequences(cfg, 1, n * cfg.robot.dt, 2.0, 0.3, workers=None)
out = {}
for mm in ("nominal", "safety_filtered"):
    model = build_model(config.replace(cfg, **{"imm.motion_model": mm}))
    t0 = time.perf_counter()
    run_filterpy(model.library, model.dt, np.exp(model.log_pi), model.Q, model.R, seq.z[0], seq.e_hat[0], model.barrier)
    out[mm] = n / (time.perf_counter() - t0)
print(json.dumps(out))
"""
    r = subprocess.run([sys.executable, "-c", code, str(Path(args.params).resolve()), str(args.filterpy_steps),
                        str(ROOT)], env=_pinned_env(ROOT), capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"bench_imm: filterpy failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    import numpy as np
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=REFERENCE)
    ap.add_argument("--params", default=str(ROOT / "params.yaml"))
    ap.add_argument("--batch", type=int, default=25, help="episodes filtered together (imm.batch_missions)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--filterpy-steps", type=int, default=400)
    ap.add_argument("--label-steps", type=int, default=2000, help="first steps of each mission in the label batch")
    ap.add_argument("--observations", default=str(ROOT / "data" / "observations" / "observations.parquet"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tree = reference_tree(args.reference, tmp / "ref", Path(args.params))
        ref = measure(tree, tmp / "ref.npz", args, "-", tree / "params.yaml")
        fused = measure(ROOT, tmp / "fused.npz", args, "fused")
        plain = measure(ROOT, tmp / "numpy.npz", args, "numpy")
        fp = filterpy_rates(args)
        a, b, c = np.load(tmp / "ref.npz"), np.load(tmp / "fused.npz"), np.load(tmp / "numpy.npz")
        diffs = {k: max(float(np.abs(a[k] - b[k]).max()), float(np.abs(a[k] - c[k]).max()) if k in c else 0.0)
                 for k in a.files if not k.startswith("label_") or k.startswith("label_mu")}
        same_labels = all((a[k] == b[k]).all() for k in a.files if k.startswith(("label_smoothed", "label_online")))
    print(f"one core per run (BLAS threads 1); batch of {args.batch} episodes, {args.steps} steps; "
          f"filterpy on one sequence of {args.filterpy_steps} steps")
    print(f"{'IMM (5 modes, 10 states)':44s}{'episode-steps/s':>16s}{'vs filterpy':>12s}{'vs reference':>13s}")
    for mm in ("nominal", "safety_filtered"):
        print(f"{mm + ': filterpy 2.0 IMMEstimator':44s}{fp[mm]:16.0f}{1.0:11.1f}x")
        for name, r in ((f"reference {args.reference}", ref), ("this tree, numpy path", plain),
                        ("this tree, fused", fused)):
            print(f"{mm + ': ' + name:44s}{r[mm]:16.0f}{r[mm] / fp[mm]:11.1f}x{r[mm] / ref[mm]:12.2f}x")
    print(f"\nlabel stage work, default params, {args.label_steps} steps of each mission of one batch "
          f"(episode-steps/s)")
    for key, what in (("label_batch", "label_batch, one batch, one process"),
                      ("label_1_workers", "label_missions, two batches, 1 worker"),
                      ("label_2_workers", "label_missions, two batches, 2 workers")):
        print(f"{what:44s}{'reference':>10s}{ref[key]:9.0f}{'numpy':>8s}{plain[key]:9.0f}{'fused':>8s}"
              f"{fused[key]:9.0f}{fused[key] / ref[key]:8.2f}x")
    worst = max(diffs.values())
    print(f"\nmax |this tree - reference| over mu, x_hat, log-likelihoods, label mu: {worst:.2e} "
          f"({', '.join(f'{k} {v:.1e}' for k, v in diffs.items() if not k.startswith('label_mu'))}); "
          f"online and smoothed labels {'identical' if same_labels else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
