"""A re-runnable mutation check of lfo's core modules (issue 26; docs/testing.md).

Each entry of :data:`MUTANTS` is one realistic single mutation of the source (an operator
flip, an off-by-one, a transpose, a wrong axis, a dropped term, swapped arguments, a
boundary ``<`` for ``<=``, a wrong sign): its ``old`` text must occur exactly once in its
file (else the check stops at once, naming the mutant: the list cannot rot silently).
For each mutant the script

1. writes the mutated file into a scratch copy of the repository (the checkout itself is
   never written: a Ctrl-C at any moment leaves it as it was, and the scratch folder is
   removed on the way out);
2. runs only the mutant's test files there (``pytest -x -q -n 0 -p no:cacheprovider``, with
   ``PYTHONPATH`` on the copy) with a per-mutant timeout;
3. restores the pristine file (same bytes, same mtime) in the copy.

numba: the kernels (``lfo/inference/fused.py``, ``lfo/world/kernels.py``) are compiled into
numba's on-disk cache.  The copy runs with ``NUMBA_CACHE_DIR`` in the scratch folder,
warmed by the baseline run; a mutant of a jitted module runs on a throwaway copy of that
cache, so its kernels are compiled from the mutated source (numba keys its cache on the
source file's mtime and size) and the warm cache stays that of the pristine source.

Usage::

    nice -n 19 python benchmarks/mutations.py            # every mutant (about 15 minutes)
    python benchmarks/mutations.py --only imm-pi-transposed fused-pi-transposed
    python benchmarks/mutations.py --list                # the mutants and their test files
    python benchmarks/mutations.py --check               # only that every pattern still matches

Exit status 0 when at least ``--min-score`` (0.9) of the non-equivalent mutants are killed
and every mutant declared equivalent survived (a declared-equivalent mutant that is killed
is reported: its declaration is wrong); 1 otherwise; 2 if the list no longer matches the
source or the unmutated tests fail.
"""
from __future__ import annotations

import argparse
import ast
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]

#: test files per area (the mutant's own, run with -x: the first failure kills it)
TESTS = {
    "imm": ["tests/test_imm.py", "tests/test_imm_fused.py"],
    "fused": ["tests/test_imm_fused.py", "tests/test_imm.py"],
    "controllers": ["tests/test_controllers.py", "tests/test_imm_fused.py"],
    "robot": ["tests/test_robotarium.py", "tests/test_safety.py", "tests/test_engine_kernels.py"],
    "expert": ["tests/test_expert.py", "tests/test_goal_rules.py", "tests/test_engine_kernels.py"],
    "intruders": ["tests/test_intruders.py"],
    "engine-kernels": ["tests/test_intruders.py", "tests/test_engine_kernels.py"],
    "metrics": ["tests/test_statistics.py"],
    "atomic": ["tests/test_atomic.py", "tests/test_atomic_strays.py", "tests/test_signals.py"],
    "faults": ["tests/test_faults.py"],
    "episodes": ["tests/test_episodes_io.py", "tests/test_mcap_integrity.py", "tests/test_mcap_format.py"],
    "policies": ["tests/test_policies.py"],
}


class Mutant(NamedTuple):
    id: str
    path: str  # relative to the repository
    old: str  # must occur exactly once in the file
    new: str
    tests: str  # a key of TESTS
    what: str  # the bug it stands for
    equivalent: str | None = None  # why no test can tell it apart (docs/testing.md), if so


IMM, FUSED = "lfo/inference/imm.py", "lfo/inference/fused.py"
CP, BASE = "lfo/world/controllers/cyclic_pursuit.py", "lfo/world/controllers/base.py"
ROBOT, EXPERT, INTR = "lfo/world/robot.py", "lfo/world/expert.py", "lfo/world/intruders.py"
METRICS, ATOMIC, EPIS, POL = ("lfo/evaluation/metrics.py", "lfo/io/atomic.py", "lfo/io/episodes.py",
                              "lfo/world/policies.py")

MUTANTS = [
    # ------------------------------------------------------------ IMM (numpy path)
    Mutant("imm-pi-transposed", IMM, "a = model.log_pi[None, :, :] + state.log_mu[:, :, None]",
           "a = model.log_pi.T[None, :, :] + state.log_mu[:, :, None]", "imm", "mixing with Pi transposed"),
    Mutant("imm-omega-untransposed", IMM, "_moments(np.swapaxes(omega, 1, 2), state.x, state.P)",
           "_moments(omega, state.x, state.P)", "imm", "mixing weights omega_ij read as omega_ji"),
    Mutant("imm-moments-dropped-term", IMM,
           "cov = (w @ second).reshape(B, -1, n, n) - dm[..., :, None] * dm[..., None, :]",
           "cov = (w @ second).reshape(B, -1, n, n)", "imm", "mixture covariance without the mean's correction"),
    Mutant("imm-joseph-sign", IMM, "IK = eye - K", "IK = eye + K", "imm", "Joseph form with I + K"),
    Mutant("imm-logdet-factor", IMM, "logdet = 2.0 * np.log(", "logdet = 1.0 * np.log(", "imm",
           "log det S from the Cholesky diagonal without the factor 2"),
    Mutant("imm-missing-frame-loglik", IMM, "log_lik = np.where(sm, log_lik, 0.0)",
           "log_lik = np.where(sm, log_lik, log_lik)", "imm", "a missing frame scored against z = 0"),
    Mutant("imm-online-one-early", IMM, "online, lagged = res.mu[:, :T], res.mu[:, 1:]",
           "online, lagged = np.concatenate([res.mu[:, :1], res.mu[:, :T - 1]], axis=1), res.mu[:, 1:]", "imm",
           "the online label at step k taken from mu after z(k-1)"),
    Mutant("imm-lagged-is-online", IMM, "online, lagged = res.mu[:, :T], res.mu[:, 1:]",
           "online, lagged = res.mu[:, :T], res.mu[:, :T]", "imm", "the one-step-lag posterior is the online one"),
    Mutant("imm-emissions-one-early", IMM, "emis = res.log_lik[:, 1:]", "emis = res.log_lik[:, :T]", "imm",
           "smoothing emissions of controller(k) = likelihood of z(k) instead of z(k+1)"),
    Mutant("imm-forward-wrong-axis", IMM, "a = logsumexp(prev[:, :, None] + log_pi[None], axis=1) + log_lik[:, k]",
           "a = logsumexp(prev[:, :, None] + log_pi[None], axis=2) + log_lik[:, k]", "imm",
           "forward pass summed over the wrong mode axis"),
    Mutant("imm-backward-transposed", IMM, "b = logsumexp(log_pi[None] + (log_lik[:, k + 1]",
           "b = logsumexp(log_pi.T[None] + (log_lik[:, k + 1]", "imm", "backward pass with Pi transposed"),
    Mutant("imm-viterbi-wrong-axis", IMM, "back[:, k] = np.argmax(cand, axis=1)",
           "back[:, k] = np.argmax(cand, axis=2)", "imm", "Viterbi back-pointers over the wrong axis"),
    Mutant("imm-em-normalise-columns", IMM, "return counts / counts.sum(axis=1, keepdims=True)",
           "return counts / counts.sum(axis=0, keepdims=True)", "imm", "EM's Pi normalised by columns"),
    Mutant("imm-transition-off-by-one", IMM, "(1.0 - stay) / (n_modes - 1)", "(1.0 - stay) / n_modes", "imm",
           "default Pi's off-diagonal mass over M instead of M - 1 modes"),
    Mutant("imm-env-one-late", IMM, "step = imm_step(state, z[:, k], e_hat[:, k - 1], model",
           "step = imm_step(state, z[:, k], e_hat[:, k], model", "imm",
           "the step into k predicted with e_hat(k) instead of e_hat(k-1)"),
    Mutant("imm-lse-no-guard", IMM, "m = np.where(np.isfinite(m), m, 0.0)", "m = m", "imm",
           "logsumexp without the all -inf guard"),
    # ------------------------------------------------------------ IMM (fused kernels, numba)
    Mutant("fused-pi-transposed", FUSED, "a[i, j] = log_pi[i, j] + log_mu[i]", "a[i, j] = log_pi[j, i] + log_mu[i]",
           "fused", "compiled mixing with Pi transposed"),
    Mutant("fused-loglik-logdet", FUSED, "ll = -0.5 * (chi2 + 2.0 * logdet + n * LOG_2PI)",
           "ll = -0.5 * (chi2 + logdet + n * LOG_2PI)", "fused", "compiled log-likelihood without 2 log det L"),
    Mutant("fused-gain-sign", FUSED, "_axpy(dims, xo, V[t], F[1, t])", "_axmy(dims, xo, V[t], F[1, t])", "fused",
           "compiled update moving against the innovation"),
    Mutant("fused-covariance-sign", FUSED, "L[a, c] -= f * V[t, c]", "L[a, c] += f * V[t, c]", "fused",
           "compiled covariance update P^- + V^T V"),
    Mutant("fused-backward-one-early", FUSED, "v[j] = log_pi[i, j] + (log_lik[e, k + 1, j]",
           "v[j] = log_pi[i, j] + (log_lik[e, k, j]", "fused", "compiled backward pass one step early"),
    Mutant("fused-viterbi-ties", FUSED, "if cand > best:", "if cand >= best:", "fused",
           "compiled Viterbi breaking ties to the highest mode"),
    Mutant("fused-moments-sign", FUSED, "_axmy(dims, cov[j, q], dm, dm[q])",
           "_axpy(dims, cov[j, q], dm, dm[q])", "fused", "compiled mixture covariance, wrong sign"),
    Mutant("fused-sat-flipped", FUSED, "if norm > smax:", "if norm < smax:", "fused",
           "compiled sat() clipping the slow robots"),
    Mutant("fused-pair-rows-h", FUSED, "diff[p, 0], diff[p, 1] = dx, dy\n        h = (dx * dx + dy * dy) - r2",
           "diff[p, 0], diff[p, 1] = dx, dy\n        h = (dx * dx + dy * dy) + r2", "fused",
           "compiled safety filter's barrier h with +R^2"),
    Mutant("fused-screen-cube", FUSED, "b = gamma * (h * h * h) if h >= 0.0 else recovery * h",
           "b = gamma * (h * h) if h >= 0.0 else recovery * h", "fused",
           "the safe-prediction screen with h^2 for h^3 (a looser bound: calls unsafe predictions safe)"),
    # ------------------------------------------------------------ controllers
    Mutant("cp-successor", CP, "np.roll(np.arange(n), -1)", "np.roll(np.arange(n), 1)", "controllers",
           "cyclic pursuit chasing the predecessor"),
    Mutant("cp-radius-sign", CP, "self.r_cp ** 2 - (c1.real ** 2 + c1.imag ** 2)",
           "(c1.real ** 2 + c1.imag ** 2) - self.r_cp ** 2", "controllers", "Stuart-Landau radius term's sign"),
    Mutant("formation-jacobian-factor", BASE, "2.0 * d[..., :, None] * d[..., None, :]",
           "d[..., :, None] * d[..., None, :]", "controllers", "formation Jacobian without the 2 d d^T factor"),
    Mutant("formation-velocity-axis", BASE, "out[..., 1] = k * (W * dy).sum(axis=-1)",
           "out[..., 1] = k * (W * dy).sum(axis=-2)", "controllers", "formation y velocity summed over i"),
    Mutant("leader-follower-edge", "lfo/world/controllers/leader_follower.py", "a[v, u] = 1.0", "a[u, v] = 1.0",
           "controllers", "the follower graph's edges reversed"),
    Mutant("wedge-centroid-denominator", "lfo/world/controllers/blocking.py",
           "return clip_norm(e[band].sum(axis=0) / len(band), r_block)",
           "return clip_norm(e[band].sum(axis=0) / len(seen), r_block)", "controllers",
           "wedge's band centroid divided by the seen count"),
    Mutant("circle-goal-axis", "lfo/world/controllers/circle.py", "p.sum(axis=-2) / p.shape[-2]",
           "p.sum(axis=-2) / p.shape[-1]", "controllers", "circle's centroid divided by 2, not N"),
    Mutant("clip-norm-max", BASE, "np.minimum(1.0, limit / np.maximum(n, 1e-300))",
           "np.maximum(1.0, limit / np.maximum(n, 1e-300))", "controllers", "clip_norm scaling up"),
    # ------------------------------------------------------------ robot model and barrier
    Mutant("si-unicycle-sign", ROBOT, "out[..., 1] = (c * u[..., 1] - s * u[..., 0]) / d",
           "out[..., 1] = (c * u[..., 1] + s * u[..., 0]) / d", "robot", "SI -> unicycle turn rate's sign"),
    Mutant("wheels-turn-factor", ROBOT, "out[..., 1] = r * (right - left) / (2.0 * half)",
           "out[..., 1] = r * (right - left) / half", "robot", "wheel speeds -> w with base/2 for base"),
    Mutant("drive-wheels-swapped", ROBOT, "right, left = min(max(v + w, -lim), lim), min(max(v - w, -lim), lim)",
           "right, left = min(max(v - w, -lim), lim), min(max(v + w, -lim), lim)", "robot",
           "one team's drive with the wheels swapped"),
    Mutant("wrap-angle-interval", ROBOT, "return np.pi - np.mod(np.pi - theta, 2.0 * np.pi)",
           "return np.mod(theta + np.pi, 2.0 * np.pi) - np.pi", "robot", "headings wrapped to [-pi, pi)"),
    Mutant("pair-alpha-exponent", ROBOT, "np.where(h >= 0.0, barrier.gamma * h ** 3, barrier.recovery_rate * h)",
           "np.where(h >= 0.0, barrier.gamma * h ** 2, barrier.recovery_rate * h)", "robot",
           "class-K function h^2 for h^3"),
    Mutant("barrier-pair-row-sign", ROBOT, "A[..., lay.rows, lay.ii, :] = -2.0 * diff",
           "A[..., lay.rows, lay.ii, :] = 2.0 * diff", "robot", "pair row of robot i with the wrong sign"),
    Mutant("nominal-check-flipped", ROBOT,
           "if -2.0 * (dx * (ui - U[j][0]) + dy * (vi - U[j][1])) > (g * h * h * h if h >= 0.0 else kr * h):",
           "if -2.0 * (dx * (ui - U[j][0]) + dy * (vi - U[j][1])) < (g * h * h * h if h >= 0.0 else kr * h):",
           "robot", "the fast path's pair check inverted"),
    Mutant("wall-limit-sign", ROBOT, "return np.array([arena.x_max - m, arena.x_min + m,",
           "return np.array([arena.x_max + m, arena.x_min + m,", "robot", "the +x wall margin outside the arena"),
    Mutant("wheel-rhombus-factor", ROBOT, "outside = x + k * y > cap", "outside = x + y > cap", "robot",
           "wheel projection's test without k"),
    # ------------------------------------------------------------ expert
    Mutant("expert-band-boundary", EXPERT, "n_band = sum(r.r_r ** 2 < x <= r.r_R ** 2 for x in d2)",
           "n_band = sum(r.r_r ** 2 < x < r.r_R ** 2 for x in d2)", "expert", "r_R outside the band"),
    Mutant("expert-inner-boundary", EXPERT, "n_in_r = sum(x <= r.r_r ** 2 for x in d2)",
           "n_in_r = sum(x < r.r_r ** 2 for x in d2)", "expert", "r_r outside the inner disc"),
    Mutant("expert-band-cap", EXPERT, "return int(_table(tuple(index.items()))[6 * min(n_in_r, 2) + 2 * min(n_band, 2)",
           "return int(_table(tuple(index.items()))[6 * min(n_in_r, 2) + 2 * min(n_band, 1)", "expert",
           "two intruders in the band counted as one"),
    Mutant("expert-gathered-any", EXPERT, "<= r_gather ** 2).all(axis=-1)", "<= r_gather ** 2).any(axis=-1)",
           "expert", "gathered = any robot near c_B"),
    Mutant("expert-rules-swapped", EXPERT, '("2+", None, False, "circle"),\n    ("2+", None, True, "cyclic_pursuit"),',
           '("2+", None, True, "circle"),\n    ("2+", None, False, "cyclic_pursuit"),', "expert",
           "gather and pursue swapped"),
    # ------------------------------------------------------------ intruders
    Mutant("retreat-near-intruder", INTR, "target[m] = sample_S(rng, cfg)\n",
           "target[m] = sample_S(rng, cfg, near=pos[m])\n", "intruders",
           "retreat waypoint drawn near the intruder (one mission)"),
    Mutant("retreat-near-intruder-batch", INTR, "new_target[b, m] = sample_S(rngs[b], cfg)\n",
           "new_target[b, m] = sample_S(rngs[b], cfg, near=new_pos[b, m])\n", "intruders",
           "retreat waypoint drawn near the intruder (batches)"),
    Mutant("loiter-not-near", INTR,
           "            if reached:\n                target[m] = sample_S(rng, cfg, near=pos[m])\n        elif",
           "            if reached:\n                target[m] = sample_S(rng, cfg)\n        elif", "intruders",
           "loiter waypoint drawn anywhere in S"),
    Mutant("loiter-square", INTR, "if np.hypot(x - cx, y - cy) <= step and _in_S_point(x, y, cfg):",
           "if _in_S_point(x, y, cfg):",
           "intruders", "loiter waypoints in a square, not a disc"),
    Mutant("s-point-margin", INTR, "and x <= a.x_max - m and", "and x <= a.x_max and", "intruders",
           "the plain-float S test without the margin at x_max"),
    Mutant("capture-strict", INTR, "<= cap2 for a, b in zip(cx, cy)", "< cap2 for a, b in zip(cx, cy)",
           "intruders", "a defender at exactly eps_d does not capture (one mission)"),
    Mutant("capture-strict-numpy", INTR, "(ex <= ic.capture_radius ** 2)", "(ex < ic.capture_radius ** 2)",
           "intruders", "a defender at exactly eps_d does not capture (numpy batches)"),
    Mutant("capture-strict-kernel", "lfo/world/kernels.py", "if ex * ex + ey * ey <= cap2:",
           "if ex * ex + ey * ey < cap2:", "engine-kernels",
           "a defender at exactly eps_d does not capture (compiled batches)"),
    Mutant("breach-strict", INTR, "elif math.hypot(x, y) <= rB:", "elif math.hypot(x, y) < rB:", "intruders",
           "an attacker exactly on r_B has not breached"),
    Mutant("retreat-stays-retreat", INTR, "                mode[m] = LOITER\n", "                mode[m] = RETREAT\n",
           "intruders", "a retreater never loiters again"),
    Mutant("S-inverted", INTR, "np.linalg.norm(q, axis=-1) > r.r_S", "np.linalg.norm(q, axis=-1) < r.r_S",
           "intruders", "S inside r_S"),
    Mutant("attack-count-zero", INTR, "count = 1 + int(rng.integers(len(loitering)))",
           "count = int(rng.integers(len(loitering))) + 0", "intruders", "an initiation of zero attackers"),
    # ------------------------------------------------------------ metrics
    Mutant("wilson-centre", METRICS, "centre = (p + z * z / (2 * n)) / denom", "centre = (p + z * z / n) / denom",
           "metrics", "Wilson centre without the 2"),
    Mutant("bootstrap-off-by-one", METRICS, "rng.integers(0, n_missions, (samples, n_missions))",
           "rng.integers(0, n_missions - 1, (samples, n_missions))", "metrics",
           "the bootstrap never draws the last mission"),
    Mutant("paired-unpaired", METRICS, "return _ratio(th_a, dec_a, idx) - _ratio(th_b, dec_b, idx)",
           "return _ratio(th_a, dec_a, idx) - _ratio(th_b, dec_b, idx[::-1])", "metrics",
           "the paired bootstrap's pairing lost"),
    Mutant("balanced-precision", METRICS, "np.mean(np.diag(C)[present] / occ[present])",
           "np.mean(np.diag(C)[present] / C.sum(axis=0)[present])", "metrics",
           "balanced accuracy from precision (wrong axis)"),
    Mutant("confusion-transposed", METRICS, "np.bincount(true * n + pred, minlength=n * n)",
           "np.bincount(pred * n + true, minlength=n * n)", "metrics", "confusion matrix transposed"),
    # ------------------------------------------------------------ io/atomic
    Mutant("atomic-in-place", ATOMIC, "tmp_path = _temp_beside(Path(target))", "tmp_path = Path(target)", "atomic",
           "atomic_path writing the target in place"),
    Mutant("atomic-no-cleanup", ATOMIC, "            tmp_path.unlink(missing_ok=True)\n            _release(tmp_path)\n        full",
           "            _release(tmp_path)\n        full", "atomic", "a failed write leaves its temp file"),
    Mutant("sweep-takes-live", ATOMIC, "if _lock(fd) is True and _same_file(fd, path):",
           "if _same_file(fd, path):", "atomic", "the sweep removes a live writer's temp"),
    Mutant("sweep-any-name", ATOMIC, "if not is_temp(name) or path in _held_temps:",
           "if not name.startswith(\".\") or path in _held_temps:", "atomic",
           "the sweep removes hidden files it did not make"),
    Mutant("temp-lock-unchecked", ATOMIC, "if _lock(fd) is not None and _same_file(fd, path):",
           "if _lock(fd) is not None:", "atomic", "a temp swept before its writer locked it used anyway"),
    Mutant("sweep-never", ATOMIC, "    if folder not in _swept:\n        sweep(folder)", "    if False:\n        sweep(folder)",
           "atomic", "a killed writer's temps never swept"),
    Mutant("fork-keeps-locks", ATOMIC, "    _held_temps.clear()\n    _targets.clear()\n", "    _targets.clear()\n",
           "atomic", "a forked worker keeps the stage's temps looking live"),
    Mutant("full-names-temp", ATOMIC, "    target = _targets.get(Path(target), Path(target))", "    target = Path(target)",
           "faults", "a full disk named by the temp file, not the output"),
    Mutant("group-commit-on-error", ATOMIC, "        if exc_type is None:\n            self.commit()",
           "        if exc_type is not None:\n            self.commit()", "atomic",
           "a group committed when its writer failed"),
    Mutant("folder-not-removed", ATOMIC, "            if target.exists():\n                shutil.rmtree(target)\n",
           "", "atomic", "write_folder renaming onto an existing folder"),
    Mutant("mode-umask-inverted", ATOMIC, "stat.S_IWOTH) & ~_umask()", "stat.S_IWOTH) & _umask()", "atomic",
           "outputs' permissions from the umask itself"),
    # ------------------------------------------------------------ io/episodes
    Mutant("episodes-seen-twice", EPIS, "twice = (counts > 1) | ((counts > 0) & seen)", "twice = counts > 1",
           "episodes", "a step repeated across the bulk and per-message paths accepted"),
    Mutant("episodes-episode-off-by-one", EPIS, "episode[k:] = e", "episode[k + 1:] = e", "episodes",
           "episode numbers one step late"),
    Mutant("episodes-crc-no-magic", EPIS, "crc = zlib.crc32(view[:data_end])", "crc = zlib.crc32(view[8:data_end])",
           "episodes", "data CRC without the leading magic"),
    Mutant("episodes-seed-field", EPIS, "if seed[2] != mission:", "if seed[1] != mission:", "episodes",
           "the seed's mission compared with its purpose"),
    Mutant("episodes-stale-inverted", EPIS, "if stale.name not in wanted:", "if stale.name in wanted:", "episodes",
           "remove_stale_missions removing the wanted files"),
    # ------------------------------------------------------------ policies
    Mutant("redraw-same", POL, "(current + 1 + rng.integers(n - 1)) % n", "(current + rng.integers(n - 1)) % n",
           "policies", "a random switch that may keep the controller"),
    Mutant("random-switch-flipped", POL, "elif u < self.p_switch:", "elif u > self.p_switch:", "policies",
           "Phi_RAND switching with probability 1 - rate dt"),
    Mutant("intervals-censored", POL, "int(change[0] + len(c) - change[-1])", "int(change[0] + len(c) - change[-1] - 1)",
           "policies", "censored steps miscounted by one"),
    Mutant("fit-rate-n-minus-one", POL, "return len(intervals) / intervals.sum()",
           "return (len(intervals) - 1) / intervals.sum()", "policies", "switch rate (n - 1) / sum"),
    Mutant("mixed-rows-as-positions", POL, "sel = np.flatnonzero(np.isin(inp.rows, slots))",
           "sel = np.flatnonzero(np.isin(np.arange(len(inp.rows)), slots))", "policies",
           "Mixed matching batch positions to slots"),
]


def _jitted(text: str) -> bool:
    return "@_jit" in text


def check_patterns(root: Path) -> dict[str, str]:
    """Every mutant's ``old`` occurs exactly once in its file and the mutated file parses;
    returns the pristine text of each file.  Raises SystemExit(2) naming the first that does not."""
    texts: dict[str, str] = {}
    ids = [m.id for m in MUTANTS]
    if len(set(ids)) != len(ids):
        sys.exit(f"mutations: duplicate mutant ids {sorted(i for i in ids if ids.count(i) > 1)}")
    for m in MUTANTS:
        if m.tests not in TESTS:
            sys.exit(f"mutations: {m.id}: unknown test group {m.tests!r}")
        if m.path not in texts:
            texts[m.path] = (root / m.path).read_text()
        n = texts[m.path].count(m.old)
        if n != 1:
            sys.exit(f"mutations: {m.id}: its pattern occurs {n} times in {m.path} (expected once): "
                     f"the source changed, update the mutant\n  pattern: {m.old!r}")
        try:
            ast.parse(texts[m.path].replace(m.old, m.new))
        except SyntaxError as exc:
            sys.exit(f"mutations: {m.id}: the mutated {m.path} does not parse ({exc})")
    return texts


def _files(root: Path) -> list[str]:
    """The repository's files (tracked and untracked, not ignored), as git lists them."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (root / f).is_file()]


def _write(path: Path, text: str, mtime_ns: int | None = None) -> None:
    """Replace ``path`` by ``text`` atomically (temp file + rename), with ``mtime_ns`` if given."""
    tmp = path.with_name(f".{path.name}.mut")
    tmp.write_text(text)
    if mtime_ns is not None:
        os.utime(tmp, ns=(mtime_ns, mtime_ns))
    os.replace(tmp, path)


def _pytest(copy: Path, files: list[str], env: dict, timeout: float) -> tuple[str, float, str]:
    """Run the files in the copy; (outcome, seconds, last line of output)."""
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-n", "0", "-p", "no:cacheprovider", *files]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=copy, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True, text=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return "timeout", time.monotonic() - start, ""
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    seconds = time.monotonic() - start
    lines = [ln for ln in out.strip().splitlines() if ln.strip()]
    last = lines[-1] if lines else ""
    if proc.returncode == 0:
        return "survived", seconds, last
    if proc.returncode == 1:
        return "killed", seconds, last
    return f"error{proc.returncode}", seconds, "\n".join(lines[-15:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", metavar="ID", help="run only these mutants")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--check", action="store_true", help="only check that every pattern matches")
    ap.add_argument("--min-score", type=float, default=0.9)
    ap.add_argument("--timeout-factor", type=float, default=4.0,
                    help="a mutant's timeout: this times its tests' unmutated time, plus 60 s (plus 240 s to "
                         "compile a jitted module)")
    args = ap.parse_args(argv)
    texts = check_patterns(ROOT)
    chosen = MUTANTS
    if args.only:
        unknown = sorted(set(args.only) - {m.id for m in MUTANTS})
        if unknown:
            sys.exit(f"mutations: unknown mutant ids {unknown}")
        chosen = [m for m in MUTANTS if m.id in args.only]
    if args.list:
        for m in chosen:
            print(f"{m.id:32s} {m.path:42s} {' '.join(TESTS[m.tests])}")
        return 0
    if args.check:
        print(f"mutations: all {len(MUTANTS)} patterns match the source")
        return 0

    scratch = Path(tempfile.mkdtemp(prefix="lfo-mutations-"))
    try:
        copy, cache = scratch / "repo", scratch / "numba-cache"
        for f in _files(ROOT):
            dst = copy / f
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, dst)
        env = {k: v for k, v in os.environ.items() if k not in ("LFO_IMM_KERNEL", "LFO_ENGINE_KERNEL", "PYTEST_ADDOPTS")}
        env.update(PYTHONPATH=str(copy), NUMBA_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1", LFO_TRACKING="0")
        where = subprocess.run([sys.executable, "-c", "import lfo; print(lfo.__file__)"], cwd=copy, env=env,
                               capture_output=True, text=True).stdout.strip()
        if not where.startswith(str(copy)):
            sys.exit(f"mutations: the copy's lfo is not the one imported ({where!r})")
        # the unmutated tests must pass (this also warms the numba cache of the copy)
        groups = sorted({m.tests for m in chosen})
        baseline: dict[str, float] = {}
        for g in groups:
            outcome, seconds, last = _pytest(copy, TESTS[g], env, 1800)
            print(f"baseline {g:15s} {outcome:9s} {seconds:6.1f} s  {last}", flush=True)
            if outcome != "survived":
                print(last)
                sys.exit(f"mutations: the unmutated tests of {g} do not pass")
            baseline[g] = seconds
        rows = []
        for m in chosen:
            target = copy / m.path
            pristine, mtime = texts[m.path], target.stat().st_mtime_ns
            jitted = _jitted(pristine)
            own_cache = scratch / "numba-mutant"
            run_env = env
            try:
                _write(target, pristine.replace(m.old, m.new))
                if jitted:  # compile the mutant's kernels into a throwaway copy of the warm cache
                    shutil.rmtree(own_cache, ignore_errors=True)
                    shutil.copytree(cache, own_cache)
                    run_env = dict(env, NUMBA_CACHE_DIR=str(own_cache))
                timeout = args.timeout_factor * baseline[m.tests] + 60 + (240 if jitted else 0)
                outcome, seconds, last = _pytest(copy, TESTS[m.tests], run_env, timeout)
            finally:
                _write(target, pristine, mtime)
                shutil.rmtree(own_cache, ignore_errors=True)
            rows.append((m, outcome, seconds))
            print(f"{m.id:32s} {m.path.removeprefix('lfo/'):30s} {outcome:9s} {seconds:6.1f} s", flush=True)
            if outcome.startswith("error"):
                print(last)
        return report(rows, args.min_score)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def report(rows, min_score: float) -> int:
    print()
    print(f"| mutant | module | mutation | result | s |")
    print(f"|---|---|---|---|---|")
    for m, outcome, seconds in rows:
        shown = outcome + (" (declared equivalent)" if m.equivalent else "")
        print(f"| {m.id} | {m.path.removeprefix('lfo/')} | {m.what} | {shown} | {seconds:.1f} |")
    killed = [r for r in rows if r[1] != "survived"]
    equivalent = [r for r in rows if r[1] == "survived" and r[0].equivalent]
    wrong = [r for r in killed if r[0].equivalent]
    counted = len(rows) - len(equivalent)
    score = len(killed) / counted if counted else float("nan")
    print()
    print(f"mutants: {len(rows)}; killed {len(killed)} (timeouts {sum(r[1] == 'timeout' for r in rows)}, "
          f"errors {sum(r[1].startswith('error') for r in rows)}); survived {len(rows) - len(killed)}, of which "
          f"declared equivalent {len(equivalent)}")
    print(f"score: {len(killed)}/{counted} = {score:.3f} of the non-equivalent mutants killed")
    for m, outcome, _ in rows:
        if outcome == "survived" and not m.equivalent:
            print(f"SURVIVED (not declared equivalent): {m.id}: {m.what}")
    for m, _, _ in wrong:
        print(f"declared equivalent but killed: {m.id} (update its declaration)")
    return 0 if score >= min_score and not wrong else 1


if __name__ == "__main__":
    sys.exit(main())
