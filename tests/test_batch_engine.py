"""The batched mission engine: a mission's record does not depend on the batch it runs in.

Oracle: each mission run alone (a batch of one, which takes the one-team plain-float
paths), and every batched component against its one-team version on random states,
compared bit for bit (np.array_equal, not a tolerance): a batch that rounded differently
would change the data, so equality is the requirement.
"""
import numpy as np
import pytest

from lfo import config
from lfo.world import intruders as intr
from lfo.world import policies
from lfo.world.controllers import Library
from lfo.world.expert import Expert, expert_policy
from lfo.world.mission import DEMONSTRATION, EVALUATION, _Draws, run_mission, run_missions
from lfo.world.robot import (barrier_constraints, barrier_filter, barrier_filter_batch, drive,
                             projected_nominal_batch, project_to_wheels)


def _same(a, b):
    for field in a._fields:
        x, y = getattr(a, field), getattr(b, field)
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), field


@pytest.fixture(scope="module")
def short(cfg):
    return config.replace(cfg, **{"mission.episodes_per_mission": 1})


def _random_states(rng, B, n=5, spread=1.0):
    pose = np.concatenate([rng.uniform(-1.5, 1.5, (B, n, 1)) * spread, rng.uniform(-0.93, 0.93, (B, n, 1)) * spread,
                           rng.uniform(-np.pi, np.pi, (B, n, 1))], -1)
    u = rng.uniform(-0.3, 0.3, (B, n, 2)) * rng.uniform(0.0, 1.0, (B, 1, 1))
    return pose, u


@pytest.mark.parametrize("name", ["expert", "phi_rand", "held_star"])
def test_a_mission_is_the_same_in_any_batch(short, name, monkeypatch):
    """Missions 0..3 stepped together, in two other batches, and each alone on the one-team
    plain-float paths (``$LFO_ENGINE_KERNEL=numpy``; with the kernels a batch of one runs
    them too): the same records bit for bit (different lengths, so missions leave the batch
    at different steps)."""
    from lfo.world import kernels
    purpose = DEMONSTRATION if name == "expert" else EVALUATION
    make = lambda: policies.build(name, short, rate=0.5)  # noqa: E731
    together = run_missions(short, [0, 1, 2, 3], make(), purpose)
    other = run_missions(short, [3, 1], make(), purpose) + run_missions(short, [0, 2], make(), purpose)
    other = {r.mission: r for r in other}
    assert len({len(r.t) for r in together}) > 1  # the batch shrinks as missions end
    if name == "expert":  # a batch of one on the kernels
        _same(together[0], run_mission(short, 0, make(), purpose))
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    for rec in together:
        _same(rec, run_mission(short, rec.mission, make(), purpose))
        _same(rec, other[rec.mission])


def test_policies_mixed_in_one_batch_run_as_alone(short):
    """Evaluate and the scenario check step several policies' runs as one batch
    (policies.Mixed): each run's record is its record alone, the same mission under two
    policies included."""
    made = {name: policies.build(name, short, rate=0.5) for name in ("phi_rand", "held_star", "expert")}
    runs = [("phi_rand", 0), ("held_star", 0), ("expert", 1), ("phi_rand", 2), ("held_star", 1)]
    mixed = run_missions(short, [m for _, m in runs], policies.Mixed([made[n] for n, _ in runs]), EVALUATION)
    for (name, m), rec in zip(runs, mixed):
        _same(rec, run_mission(short, m, policies.build(name, short, rate=0.5), EVALUATION))


def test_a_learned_policy_is_the_same_in_any_batch(short, tmp_path):
    """Phi's logits go through the MLP row by row, so a batch picks what each mission picks
    alone (a (B, F) @ (F, H) product would round differently)."""
    from lfo.learning.imitator import TRAIN, VALIDATION, MLPPolicy, features, layout_from_config, save_policy, train_policy
    import dataclasses
    layout = layout_from_config(short)
    rng = np.random.default_rng(1)
    p, e = rng.uniform(-1, 1, (600, 5, 2)), rng.uniform(-1, 1, (600, 3, 2))
    X = features(layout, p, e, rng.integers(-1, 5, 600))
    res = train_policy(X, rng.integers(0, 5, 600), np.where(np.arange(600) % 5 == 0, VALIDATION, TRAIN),
                       dataclasses.replace(short.train, epochs=2), 5)
    save_policy(tmp_path / "policy.npz", res, layout, short.train, "gt")
    make = lambda: MLPPolicy(tmp_path / "policy.npz", layout)  # noqa: E731
    together = run_missions(short, [0, 1, 2], make(), EVALUATION)
    for rec in together:
        _same(rec, run_mission(short, rec.mission, make(), EVALUATION))
    X = features(layout, p[:50], e[:50], rng.integers(-1, 5, 50))
    rows = make().logits(X[:, None, :])[:, 0, :]
    for i in range(50):
        assert np.array_equal(make().logits(X[i]), rows[i])


def test_the_barrier_of_a_batch_is_each_teams_own(cfg):
    """barrier_filter_batch vs barrier_filter team by team: safe and unsafe teams (the QP),
    tight and spread out, bit for bit; the rows of the batched barrier_constraints too."""
    rng = np.random.default_rng(2)
    b, r, a = cfg.barrier, cfg.robot, cfg.arena
    solved = safe = 0
    for spread in (1.0, 0.3):
        pose, u = _random_states(rng, 300, spread=spread)
        got = barrier_filter_batch(u, pose, b, a, r)
        rows = barrier_constraints(pose, b, a, r)
        for t in range(len(pose)):
            one = barrier_filter(u[t], pose[t], b, a, r)
            assert np.array_equal(got.u[t], one.u)
            assert got.intervened[t] == one.intervened and got.infeasible[t] == (one.status != 0)
            qp = barrier_constraints(pose[t], b, a, r)
            assert np.array_equal(rows.A[t], qp.A) and np.array_equal(rows.b[t], qp.b)
            solved += one.intervened
            safe += not one.intervened
    assert solved > 50 and safe > 50  # both branches exercised
    U, ok = projected_nominal_batch(u, pose, b, a, r)
    np.testing.assert_allclose(U, project_to_wheels(u, pose[..., 2], r), rtol=0, atol=1e-15)
    assert np.array_equal(ok, ~barrier_filter_batch(u, pose, b, a, r).intervened)


def test_the_robots_of_a_batch_move_as_each_team_alone(cfg):
    rng = np.random.default_rng(3)
    pose, u = _random_states(rng, 200)
    batch = drive(pose, u, cfg.robot)
    for t in range(len(pose)):
        assert np.array_equal(batch[t], drive(pose[t], u[t], cfg.robot))
    assert np.array_equal(drive(pose[:1], u[:1], cfg.robot), batch[:1])


def random_intruders(rng: np.random.Generator, B: int = 7):
    """(IntruderState, team centres [B, 5, 2], a waypoint-stream seed per mission) of B
    missions in random modes, with an intruder arriving at its waypoint (mission 0), one
    breaching (1) and one caught (2)."""
    st = intr.IntruderState(rng.uniform(-1.4, 1.4, (B, 3, 2)), rng.integers(0, 3, (B, 3)).astype(np.int8),
                            rng.uniform(-1.4, 1.4, (B, 3, 2)))
    st.pos[0, 0] = st.target[0, 0] + 0.001  # arrives
    st.pos[1, 1], st.mode[1, 1] = (0.1, 0.05), intr.ATTACK  # breaches
    centres = rng.uniform(-1, 1, (B, 5, 2))
    centres[2, 0], st.mode[2, 0] = st.pos[2, 0] * 0.97, intr.ATTACK  # caught
    return st, centres, rng.integers(1 << 30, size=B)


def test_the_intruders_of_a_batch_move_as_each_missions_alone(cfg):
    """step_intruders_batch vs step_intruders mission by mission, with every mode, arrivals,
    captures and breaches, and the waypoint draws from each mission's own stream."""
    rng = np.random.default_rng(4)
    outcomes = set()
    for _ in range(150):
        B = 7
        st, centres, seeds = random_intruders(rng, B)
        got, events = intr.step_intruders_batch(st, centres, cfg, [np.random.default_rng(s) for s in seeds])
        for b in range(B):
            one, ev = intr.step_intruders(intr.IntruderState(st.pos[b], st.mode[b], st.target[b]), centres[b], cfg,
                                          np.random.default_rng(seeds[b]))
            assert np.array_equal(one.pos, got.pos[b]) and np.array_equal(one.mode, got.mode[b])
            assert np.array_equal(one.target, got.target[b])
            assert ev == [(m, o) for bb, m, o in events if bb == b]
            outcomes |= {o for _, o in ev}
    assert outcomes == {intr.THWARTED, intr.BREACHED}


def test_the_controllers_and_the_expert_of_a_batch_are_each_states_own(cfg):
    """Every controller's sat(f_j) and F over a batch equal the one-state calls bit for bit
    (cyclic pursuit's centroid term is one (1, N) @ (N, 1) product per team for this)."""
    lib = Library.from_config(cfg)
    rng = np.random.default_rng(5)
    p, e = rng.uniform(-1, 1, (64, 5, 2)), rng.uniform(-1.5, 1.5, (64, 3, 2))
    for j in range(len(lib)):
        batch = lib.saturated(j, p, e)
        for t in range(len(p)):
            assert np.array_equal(batch[t], lib.saturated(j, p[t], e[t])), lib.names[j]
    choice = expert_policy(p, e, cfg)
    assert len(set(choice.tolist())) >= 3
    assert [int(expert_policy(p[t], e[t], cfg)) for t in range(len(p))] == choice.tolist()
    assert Expert(cfg)(policies.PolicyInput(0, p, e, np.full(64, -1), np.arange(64)), []).tolist() == choice.tolist()


def test_noise_drawn_ahead_is_the_step_by_step_noise():
    """One draw of K x shape from a Generator equals K draws of shape (what _Draws relies on)."""
    seq = [np.random.default_rng(s) for s in (1, 2)]
    draws = _Draws([{"z": g} for g in [np.random.default_rng(1), np.random.default_rng(2)]],
                   {"z": ("normal", (5, 2), 0.01)})
    for k in range(3 * _Draws.BLOCK + 5):
        step = np.stack([g.normal(0.0, 0.01, (5, 2)) for g in seq])
        assert np.array_equal(draws.at("z", k, np.arange(2), True), step)
    # a mission that has left is drawn no more: the others' draws are still theirs
    seq = [np.random.default_rng(s) for s in (1, 2, 3)]
    streams = [{"z": np.random.default_rng(s)} for s in (1, 2, 3)]
    draws = _Draws(streams, {"z": ("normal", (5, 2), 0.01)})
    rows = np.arange(3)
    for k in range(3 * _Draws.BLOCK + 5):
        if k == _Draws.BLOCK // 2:
            rows = np.array([0, 2])
        step = [seq[b].normal(0.0, 0.01, (5, 2)) if b in rows else None for b in range(3)]
        assert np.array_equal(draws.at("z", k, rows, False), np.stack([step[b] for b in rows.tolist()]))
    state = streams[1]["z"].bit_generator.state  # mission 1: its first block only
    ref = np.random.default_rng(2)
    ref.normal(0.0, 0.01, (_Draws.BLOCK, 5, 2))
    assert state == ref.bit_generator.state


def test_the_kernel_switch_is_read_once_per_run(monkeypatch):
    """kernels.pinned: enabled() keeps the answer of the block's start (the engine's run)."""
    from lfo.world import kernels
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    with kernels.pinned():
        monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
        assert kernels.enabled()
        with kernels.pinned():
            assert kernels.enabled()
    assert not kernels.enabled()


def test_a_point_of_S_in_plain_floats_is_numpys(cfg):
    """intruders._in_S_point (sample_S's acceptance) vs in_S on points around S's edges."""
    rng = np.random.default_rng(8)
    q = rng.uniform(-1.7, 1.7, (20000, 2))
    r_S, a, m = cfg.regions.r_S, cfg.arena, cfg.regions.s_margin
    ang = rng.uniform(-np.pi, np.pi, 2000)
    q[:2000] = np.stack([np.cos(ang), np.sin(ang)], -1) * r_S  # on the circle r_S
    q[2000:2100, 0] = a.x_max - m  # on a margin
    got = np.array([intr._in_S_point(x, y, cfg) for x, y in q.tolist()])
    assert np.array_equal(got, intr.in_S(q, cfg)) and 0 < got.sum() < len(q)


@pytest.mark.parametrize("n,workers", [(0, 2), (1, 4), (5, 8), (12, 2), (50, 2), (60, 2), (61, 3), (200, 1)])
def test_batches_partition_the_runs_in_order(n, workers, monkeypatch):
    """Contiguous, in order, none above the cap, at least one per worker while there are
    runs enough, and a number of batches that is a multiple of the workers when the cap
    allows; on a Dask cluster (size unknown) the cap is smaller."""
    from lfo.parallel import DASK_BATCH, MAX_BATCH, SCHEDULER_ENV, batches
    monkeypatch.delenv(SCHEDULER_ENV, raising=False)
    items = list(range(n))
    got = batches(items, workers)
    assert [x for b in got for x in b] == items and all(b for b in got)
    assert all(len(b) <= MAX_BATCH for b in got)
    k = len(got)
    assert k >= min(n, workers)  # every worker busy while there are runs enough
    if n >= workers:  # whole rounds of the workers, and no round more than the cap needs
        assert k % workers == 0 or k == n
        assert k == n or (k - workers) * MAX_BATCH < n
    assert max(map(len, got), default=0) - min(map(len, got), default=0) <= 1
    monkeypatch.setenv(SCHEDULER_ENV, "tcp://127.0.0.1:1")
    assert all(len(b) <= DASK_BATCH for b in batches(items, workers))


def test_the_compiled_kernels_equal_the_numpy_path(cfg, monkeypatch):
    """lfo.world.kernels (numba) and the numpy batched path give the same bits: the wheel
    projection and row check, and the unicycle step, on tight and spread-out teams."""
    from lfo.world import kernels
    rng = np.random.default_rng(6)
    b, r, a = cfg.barrier, cfg.robot, cfg.arena
    for spread in (1.0, 0.5, 0.25):
        pose, u = _random_states(rng, 400, spread=spread)
        monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
        fast = projected_nominal_batch(u, pose, b, a, r), drive(pose, u, r)
        monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
        slow = projected_nominal_batch(u, pose, b, a, r), drive(pose, u, r)
        assert np.array_equal(fast[0][0], slow[0][0]) and np.array_equal(fast[0][1], slow[0][1])
        assert np.array_equal(fast[1], slow[1])
        assert 0 < fast[0][1].sum() < len(pose)  # both outcomes of the row check
    monkeypatch.setenv(kernels.KERNEL_ENV, "fast")
    with pytest.raises(ValueError, match="LFO_ENGINE_KERNEL"):
        kernels.enabled()


def test_a_model_backend_started_again_runs_its_new_batch(short):
    """A ModelBackend reused for a larger batch: its buffers are the new batch's (the records
    those of a fresh backend)."""
    from lfo.world.mission import ModelBackend, World, mission_streams, run_batch
    world = World(short)

    def go(backend, ms):
        streams = [mission_streams(short, DEMONSTRATION, m) for m in ms]
        if backend is None:
            backend = ModelBackend(world, [rs["process"] for rs in streams])
        return run_batch(short, streams, Expert(short), backend, own_view=True, max_steps=60, episodes=1)

    streams = [mission_streams(short, DEMONSTRATION, m) for m in (0, 1)]
    reused = ModelBackend(world, [rs["process"] for rs in streams])
    run_batch(short, streams, Expert(short), reused, own_view=True, max_steps=60, episodes=1)
    streams = [mission_streams(short, DEMONSTRATION, m) for m in (2, 3, 4, 5)]
    reused._noise = ModelBackend(world, [rs["process"] for rs in streams])._noise  # the new batch's noise
    again = run_batch(short, streams, Expert(short), reused, own_view=True, max_steps=60, episodes=1)
    for a, b in zip(again, go(None, (2, 3, 4, 5))):
        _same(a, b)
