"""Phi_RAND and the held-controller baselines (paper section V-B)."""
import numpy as np
import pytest

from lfo.world.controllers import N_CONTROLLERS
from lfo.world.policies import (FixedPolicy, PolicyInput, RandomPolicy, fit_switch_rate, one, redraw_other,
                                switching_intervals)


def _roll(policy, steps, seed=0):
    """One mission's controller sequence under ``policy`` (a batch of one, its own stream)."""
    rng = np.random.default_rng(seed)
    out, previous = np.empty(steps, np.int64), -1
    p, e = np.zeros((5, 2)), np.zeros((3, 2))
    for k in range(steps):
        previous = out[k] = one(policy, k, p, e, previous, rng)
    return out


def test_a_batch_draws_each_mission_from_its_own_stream(cfg):
    """Phi_RAND over a batch of missions gives each mission the sequence it gets alone."""
    policy, steps, seeds = RandomPolicy(3.0, cfg.robot.dt, N_CONTROLLERS), 2000, (0, 1, 7)
    alone = np.stack([_roll(policy, steps, s) for s in seeds])
    rngs = [np.random.default_rng(s) for s in seeds]
    prev, got = np.full(3, -1), np.empty((3, steps), np.int64)
    for k in range(steps):
        prev = got[:, k] = policy(PolicyInput(k, np.zeros((3, 5, 2)), np.zeros((3, 3, 2)), prev, np.arange(3)), rngs)
    np.testing.assert_array_equal(got, alone)


def test_random_policy_switches_visibly_at_the_given_rate(cfg):
    """The MLE of the *visible* sojourns (what fit_switch_rate measures on the expert)
    equals the given rate within sampling error (4 standard errors of the MLE)."""
    rate, dt = 2.0, cfg.robot.dt
    seq = _roll(RandomPolicy(rate, dt, N_CONTROLLERS), 60000)
    iv, _ = switching_intervals(seq, dt)
    se = rate / np.sqrt(len(iv))
    assert len(iv) > 3000
    assert abs(fit_switch_rate(iv) - rate) < 4 * se, (fit_switch_rate(iv), rate, se)


def test_no_random_switch_keeps_the_controller(cfg):
    """At one switch per step every step must change the controller."""
    seq = _roll(RandomPolicy(1.0 / cfg.robot.dt, cfg.robot.dt, N_CONTROLLERS), 5000, seed=3)
    assert (np.diff(seq) != 0).all()
    # ... to each of the other controllers equally often, and every controller equally used
    T = np.zeros((N_CONTROLLERS, N_CONTROLLERS))
    np.add.at(T, (seq[:-1], seq[1:]), 1)
    assert np.trace(T) == 0
    off = T[~np.eye(N_CONTROLLERS, dtype=bool)].reshape(N_CONTROLLERS, N_CONTROLLERS - 1)
    np.testing.assert_allclose(off / off.sum(axis=1, keepdims=True), 0.25, atol=0.05)
    np.testing.assert_allclose(np.bincount(seq, minlength=5) / len(seq), 0.2, atol=0.02)


def test_redraw_other_is_uniform_over_the_others():
    rng = np.random.default_rng(5)
    for current in range(N_CONTROLLERS):
        draws = np.array([redraw_other(current, rng, N_CONTROLLERS) for _ in range(4000)])
        assert not (draws == current).any()
        freq = np.bincount(draws, minlength=N_CONTROLLERS) / len(draws)
        np.testing.assert_allclose(np.delete(freq, current), 0.25, atol=0.03)


def test_random_policy_refuses_rates_it_cannot_realise(cfg):
    with pytest.raises(ValueError, match="positive"):
        RandomPolicy(0.0, cfg.robot.dt, N_CONTROLLERS)
    with pytest.raises(ValueError, match="one switch per step"):
        RandomPolicy(2.0 / cfg.robot.dt, cfg.robot.dt, N_CONTROLLERS)


def test_fixed_policy_holds_its_controller():
    seq = _roll(FixedPolicy(3, "held_wedge", N_CONTROLLERS), 50)
    assert (seq == 3).all()
    with pytest.raises(ValueError, match="controller 7"):
        FixedPolicy(7, "held_7", N_CONTROLLERS)


def test_switching_intervals_drop_the_censored_ends():
    seq = np.repeat([0, 1, 2, 1, 3], [5, 10, 20, 30, 7])
    iv, censored = switching_intervals(seq, 0.5)
    np.testing.assert_allclose(iv, [5.0, 10.0, 15.0])
    assert censored == 12
    with pytest.raises(ValueError, match="no complete switching interval"):
        fit_switch_rate(np.zeros(0))


def test_fitted_rate_recovers_an_exponential_rate():
    """Independent of the estimator's formula: exponential draws at a known rate."""
    rng = np.random.default_rng(2)
    iv = rng.exponential(1 / 0.7, 20000)
    assert fit_switch_rate(iv) == pytest.approx(0.7, rel=0.03)


def test_fit_switch_rate_is_the_exponential_mle():
    """n complete intervals summing to S: lambda = n / S (the log-likelihood's maximum,
    checked against a grid of rates)."""
    from lfo.world.policies import fit_switch_rate
    iv = np.array([1.0, 2.0, 3.0, 0.5])
    grid = np.linspace(0.05, 3.0, 59001)
    loglik = len(iv) * np.log(grid) - grid * iv.sum()
    assert fit_switch_rate(iv) == pytest.approx(4 / 6.5, abs=1e-15)
    assert abs(grid[np.argmax(loglik)] - fit_switch_rate(iv)) < 1e-4


def test_mixed_routes_by_slot_not_by_position():
    """A batch whose missions 0 and 3 have ended: the running rows are slots 1 and 2, at
    positions 0 and 1; each runs its own slot's policy."""
    from lfo.world.policies import FixedPolicy, Mixed, PolicyInput
    a, b = FixedPolicy(0, "a", 5), FixedPolicy(4, "b", 5)
    mixed = Mixed([a, b, a, b])
    inp = PolicyInput(7, np.zeros((2, 5, 2)), np.zeros((2, 3, 2)), np.array([0, 4]), np.array([1, 2]))
    np.testing.assert_array_equal(mixed(inp, [np.random.default_rng(0)] * 2), [4, 0])
