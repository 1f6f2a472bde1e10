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


# ------------------------------------------------- the capture rule and the waypoint draws
import pytest  # noqa: E402

#: the three implementations of the intruders' step: one mission in plain floats, a batch in
#: numpy, a batch by the engine's compiled kernel (lfo.world.kernels.intruder_moves)
PATHS = ["one", "numpy", "kernel"]


def _step(path, state, centres, cfg, rng, monkeypatch):
    """One step of ``state`` (one mission) by ``path``: (new state, events as (intruder, outcome))."""
    if path == "one":
        return intr.step_intruders(state, centres, cfg, rng)
    monkeypatch.setenv("LFO_ENGINE_KERNEL", "numpy" if path == "numpy" else "numba")
    two = intr.IntruderState(*(np.stack([a, a]) for a in state))  # a batch of two missions
    new, events = intr.step_intruders_batch(two, np.stack([centres, centres]), cfg, [rng, np.random.default_rng(99)])
    return intr.IntruderState(*(a[0] for a in new)), [(m, o) for b, m, o in events if b == 0]


@pytest.mark.parametrize("path", PATHS)
def test_a_defender_at_exactly_the_capture_radius_captures(cfg, monkeypatch, path):
    """docs/design.md: "within capture_radius" is the closed disc, d^2 <= eps_d^2 after the
    intruder's step.  The defender is put at exactly eps_d (dx = 0, dy = eps_d: its squared
    distance is eps_d^2 to the bit), then a hair beyond, then a hair inside."""
    eps = cfg.intruders.capture_radius
    x_new, y_new, _ = intr._toward(0.8, 0.0, 0.0, 0.0, cfg.intruders.speed_attack * cfg.robot.dt)
    assert y_new == 0.0
    far = [[-1.2, -0.8]] * 4
    for dy, want in ((eps, [(0, intr.THWARTED)]), (np.nextafter(eps, 1.0), []), (np.nextafter(eps, 0.0),
                                                                                  [(0, intr.THWARTED)])):
        assert (dy == eps) == ((0.0 - 0.0) ** 2 + dy ** 2 == eps ** 2)
        s2, events = _step(path, _one([0.8, 0.0], intr.ATTACK), np.array([[x_new, dy]] + far), cfg,
                           np.random.default_rng(0), monkeypatch)
        assert events == want, (dy, events)
        assert s2.mode[0] == (intr.RETREAT if want else intr.ATTACK)


def _spec_S(q, cfg):
    """S as docs/design.md states it, written here apart from lfo.world.intruders.in_S: the
    arena less s_margin from the walls, farther than r_S from c_B."""
    a, m = cfg.arena, cfg.regions.s_margin
    box = (q[:, 0] >= a.x_min + m) & (q[:, 0] <= a.x_max - m) & (q[:, 1] >= a.y_min + m) & (q[:, 1] <= a.y_max - m)
    return box & (q[:, 0] ** 2 + q[:, 1] ** 2 > cfg.regions.r_S ** 2)


def _S_cells(cfg, bins=(8, 5), grid=801):
    """Brute-force reference: the probability of each cell of a bins grid over the arena
    under the uniform distribution on S, from a fine grid of points of the spec's S."""
    a = cfg.arena
    xs, ys = np.linspace(a.x_min, a.x_max, grid), np.linspace(a.y_min, a.y_max, grid // 2)
    q = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    q = q[_spec_S(q, cfg)]
    ref, xe, ye = np.histogram2d(q[:, 0], q[:, 1], bins=bins, range=[[a.x_min, a.x_max], [a.y_min, a.y_max]])
    return ref / ref.sum(), xe, ye


@pytest.mark.parametrize("path", PATHS)
def test_retreat_points_are_uniform_in_S(cfg, monkeypatch, path):
    """The retreat waypoint after a capture (and after a breach) is a uniform point of S,
    not one near the intruder: 600 draws (fixed seed) against the brute-force cell
    probabilities of S (chi-square over 40 cells, and no excess within loiter_step)."""
    rng = np.random.default_rng(2024)
    eps, step = cfg.intruders.capture_radius, cfg.intruders.speed_attack * cfg.robot.dt
    start = np.array([1.1, 0.3])  # in the band, far from most of S
    x_new, y_new, _ = intr._toward(*start, 0.0, 0.0, step)
    catch = np.array([[x_new + 0.3 * eps, y_new]] + [[-1.2, -0.8]] * 4)
    targets, n = [], 600
    for k in range(n):
        breach = k % 4 == 3  # some breaches: the same rule
        s = _one([0.1, 0.0] if breach else start, intr.ATTACK)
        s2, events = _step(path, s, np.full((5, 2), -1.2) if breach else catch, cfg, rng, monkeypatch)
        assert events == [(0, intr.BREACHED if breach else intr.THWARTED)] and s2.mode[0] == intr.RETREAT
        targets.append(s2.target[0])
    targets = np.array(targets)
    assert _spec_S(targets, cfg).all() and intr.in_S(targets, cfg).all()
    p, xe, ye = _S_cells(cfg)
    counts = np.histogram2d(targets[:, 0], targets[:, 1], bins=(xe, ye))[0]
    used = p > 0
    assert counts[~used].sum() == 0
    chi2 = ((counts[used] - n * p[used]) ** 2 / (n * p[used])).sum()
    dof = used.sum() - 1
    assert chi2 < dof + 5 * np.sqrt(2 * dof), (chi2, dof)  # ~ 5 sigma of chi2(dof)
    near = np.hypot(*(targets - start).T) <= cfg.intruders.loiter_step
    q = np.stack(np.meshgrid(np.linspace(-1.6, 1.6, 801), np.linspace(-1, 1, 401), indexing="ij"), -1).reshape(-1, 2)
    q = q[_spec_S(q, cfg)]
    p_near = (np.hypot(*(q - start).T) <= cfg.intruders.loiter_step).mean()
    assert abs(near.mean() - p_near) < 5 * np.sqrt(p_near * (1 - p_near) / n) + 0.01, (near.mean(), p_near)


@pytest.mark.parametrize("path", PATHS)
def test_loiter_waypoints_are_drawn_near_the_intruder(cfg, monkeypatch, path):
    """A loiterer (or a retreater) that reaches its waypoint gets a new one in S within
    loiter_step of where it is (and a retreater switches to LOITER)."""
    rng = np.random.default_rng(5)
    for mode in (intr.LOITER, intr.RETREAT):
        for k in range(30):
            pos = intr.sample_S(rng, cfg)
            tgt = pos + [0.001, 0.0]  # reached in this step
            s2, events = _step(path, _one(pos, mode, tgt), np.full((5, 2), -1.2), cfg, rng, monkeypatch)
            assert events == [] and s2.mode[0] == intr.LOITER
            np.testing.assert_array_equal(s2.pos[0], tgt)
            assert np.hypot(*(s2.target[0] - tgt)) <= cfg.intruders.loiter_step and _spec_S(s2.target[:1], cfg)[0]


@pytest.mark.parametrize("path", PATHS)
def test_an_attacker_landing_exactly_on_r_B_has_breached(cfg, monkeypatch, path):
    """Reaching r_B is a breach: the closed disc, |q| <= r_B after the step (a start is
    searched, ulp by ulp, whose step lands on r_B to the bit; one landing a hair outside
    has not breached)."""
    rB, step = cfg.regions.r_B, cfg.intruders.speed_attack * cfg.robot.dt
    x0 = rB + step
    for _ in range(200):
        x1 = intr._toward(x0, 0.0, 0.0, 0.0, step)[0]
        if x1 == rB:
            break
        x0 = np.nextafter(x0, np.inf if x1 < rB else 0.0)
    assert intr._toward(x0, 0.0, 0.0, 0.0, step)[0] == rB
    far = np.full((5, 2), -1.2)
    _, events = _step(path, _one([x0, 0.0], intr.ATTACK), far, cfg, np.random.default_rng(0), monkeypatch)
    assert events == [(0, intr.BREACHED)]
    outside = x0
    while intr._toward(outside, 0.0, 0.0, 0.0, step)[0] <= rB:
        outside = np.nextafter(outside, np.inf)
    s2, events = _step(path, _one([outside, 0.0], intr.ATTACK), far, cfg, np.random.default_rng(0), monkeypatch)
    assert events == [] and s2.mode[0] == intr.ATTACK
