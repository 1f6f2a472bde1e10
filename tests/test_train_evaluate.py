"""Phi_GT / Phi_IMM training, the saved policy, Phi_RAND and the evaluation metrics."""
import dataclasses

import numpy as np
import pytest

from lfo.world.controllers import N_CONTROLLERS
from lfo import config
from lfo.evaluation.closed_loop import evaluate
from lfo.learning.imitator import TEST, TRAIN, VALIDATION, FeatureLayout, MLPPolicy, PolicyFileError, features, layout_from_config, save_policy, split_episodes, train_policy
from lfo.evaluation.metrics import wilson_interval


def _train_cfg(cfg, **kw):
    return dataclasses.replace(cfg.train, **kw)


def test_mlp_learns_a_known_rule(cfg):
    """A known synthetic rule over the policy's real features: the controller is the
    argmax of fixed random linear scores of the (sorted) intruder distances."""
    rng = np.random.default_rng(0)
    layout = FeatureLayout(("intruders", "intruder_distances"), True, 5, 3)
    e = rng.uniform(-1.2, 1.2, (30000, 3, 2))
    X = features(layout, np.zeros((len(e), 5, 2)), e)
    W = rng.normal(size=(X.shape[1], 5))
    y = np.argmax(X @ W, axis=1)
    keys = np.arange(len(y)) // 100
    split = split_episodes(keys, 0.15, 0.15, 1)
    res = train_policy(X, y, split, _train_cfg(cfg, epochs=60, patience=8, hidden=(32, 32), learning_rate=0.003), N_CONTROLLERS)
    test = split == TEST
    with np.errstate(all="ignore"):
        import torch
        pred = res.model(torch.as_tensor((X[test] - res.mean) / res.std, dtype=torch.float32)).argmax(1).numpy()
    assert (pred == y[test]).mean() > 0.99


def test_cosine_schedule_anneals_from_the_peak_to_zero(cfg):
    """lr_schedule cosine: learning_rate at the first step, half of it halfway, 0 after the last
    (closed form 0.5 lr (1 + cos(pi t / T))); constant: learning_rate at every step."""
    from lfo.learning.imitator import _learning_rate
    cos = _train_cfg(cfg, lr_schedule="cosine", learning_rate=0.02)
    assert [_learning_rate(cos, t, 100) for t in (0, 50, 100)] == pytest.approx([0.02, 0.01, 0.0], abs=1e-15)
    assert _learning_rate(cos, 25, 100) == pytest.approx(0.01 * (1 + 2 ** -0.5))
    const = _train_cfg(cfg, lr_schedule="constant", learning_rate=0.003)
    assert {_learning_rate(const, t, 100) for t in (0, 37, 99)} == {0.003}


def test_history_is_one_entry_per_epoch_with_running_train_scores(cfg):
    """Train loss and accuracy are the epoch's running means over its batches: with one
    batch per epoch they are the loss and accuracy of the model before that epoch's step."""
    import torch
    rng = np.random.default_rng(4)
    X, y = rng.normal(size=(400, 3)), rng.integers(0, 5, 400)
    split = np.where(np.arange(400) % 4 == 0, VALIDATION, TRAIN)
    c = _train_cfg(cfg, epochs=1, batch_size=1000, patience=5)
    res = train_policy(X, y, split, c, N_CONTROLLERS)
    assert {k: len(v) for k, v in res.history.items()} == dict.fromkeys(res.history, 1)
    torch.manual_seed(c.seed)  # the untrained model train_policy starts from
    from lfo.learning.imitator import make_mlp
    m0 = make_mlp(3, c.hidden, c.activation, N_CONTROLLERS)
    tr = split == TRAIN
    with torch.no_grad():
        logits = m0(torch.as_tensor((X[tr] - res.mean) / res.std, dtype=torch.float32))
    assert res.history["train_accuracy"][0] == pytest.approx(float((logits.argmax(1).numpy() == y[tr]).mean()))
    assert res.history["train_loss"][0] == pytest.approx(
        float(torch.nn.functional.cross_entropy(logits, torch.as_tensor(y[tr]))), rel=1e-6)


def test_split_is_by_episode_into_three_disjoint_sets():
    keys = np.repeat(np.arange(60), 37)
    split = split_episodes(keys, 0.2, 0.15, 3)
    sets = [set(keys[split == s]) for s in (TRAIN, VALIDATION, TEST)]
    assert [len(s) for s in sets] == [39, 12, 9]
    assert not (sets[0] & sets[1]) and not (sets[0] & sets[2]) and not (sets[1] & sets[2])
    np.testing.assert_array_equal(split, split_episodes(keys, 0.2, 0.15, 3))
    assert not np.array_equal(split, split_episodes(keys, 0.2, 0.15, 4))
    with pytest.raises(ValueError, match="at least 3"):
        split_episodes(np.zeros(10), 0.2, 0.2, 0)


def test_training_never_looks_at_the_test_rows(cfg):
    """Garbage in the test rows (labels and features) changes nothing of the fit."""
    rng = np.random.default_rng(9)
    X, y = rng.normal(size=(3000, 4)), rng.integers(0, 5, 3000)
    split = split_episodes(np.arange(3000) // 30, 0.2, 0.2, 0)
    Xg, yg = X.copy(), y.copy()
    Xg[split == TEST] = 1e6
    yg[split == TEST] = 0
    a = train_policy(X, y, split, _train_cfg(cfg, epochs=3), N_CONTROLLERS)
    b = train_policy(Xg, yg, split, _train_cfg(cfg, epochs=3), N_CONTROLLERS)
    assert a.history == b.history
    np.testing.assert_array_equal(a.mean, b.mean)


def _tiny_policy(cfg, tmp_path, layout=None):
    layout = layout or layout_from_config(cfg)
    rng = np.random.default_rng(1)
    p, e = rng.uniform(-1, 1, (600, 5, 2)), rng.uniform(-1, 1, (600, 3, 2))
    X = features(layout, p, e, rng.integers(-1, 5, 600))
    y = rng.integers(0, 5, 600)
    res = train_policy(X, y, np.where(np.arange(600) % 5 == 0, VALIDATION, TRAIN), _train_cfg(cfg, epochs=2), N_CONTROLLERS)
    path = tmp_path / "policy.npz"
    save_policy(path, res, layout, cfg.train, "gt")
    return path, res, X, p, e


def test_saved_policy_reloads_to_identical_predictions(cfg, tmp_path):
    import torch
    path, res, X, p, e = _tiny_policy(cfg, tmp_path)
    pol = MLPPolicy(path, layout_from_config(cfg))
    with torch.no_grad():
        ref = res.model(torch.as_tensor((X - res.mean) / res.std, dtype=torch.float32)).argmax(1).numpy()
    np.testing.assert_array_equal(pol.logits(X).argmax(-1), ref)
    again = MLPPolicy(path)
    np.testing.assert_array_equal(again.predict(p, e), pol.predict(p, e))


def test_choosing_in_chunks_is_the_whole_tables_argmax(cfg, tmp_path):
    path, res, X, p, e = _tiny_policy(cfg, tmp_path)
    pol = MLPPolicy(path, layout_from_config(cfg))
    np.testing.assert_array_equal(pol.choose(X, chunk=7), pol.logits(X).argmax(-1))
    assert pol.choose(X[:0]).shape == (0,)


def test_policy_for_another_layout_is_refused(cfg, tmp_path):
    path, *_ = _tiny_policy(cfg, tmp_path)
    other = FeatureLayout(("team", "intruders", "previous_controller"), True, 5, 3)
    with pytest.raises(PolicyFileError, match="policy.npz: saved for feature layout"):
        MLPPolicy(path, other)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"nope")
    with pytest.raises(PolicyFileError, match="junk.pt"):
        MLPPolicy(junk)


def test_wilson_interval_known_values():
    # 81/100 at z = 1.96: centre (0.81 + 1.96^2/200) / (1 + 1.96^2/100) = 0.79853,
    # half-width 1.96 sqrt(0.81 * 0.19 / 100 + 1.96^2 / 40000) / 1.038415 = 0.07632
    lo, hi = wilson_interval(81, 100)
    assert lo == pytest.approx(0.7222, abs=1e-4) and hi == pytest.approx(0.8749, abs=1e-4)
    # 0 of n: the upper bound is z^2 / (n + z^2) in closed form
    lo, hi = wilson_interval(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.2775, abs=1e-4)


def test_evaluation_is_deterministic(cfg, tmp_path):
    small = config.replace(cfg, **{"evaluate.n_missions": 1, "evaluate.episodes_per_mission": 2, "evaluate.equivalence_missions": 1,
                                   "evaluate.animation_mission": 0})
    path, *_ = _tiny_policy(small, tmp_path)
    models = {"gt": str(path), "imm": str(path), "imm_smoothed": str(path)}
    a, _ = evaluate(small, models, 0.4, str(tmp_path / "a"), workers=1)
    b, _ = evaluate(small, models, 0.4, str(tmp_path / "b"), workers=2)
    assert a == b
    for name in ("expert", "phi_gt", "phi_imm", "phi_imm_smoothed", "phi_rand"):
        fa = (tmp_path / "a" / name / "mission_0000.mcap").read_bytes()
        assert fa == (tmp_path / "b" / name / "mission_0000.mcap").read_bytes()
    # common random numbers: every policy meets the same first attack instant
    starts = set()
    from lfo.io.episodes import read_mission
    for name in ("expert", "phi_rand"):
        starts.add(int(read_mission(tmp_path / "a" / name / "mission_0000.mcap").record.attack_start[0]))
    assert len(starts) == 1


def test_training_is_deterministic_to_the_byte(cfg, tmp_path):
    a = tmp_path / "a"
    b = tmp_path / "b"
    a.mkdir()
    b.mkdir()
    assert _tiny_policy(cfg, a)[0].read_bytes() == _tiny_policy(cfg, b)[0].read_bytes()


def test_evaluate_arithmetic_for_a_constant_policy(cfg, tmp_path, monkeypatch):
    """A policy that always picks controller c: its imitation accuracy must equal the
    share of c among F's choices in the states it visited, its per-controller recall 1
    for c and 0 elsewhere; thwart rate = thwarted / decided, recomputed from its MCAP."""
    from lfo.evaluation import closed_loop as ev
    from lfo.io.episodes import read_mission
    from lfo.world.policies import FixedPolicy
    small = config.replace(cfg, **{"evaluate.n_missions": 2, "evaluate.episodes_per_mission": 3, "evaluate.equivalence_missions": 2,
                                   "evaluate.animation_mission": 0})
    path, *_ = _tiny_policy(small, tmp_path)
    real = ev.make_policy
    monkeypatch.setattr(ev, "make_policy", lambda name, c, models, rate: FixedPolicy(2, name, N_CONTROLLERS) if name == "phi_gt"
                        else real(name, c, models, rate))
    out, _ = ev.evaluate(small, {"gt": str(path), "imm": str(path), "imm_smoothed": str(path)}, 0.4,
                         str(tmp_path / "runs"), workers=1)
    recs = [read_mission(tmp_path / "runs" / "phi_gt" / f"mission_{m:04d}.mcap").record for m in range(2)]
    f_choice = np.concatenate([r.expert_choice for r in recs])
    assert (np.concatenate([r.controller for r in recs]) == 2).all()
    pol = out["policies"]["phi_gt"]
    assert pol["imitation_accuracy"] == pytest.approx((f_choice == 2).mean(), abs=1e-15)
    per = pol["imitation"]["per_controller"]
    assert per["circle"] == 1.0 and all(v in (0.0, None) for k, v in per.items() if k != "circle")
    outcomes = np.concatenate([r.attack_outcome for r in recs])
    th, br = int((outcomes == 0).sum()), int((outcomes == 1).sum())
    assert (pol["thwarted"], pol["breached"]) == (th, br)
    assert pol["mission_performance"] == th / (th + br)
    assert pol["switch_rate"] == 0.0  # it never switched
    # the paired difference is the difference of the pooled rates
    f = out["policies"]["expert"]
    assert out["vs_expert"]["phi_gt"]["difference"] == pytest.approx(pol["mission_performance"]
                                                                     - f["mission_performance"], abs=1e-15)


def test_train_stage_sets_torch_deterministic_and_one_thread():
    """The train stage's torch set-up is torch's own deterministic mode (checked by torch's
    own query, in a fresh interpreter), on one thread."""
    import subprocess
    import sys
    code = ("import torch; from lfo.pipeline.commands.train import deterministic_torch; "
            "assert not torch.are_deterministic_algorithms_enabled(); deterministic_torch(torch); "
            "print(torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled(), "
            "torch.get_num_threads())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["True", "False", "1"]


def test_the_equivalence_test_runs_f_and_phi_imm_on_further_missions(cfg, tmp_path):
    """F and Phi_IMM on equivalence_missions missions: their rates are those of the runs made
    alone, the difference and verdict follow from its interval, the further missions are not
    recorded, and the five policies' own figures are those of an evaluation without them."""
    from lfo.evaluation import closed_loop as ev
    from lfo.world.mission import EVALUATION, run_missions, summarize
    small = config.replace(cfg, **{"evaluate.n_missions": 1, "evaluate.episodes_per_mission": 2,
                                   "evaluate.animation_mission": 0, "evaluate.equivalence_missions": 3})
    path, *_ = _tiny_policy(small, tmp_path)
    paths = {"gt": str(path), "imm": str(path), "imm_smoothed": str(path)}
    out, _ = ev.evaluate(small, paths, 0.4, str(tmp_path / "runs"), workers=1)
    alone, _ = ev.evaluate(config.replace(small, **{"evaluate.equivalence_missions": 1}), paths, 0.4, None, workers=1)
    assert out["policies"] == alone["policies"] and out["vs_expert"] == alone["vs_expert"]
    assert alone["equivalence"]["phi_imm"]["missions"] == 1
    eq = out["equivalence"]["phi_imm"]
    assert eq["missions"] == 3 and eq["margin"] == 0.03
    models = {v: (p, open(p, "rb").read()) for v, p in paths.items()}
    ecfg = ev.evaluation_config(small)
    for name, key in (("expert", "expert_rate"), ("phi_imm", "policy_rate")):
        pol = ev.make_policy(name, ecfg, models, 0.4)
        s = [summarize(r, ecfg) for r in run_missions(ecfg, [0, 1, 2], pol, EVALUATION)]
        assert eq[key] == sum(x.thwarted for x in s) / sum(x.thwarted + x.breached for x in s), name
    assert eq["difference"] == pytest.approx(eq["policy_rate"] - eq["expert_rate"], abs=1e-15)
    lo, hi = eq["ci95_bootstrap"]
    assert eq["equivalent"] == (-0.03 < lo and hi < 0.03)
    assert sorted(p.name for p in (tmp_path / "runs" / "expert").iterdir()) == ["mission_0000.mcap"]
