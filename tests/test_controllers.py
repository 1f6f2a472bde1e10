import numpy as np
import pytest

from lfo import config
from lfo.config import DEFAULT_LIBRARY
from lfo.world.controllers import Library, names
from lfo.world.mission import World, initial_poses
from lfo.world.robot import projected_points


from .conftest import ROOT, with_sixth


def _library_cases():
    """(config, controller index) for every controller of the project's library (params.yaml's
    controllers.library: the built-ins, and any the project adds) and of the library with the
    sixth controller of tests/rendezvous.py, for teams of 5 and 8."""
    base, cases = config.load(ROOT / "params.yaml"), []
    for n in (5, 8):
        for sixth in (False, True):
            cfg = config.for_team(with_sixth(base) if sixth else base, n)
            for j, name in enumerate(names(cfg)):
                if not sixth or name not in set(DEFAULT_LIBRARY) | set(names(base)):
                    cases.append(pytest.param(cfg, j, id=f"N{n}-{name}"))
    return cases


CASES = _library_cases()


def _fd_jacobian(fn, p, eps=1e-6):
    n = p.shape[0]
    J = np.zeros((n, 2, n, 2))
    for k in range(n):
        for b in range(2):
            dp = np.zeros_like(p)
            dp[k, b] = eps
            J[:, :, k, b] = (fn(p + dp) - fn(p - dp)) / (2 * eps)
    return J


@pytest.mark.parametrize("cfg, j", CASES)
def test_jacobian_matches_central_differences(cfg, j):
    """Every controller of the library (an added one too): analytic Jacobian == central differences."""
    lib = Library.from_config(cfg)
    rng = np.random.default_rng(j)
    for _ in range(5):
        p = rng.uniform(-0.8, 0.8, (cfg.team.n_robots, 2))
        e = rng.uniform(-1.2, 1.2, (3, 2))
        for f, jac in [(lib.velocity, lib.jacobian), (lib.saturated, lib.saturated_jacobian)]:
            J = jac(j, p, e)
            Jfd = _fd_jacobian(lambda q: f(j, q, e), p)
            scale = max(np.abs(Jfd).max(), 1e-12)
            assert np.abs(J - Jfd).max() <= 1e-6 * scale, (lib.names[j], f.__name__)


def test_jacobian_broadcasts_over_batch(six_cfg):
    lib = Library.from_config(six_cfg)
    rng = np.random.default_rng(0)
    p, e = rng.uniform(-1, 1, (4, 5, 2)), rng.uniform(-1, 1, (4, 3, 2))
    for j in range(len(lib)):
        Jb = lib.saturated_jacobian(j, p, e)
        ub = lib.saturated(j, p, e)
        for b in range(4):
            np.testing.assert_allclose(Jb[b], lib.saturated_jacobian(j, p[b], e[b]), atol=1e-12)
            np.testing.assert_allclose(ub[b], lib.saturated(j, p[b], e[b]), atol=1e-15)


CONVERGE_S = 40.0  # stated convergence time, seconds of simulated time
TOL = 0.02  # m, max pairwise-distance (and radius) error at the end


# Cyclic pursuit, leader-follower and wedge converge from uniformly random starts.
# The circle and the star are distance-based rigid formations, which only converge
# locally: from uniformly random starts a wrong robot ordering must swap places
# head-on, and the barrier certificate deadlocks the swap (measured at default
# params: star 5 of 12 starts, circle 2 of 12).  They are tested from random starts
# near the formation: a random rigid motion of the template, each robot displaced
# uniformly by up to NEAR m, random headings, redrawn until the start is safe: SI points
# at least the safety radius apart (from a collision the wheel-limited QP can be
# infeasible, and the team then stops) and centres inside the walls' limits (the wall
# rows hold a centre that starts outside them; they do not pull it back in).
# With 8 robots the rigid formations have many more local minima and the barrier can
# lock cyclic pursuit and the chain into loops (measured from the 4 uniform starts
# below over 120 s: cyclic pursuit 3 of 4, leader-follower 3 of 4, wedge 0 of 4), so
# at N = 8 every controller is tested from near its formation.
# Measured rates (python benchmarks/controller_convergence.py: seeds 100-111, 40 s):
# N = 5 from uniform starts, cyclic pursuit 7 of 12 (37 of 40 within
# 120 s; the rest are knotted by the barrier: a robot trapped inside the ring), the
# chain 11 of 12 (38 of 40 within 120 s), wedge 12 of 12; N = 8 near the formation, 12 of 12 except the chain,
# 11 of 12: its 2.0 m chain does not fit between c_B and a wall, and when its tail
# meets a wall head-on the follower's gradient pins it there.  TRAPS is how many of
# the 4 starts below may miss for that reason (and the test names each miss).
NEAR = 0.1
TRAPS = {(8, "leader_follower"): 1}


def _global(cfg, c) -> bool:  # uniform random starts (N = 5 and a controller that converges from any)
    return c.converges_globally and cfg.team.n_robots == 5


def _start(cfg, lib, j, rng):
    c = lib.controllers[j]
    if _global(cfg, c):
        return initial_poses(rng, cfg)
    ang = rng.uniform(-np.pi, np.pi)
    if c.aligned_start:  # a wide formation: laid along the arena's long side
        ang = rng.choice([0.0, np.pi]) + rng.uniform(-0.3, 0.3)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    return _first_safe(cfg, c.shape() @ rot.T, rng)


def _safe_and_inside(cfg, pose: np.ndarray) -> np.ndarray:
    """[candidate] SI points the safety radius apart and centres inside the walls' limits;
    ``pose`` [candidate, robot, 3]."""
    a, m = cfg.arena, cfg.barrier.wall_margin
    xy, n = pose[..., :2], pose.shape[-2]
    p = projected_points(pose, cfg.robot.projection_distance)
    gap = (np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + 9 * np.eye(n)).min(axis=(1, 2))
    inside = (np.all(np.abs(xy[..., 0] - (a.x_min + a.x_max) / 2) <= (a.x_max - a.x_min) / 2 - m, axis=-1)
              & np.all(np.abs(xy[..., 1] - (a.y_min + a.y_max) / 2) <= (a.y_max - a.y_min) / 2 - m, axis=-1))
    return (gap >= cfg.barrier.safety_radius) & inside


def _first_safe(cfg, t: np.ndarray, rng, block: int = 4096) -> np.ndarray:
    """A safe start near the formation ``t`` by rejection: the first draw that passes of the
    loop ``xy = t - mean + U(-0.5, 0.5, 2) + U(-NEAR, NEAR, t.shape); theta = U(-pi, pi, n)``.
    Drawn ``block`` candidates at a time from the same stream of doubles (Generator.uniform is
    low + (high - low) * random()), so it returns exactly the loop's start
    (test_the_block_sampler_is_the_rejection_loop); one at a time, the 8-robot rendezvous
    ring took ~180k tries per start (27 s of the suite)."""
    n = len(t)
    base = t - t.mean(0)
    while True:
        u = rng.random((block, 3 * n + 2))
        shift = -0.5 + (0.5 - -0.5) * u[:, :2]
        jitter = -NEAR + (NEAR - -NEAR) * u[:, 2:2 + 2 * n].reshape(block, n, 2)
        theta = -np.pi + (np.pi - -np.pi) * u[:, 2 + 2 * n:]
        pose = np.concatenate([base + shift[:, None] + jitter, theta[..., None]], axis=-1)
        ok = np.flatnonzero(_safe_and_inside(cfg, pose))
        if ok.size:
            return pose[ok[0]]


def test_the_block_sampler_is_the_rejection_loop(cfg):
    """_first_safe returns, bit for bit, what the one-candidate-at-a-time loop returns (blocks
    of 7, so that most starts cross a block boundary)."""
    lib = World(cfg).library
    for c in lib.controllers:
        t = c.shape()
        for seed in range(3):
            rng = np.random.default_rng(seed)
            tries = 0
            while True:  # the loop, one candidate at a time
                tries += 1
                xy = t - t.mean(0) + rng.uniform(-0.5, 0.5, 2) + rng.uniform(-NEAR, NEAR, t.shape)
                pose = np.concatenate([xy, rng.uniform(-np.pi, np.pi, (len(xy), 1))], axis=1)
                q = projected_points(pose, cfg.robot.projection_distance)
                a, m = cfg.arena, cfg.barrier.wall_margin
                apart = ((np.linalg.norm(q[:, None] - q[None], axis=-1) + 9 * np.eye(len(q))).min()
                         >= cfg.barrier.safety_radius)
                inside = (np.all(np.abs(xy[:, 0] - (a.x_min + a.x_max) / 2) <= (a.x_max - a.x_min) / 2 - m)
                          and np.all(np.abs(xy[:, 1] - (a.y_min + a.y_max) / 2) <= (a.y_max - a.y_min) / 2 - m))
                if apart and inside:
                    break
            got = _first_safe(cfg, t, np.random.default_rng(seed), block=7)
            assert got.tobytes() == pose.tobytes(), (c.name, seed, tries)


@pytest.mark.parametrize("cfg, j", CASES)
def test_each_controller_converges_from_random_starts(cfg, j):
    """Full simulator (unicycles, wheel limits, barriers), no intruders; 5 and 8 robots; every
    controller of the library (an added one too) reaches its formation and its goal."""
    world = World(cfg)
    lib = world.library
    c = lib.controllers[j]
    no_intruders = np.zeros((0, 2))
    steps = int(CONVERGE_S / cfg.robot.dt)
    d = cfg.robot.projection_distance
    failures = []
    for start in range(4):
        pose = _start(cfg, lib, j, np.random.default_rng(100 + start))
        angles = []
        for k in range(steps):
            pose, _ = world.team_step(pose, j, no_intruders)
            if k >= steps - 31:
                p = projected_points(pose, d)
                angles.append(np.unwrap(np.arctan2(p[:, 1], p[:, 0])))
        p = projected_points(pose, d)
        err = c.formation_error(p)
        if err >= TOL:
            failures.append(f"start {start}: formation error {err:.4f} m after {CONVERGE_S} s")
            continue
        miss = c.leader_error(p, no_intruders)
        if miss >= TOL:
            failures.append(f"start {start}: {miss:.4f} m from its goal after {CONVERGE_S} s")
        if c.name == "cyclic_pursuit":  # rotating at Omega = 2 k sin(pi/N) counter-clockwise
            a = np.array(angles)
            rate = np.mean(np.unwrap(a, axis=0)[-1] - np.unwrap(a, axis=0)[0]) / (30 * cfg.robot.dt)
            omega = 2 * cfg.controllers.pursuit_gain * np.sin(np.pi / cfg.team.n_robots)
            assert rate == pytest.approx(omega, rel=0.05)
    allowed = TRAPS.get((cfg.team.n_robots, c.name), 0)
    assert len(failures) <= allowed, f"{c.name}, {cfg.team.n_robots} robots: " + "; ".join(failures)


@pytest.mark.parametrize("cfg", sorted({id(c.values[0]): c.values[0] for c in CASES}.values(), key=names),
                         ids=lambda c: f"N{c.team.n_robots}-{len(names(c))}")
def test_bank_equals_each_controller(cfg):
    assert_bank_is_each_controller(Library.from_config(cfg), np.random.default_rng(3), batch=7)


def assert_bank_is_each_controller(lib: Library, rng: np.random.Generator, batch: int) -> None:
    """The IMM bank (every mode at once, formations stacked) == each controller alone."""
    p = rng.uniform(-1, 1, (batch, len(lib), lib.n, 2))
    e = rng.uniform(-1.2, 1.2, (batch, 3, 2))
    u, J = lib.bank(p, e)
    for j in range(len(lib)):
        uj, Jj = lib.saturated_with_jacobian(j, p[:, j], e)
        np.testing.assert_allclose(u[:, j], uj, rtol=0, atol=1e-14)
        np.testing.assert_allclose(J[:, j], Jj, rtol=0, atol=1e-12)
