from functools import partial

import numpy as np
import pytest

from lfo.world.expert import Expert
from lfo.world.mission import DEMONSTRATION, EVALUATION, run_mission
from lfo.parallel import imap_ordered


def _equal(a, b):
    for name, x, y in zip(a._fields, a, b):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            assert x == y, name


def _run(m, cfg):
    return run_mission(cfg, m, Expert(cfg))


def test_same_seed_same_arrays(tiny_cfg):
    _equal(run_mission(tiny_cfg, 1, Expert(tiny_cfg)), run_mission(tiny_cfg, 1, Expert(tiny_cfg)))


def test_mission_order_and_workers_do_not_matter(tiny_cfg):
    fn = partial(_run, cfg=tiny_cfg)
    forward = list(imap_ordered(fn, [0, 1, 2], workers=1))
    reverse = list(imap_ordered(fn, [2, 1, 0], workers=2))[::-1]
    alone = fn(2)
    for a, b in zip(forward, reverse):
        _equal(a, b)
    _equal(forward[2], alone)
    assert not np.array_equal(forward[0].pose[:10], forward[1].pose[:10])


def test_purposes_use_distinct_streams(tiny_cfg):
    a = run_mission(tiny_cfg, 0, Expert(tiny_cfg))
    b = run_mission(tiny_cfg, 0, Expert(tiny_cfg), purpose=EVALUATION)
    assert not np.array_equal(a.pose[0], b.pose[0])


def test_records_hold_noisy_observations(tiny_cfg):
    rec = run_mission(tiny_cfg, 0, Expert(tiny_cfg))
    from lfo.world.robot import projected_points
    p = projected_points(rec.pose, tiny_cfg.robot.projection_distance)
    np.testing.assert_allclose((rec.z - p).std(), tiny_cfg.noise.sigma_z, rtol=0.1)
    np.testing.assert_allclose((rec.e_hat - rec.intruder_pos).std(), tiny_cfg.noise.sigma_e, rtol=0.1)
    np.testing.assert_array_equal(rec.controller, rec.expert_choice)  # the expert drove


def _record(pose, cfg):
    """A MissionRecord around given poses [time, robot, 3] (everything else inert)."""
    from lfo.world.mission import MissionRecord
    T, n, _ = pose.shape
    m = cfg.intruders.n_intruders
    z = np.zeros((T, n, 2))
    e = np.full((T, m, 2), 0.9)
    return MissionRecord(0, (0, 0, 0), np.arange(T) * cfg.robot.dt, np.zeros(T, np.int32), pose,
                         np.full(T, 2, np.int8), np.full(T, 2, np.int8), e, np.zeros((T, m), np.int8), z, e, e,
                         np.zeros(T, bool), np.zeros(T, bool), np.zeros(0, np.int64), np.zeros(0, np.int64),
                         np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros(0, np.int64))


def test_summary_counts_collisions_exits_and_the_closest_pair(cfg):
    """Constructed poses: robots 0 and 1 approach through one diameter; robot 4 drives
    its body over the right wall.  Brute force over every step and pair is the reference."""
    from lfo.world.mission import summarize
    T, d = 40, cfg.robot.diameter
    pose = np.zeros((T, 5, 3))
    pose[:, :, 0] = np.array([-0.9, -0.3, 0.3, 0.9, 1.2])
    pose[:, :, 1] = np.array([0.0, 0.0, 0.5, -0.5, 0.0])
    gap = np.linspace(0.3, 0.05, T)  # centres of 0 and 1: from 0.3 m to 0.05 m apart
    pose[:, 1, 0] = pose[:, 0, 0] + gap
    pose[:, 4, 0] = np.linspace(1.2, cfg.arena.x_max, T)  # body crosses the wall
    s = summarize(_record(pose, cfg), cfg)
    sep = np.array([[np.hypot(*(pose[k, i, :2] - pose[k, j, :2])) for i in range(5) for j in range(i + 1, 5)]
                    for k in range(T)])
    assert s.collisions == int((sep < d).any(axis=1).sum()) == int((gap < d).sum()) > 0
    outside = pose[:, 4, 0] + d / 2 > cfg.arena.x_max
    assert s.arena_exits == int(outside.sum()) > 0
    assert s.min_separation == pytest.approx(sep.min()) == pytest.approx(0.05)
    assert s.steps == T and list(s.controller_steps) == [0, 0, T, 0, 0]


def test_a_near_miss_is_not_a_collision(cfg):
    from lfo.world.mission import summarize
    T, d = 10, cfg.robot.diameter
    pose = np.zeros((T, 5, 3))
    pose[:, :, 0] = np.array([0.0, d + 1e-6, 0.6, -0.6, 0.0])
    pose[:, :, 1] = np.array([0.0, 0.0, 0.0, 0.0, 0.7])
    s = summarize(_record(pose, cfg), cfg)
    assert s.collisions == 0 and s.arena_exits == 0
    assert s.min_separation == pytest.approx(d + 1e-6)


def test_the_imitator_sees_its_own_draw_of_the_intruders(tiny_cfg):
    """Default: the expert acts on e_act, the imitator observes an independent draw
    e_hat of the same noise; with noise.imitator_view: shared they are the same draw.
    Either way the expert's trajectory (which acts on e_act) is the same."""
    from lfo import config
    indep = run_mission(tiny_cfg, 0, Expert(tiny_cfg))
    sigma = tiny_cfg.noise.sigma_e
    np.testing.assert_allclose((indep.e_hat - indep.intruder_pos).std(), sigma, rtol=0.1)
    np.testing.assert_allclose((indep.e_act - indep.intruder_pos).std(), sigma, rtol=0.1)
    diff = (indep.e_hat - indep.e_act).ravel()
    np.testing.assert_allclose(diff.std(), np.sqrt(2) * sigma, rtol=0.1)  # independent draws
    assert abs(np.corrcoef((indep.e_hat - indep.intruder_pos).ravel(),
                           (indep.e_act - indep.intruder_pos).ravel())[0, 1]) < 0.05
    shared = run_mission(config.replace(tiny_cfg, **{"noise.imitator_view": "shared"}), 0, Expert(tiny_cfg))
    np.testing.assert_array_equal(shared.e_hat, shared.e_act)
    np.testing.assert_array_equal(shared.e_act, indep.e_act)
    np.testing.assert_array_equal(shared.pose, indep.pose)
    # F's recorded choice is F on the expert's own view
    from lfo.world.expert import expert_policy
    from lfo.world.robot import projected_points
    p = projected_points(indep.pose, tiny_cfg.robot.projection_distance)
    np.testing.assert_array_equal(expert_policy(p, indep.e_act, tiny_cfg), indep.expert_choice)


def test_in_evaluation_the_acting_team_is_the_imitator(tiny_cfg):
    from lfo.world.mission import EVALUATION
    rec = run_mission(tiny_cfg, 0, Expert(tiny_cfg), purpose=EVALUATION)
    np.testing.assert_array_equal(rec.e_hat, rec.e_act)


def test_the_engine_runs_any_backend(tiny_cfg):
    """A backend written here: the engine calls start once, team_pose / step every step,
    finish once; wrapping lfo's own model it gives run_mission's record exactly; a
    different model (here: SI points moved exactly by the nominal command) moves the team."""
    from lfo.world.mission import StepOutcome, World, mission_streams, run, run_mission
    from lfo.world.robot import QP_INFEASIBLE
    from lfo.world.robot import projected_points
    cfg = tiny_cfg

    class Counting:  # one team on lfo's robot model, its process noise drawn step by step
        calls: list = []

        def __init__(self, world, process):
            self.world, self.process = world, process

        def start(self, pose, intruders):
            self.calls.append("start")
            self.pose = pose

        def team_pose(self):
            return self.pose

        def step(self, u_nom, intruders, k):
            self.calls.append("step")
            self.pose, res = self.world.move(self.pose, u_nom)
            self.pose[:, :2] += self.process.normal(0.0, cfg.noise.process_std, (cfg.team.n_robots, 2))
            return StepOutcome(res.intervened, res.status == QP_INFEASIBLE)

        def finish(self):
            self.calls.append("finish")

    world = World(cfg)
    rs = mission_streams(cfg, DEMONSTRATION, 1)
    backend = Counting(world, rs["process"])
    rec = run(cfg, rs, Expert(cfg), backend, own_view=True, max_steps=cfg.mission.max_steps,
              episodes=cfg.mission.episodes_per_mission, seed=(cfg.seed, DEMONSTRATION, 1), mission=1)
    ref = run_mission(cfg, 1, Expert(cfg))  # the batched robot model, its noise drawn ahead in blocks
    for field in ref._fields:
        assert np.array_equal(getattr(rec, field), getattr(ref, field)), field
    assert backend.calls == ["start"] + ["step"] * len(rec.t) + ["finish"]

    class Ideal:  # SI points follow the nominal command exactly, headings fixed
        def start(self, pose, intruders):
            self.pose = pose.copy()

        def team_pose(self):
            return self.pose

        def step(self, u_nom, intruders, k):
            self.pose = self.pose.copy()
            self.pose[:, :2] += u_nom * cfg.robot.dt
            return StepOutcome(False, False)

        def finish(self):
            pass

    rs = mission_streams(cfg, DEMONSTRATION, 1)
    ideal = run(cfg, rs, Expert(cfg), Ideal(), own_view=True, max_steps=200, episodes=None)
    p = projected_points(ideal.pose, cfg.robot.projection_distance)
    lib = World(cfg).library
    u = np.stack([lib.saturated(int(j), p[k], ideal.e_act[k]) for k, j in enumerate(ideal.controller)])
    np.testing.assert_allclose(p[1:] - p[:-1], u[:-1] * cfg.robot.dt, atol=1e-12)
    assert len(ideal.t) == 200 and len(ideal.attack_start) == 0  # episodes None: no attacks
