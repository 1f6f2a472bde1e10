import numpy as np

from lfo.world import intruders as intr
from lfo.world.expert import Expert
from lfo.world.mission import run_mission


def _one(pos, mode, target=(1.2, 0.0)):
    return intr.IntruderState(np.array([pos], float), np.array([mode], np.int8), np.array([target], float))


def test_capture_thwarts_and_retreats(cfg):
    rng = np.random.default_rng(0)
    s = _one([0.5, 0.0], intr.ATTACK)
    defenders = np.array([[0.5 - 0.5 * cfg.intruders.capture_radius, 0.0]] + [[-1.0, -0.8]] * 4)
    s2, events = intr.step_intruders(s, defenders, cfg, rng)
    assert events == [(0, intr.THWARTED)]
    assert s2.mode[0] == intr.RETREAT and intr.in_S(s2.target[0], cfg)
    np.testing.assert_array_equal(s.mode, [intr.ATTACK])  # input untouched


def test_reaching_B_is_a_breach(cfg):
    rng = np.random.default_rng(0)
    s = _one([cfg.regions.r_B + 0.001, 0.0], intr.ATTACK)
    far = np.full((5, 2), -1.2)
    s2, events = intr.step_intruders(s, far, cfg, rng)
    assert events == [(0, intr.BREACHED)] and s2.mode[0] == intr.RETREAT


def test_attack_walks_to_B_then_loiter_resumes(cfg):
    rng = np.random.default_rng(3)
    s = _one([0.8, 0.0], intr.ATTACK)
    far = np.full((5, 2), -1.2)
    outcome = None
    for k in range(2000):
        s, ev = intr.step_intruders(s, far, cfg, rng)
        if ev:
            outcome = ev[0][1]
            break
    assert outcome == intr.BREACHED
    expected = (0.8 - cfg.regions.r_B) / (cfg.intruders.speed_attack * cfg.robot.dt)
    assert abs(k + 1 - expected) <= 1
    for _ in range(4000):
        s, _ = intr.step_intruders(s, far, cfg, rng)
        if s.mode[0] == intr.LOITER:
            break
    assert s.mode[0] == intr.LOITER and intr.in_S(s.pos[0], cfg)


def test_mission_attack_log_is_consistent(tiny_cfg):
    rec = run_mission(tiny_cfg, 0, Expert(tiny_cfg))
    assert rec.episode.max() == tiny_cfg.mission.episodes_per_mission - 1
    assert len(rec.attack_start) >= tiny_cfg.mission.episodes_per_mission
    for s, i, e, o in zip(rec.attack_start, rec.attack_intruder, rec.attack_end, rec.attack_outcome):
        assert rec.intruder_mode[s, i] == intr.ATTACK
        if o == intr.CENSORED:
            assert e == -1 and rec.intruder_mode[-1, i] == intr.ATTACK
        else:
            assert e > s and (e == len(rec.t) or rec.intruder_mode[e, i] == intr.RETREAT)
    # episodes start at attack initiations
    starts = np.flatnonzero(np.diff(rec.episode)) + 1
    assert set(starts) <= set(rec.attack_start)


def test_attack_initiation_draws_a_uniform_number_of_uniform_loiterers():
    """Brute force: with intruders 0, 2, 3 loitering and 1 attacking, every count 1..3
    and, for a count, every subset of the loiterers is equally likely; the attacking
    intruder is never drawn and the input state is untouched."""
    from collections import Counter
    from itertools import combinations
    mode = np.array([intr.LOITER, intr.ATTACK, intr.LOITER, intr.LOITER], np.int8)
    state = intr.IntruderState(np.zeros((4, 2)), mode, np.zeros((4, 2)))
    rng, n = np.random.default_rng(0), 12000
    seen = Counter()
    for _ in range(n):
        new, which = intr.initiate_attack(state, rng)
        assert list(which) == sorted(which) and set(np.flatnonzero(new.mode == intr.ATTACK)) == set(which) | {1}
        seen[tuple(int(w) for w in which)] += 1
    np.testing.assert_array_equal(state.mode, mode)
    for count in (1, 2, 3):
        subsets = list(combinations((0, 2, 3), count))
        expected = n / 3 / len(subsets)  # count uniform, then the subset uniform
        for s in subsets:  # 5 sigma of a binomial count
            assert abs(seen[s] - expected) < 5 * np.sqrt(expected), (s, seen[s], expected)
    assert sum(seen.values()) == n and set(seen) <= {s for c in (1, 2, 3) for s in combinations((0, 2, 3), c)}


def test_attack_initiation_refuses_a_team_with_nobody_loitering():
    import pytest
    state = intr.IntruderState(np.zeros((2, 2)), np.array([intr.ATTACK, intr.RETREAT], np.int8), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="loitering"):
        intr.initiate_attack(state, np.random.default_rng(0))


def test_initiation_instants_are_a_poisson_process(cfg):
    """Gaps between instants (from 0 s) are exponential with mean 1/attack_rate, up to the step rounding."""
    for after_s in (0.0, 37.3):  # the gap is drawn from the instant given, not from 0
        rng = np.random.default_rng(1)
        steps = np.array([intr.next_initiation(rng, after_s, cfg) for _ in range(20000)])
        assert steps.min() * cfg.robot.dt >= after_s
        mean_s = steps.mean() * cfg.robot.dt - after_s
        expected = 1.0 / cfg.intruders.attack_rate + cfg.robot.dt / 2  # ceil adds half a step on average
        assert abs(mean_s - expected) < 4 * (1.0 / cfg.intruders.attack_rate) / np.sqrt(len(steps))
