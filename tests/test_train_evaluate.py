"""Phi_GT / Phi_IMM training, the saved policy, Phi_RAND and the evaluation metrics."""
import dataclasses

import numpy as np
import pytest

from lfo import config
from lfo.evaluate import evaluate
from lfo.imitator import (FeatureLayout, MLPPolicy, PolicyFileError, features, layout_from_config,
                          save_policy, split_by_episode, train_policy)
from lfo.metrics import wilson_interval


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
    val = split_by_episode(keys, 0.2, 1)
    res = train_policy(X, y, val, _train_cfg(cfg, epochs=60, patience=8, hidden=(32, 32), learning_rate=0.003))
    with np.errstate(all="ignore"):
        import torch
        pred = res.model(torch.as_tensor((X[val] - res.mean) / res.std, dtype=torch.float32)).argmax(1).numpy()
    assert (pred == y[val]).mean() > 0.99


def test_split_is_by_episode():
    keys = np.repeat(np.arange(50), 37)
    val = split_by_episode(keys, 0.2, 3)
    assert set(keys[val]).isdisjoint(set(keys[~val]))
    assert len(set(keys[val])) == 10
    np.testing.assert_array_equal(val, split_by_episode(keys, 0.2, 3))
    assert not np.array_equal(val, split_by_episode(keys, 0.2, 4))


def _tiny_policy(cfg, tmp_path, layout=None):
    layout = layout or layout_from_config(cfg)
    rng = np.random.default_rng(1)
    p, e = rng.uniform(-1, 1, (600, 5, 2)), rng.uniform(-1, 1, (600, 3, 2))
    X = features(layout, p, e, rng.integers(-1, 5, 600))
    y = rng.integers(0, 5, 600)
    res = train_policy(X, y, np.arange(600) % 5 == 0, _train_cfg(cfg, epochs=2))
    path = tmp_path / "policy.pt"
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


def test_policy_for_another_layout_is_refused(cfg, tmp_path):
    path, *_ = _tiny_policy(cfg, tmp_path)
    other = FeatureLayout(("team", "intruders", "previous_controller"), True, 5, 3)
    with pytest.raises(PolicyFileError, match="policy.pt: saved for feature layout"):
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
    small = config.replace(cfg, **{"evaluate.n_missions": 1, "evaluate.episodes_per_mission": 2,
                                   "evaluate.animation_mission": 0})
    path, *_ = _tiny_policy(small, tmp_path)
    models = {"gt": str(path), "imm": str(path)}
    a, _ = evaluate(small, models, 0.4, str(tmp_path / "a"), workers=1)
    b, _ = evaluate(small, models, 0.4, str(tmp_path / "b"), workers=2)
    assert a == b
    for name in ("expert", "phi_gt", "phi_imm", "phi_rand"):
        fa = (tmp_path / "a" / name / "mission_0000.mcap").read_bytes()
        assert fa == (tmp_path / "b" / name / "mission_0000.mcap").read_bytes()
    assert a["policies"]["expert"]["imitation_accuracy"] == 1.0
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
