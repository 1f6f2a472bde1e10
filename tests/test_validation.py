"""The paper's fig. 4 experiment: every setting of a sweep sees the same sequences."""
import numpy as np

from lfo.inference.validation import switching_sequences


def test_a_noise_sweep_sees_the_same_trajectories_with_the_noise_scaled(cfg):
    a = switching_sequences(cfg, n=2, duration_s=3.0, min_sojourn_s=0.5, rate=0.5, sigma_z=0.01)
    b = switching_sequences(cfg, n=2, duration_s=3.0, min_sojourn_s=0.5, rate=0.5, sigma_z=0.04)
    np.testing.assert_array_equal(a.controller, b.controller)
    np.testing.assert_array_equal(a.e_hat, b.e_hat)
    # z = p + sigma * w with the same w: the 0.04 noise is 4 times the 0.01 noise, draw for draw
    p = (4 * a.z - b.z) / 3
    np.testing.assert_allclose(b.z - p, 4 * (a.z - p), atol=1e-12)
    assert not np.array_equal(a.controller[0], a.controller[1])  # two different sequences


def test_a_sojourn_sweep_reuses_the_draws(cfg):
    """The minimum sojourn changes the switching instants, not the start or the draws:
    the first controller and the initial observation are the same in every setting."""
    a = switching_sequences(cfg, n=2, duration_s=2.0, min_sojourn_s=0.5, rate=0.5)
    b = switching_sequences(cfg, n=2, duration_s=2.0, min_sojourn_s=1.5, rate=0.5)
    np.testing.assert_array_equal(a.controller[:, 0], b.controller[:, 0])
    np.testing.assert_array_equal(a.z[:, 0], b.z[:, 0])
    np.testing.assert_array_equal(a.e_hat[:, 0], b.e_hat[:, 0])


def test_equal_settings_of_a_sweep_give_equal_scores(cfg):
    """Settings that coincide must score the same: the sweeps draw no new sequences per
    setting (the first version did, so its curves carried sampling noise between points)."""
    from lfo import config
    from lfo.inference.validation import validate
    small = config.replace(cfg, **{"validation.n_sequences": 2, "validation.duration_s": 3.0,
                                   "validation.min_sojourn_s": 0.5, "validation.sweep_min_sojourn_s": [0.5, 0.5],
                                   "validation.sweep_sigma_z": [cfg.noise.sigma_z, cfg.noise.sigma_z]})
    res = validate(small, workers=1)
    tl = {k: v for k, v in res["timeline"].items() if k != "min_sojourn_s" and not k.startswith("per_controller")}
    for row in res["sweep_min_sojourn"] + res["sweep_sigma_z"]:
        assert {k: row[k] for k in tl} == tl
    # the timeline setting is scored with both motion models, on the same sequences: each
    # score is what that model's IMM gives on the sequences (computed here independently)
    both = res["timeline_motion_models"]
    assert set(both) == {"nominal", "safety_filtered"}
    from lfo.inference import imm
    from lfo.inference.labelling import build_model
    seq = switching_sequences(small, 2, 3.0, 0.5, small.validation.switch_rate)
    for mm, scores in both.items():
        lab = imm.label_sequence(seq.z, seq.e_hat, build_model(config.replace(small, **{"imm.motion_model": mm})))
        assert scores["online"] == (lab.online == seq.controller).mean()
        assert scores["smoothed"] == (lab.smoothed == seq.controller).mean()
    assert res["timeline"]["online"] == both[cfg.imm.motion_model]["online"]
    assert both["nominal"]["online"] != both["safety_filtered"]["online"]
