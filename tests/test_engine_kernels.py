"""The mission engine's compiled kernels (lfo/world/kernels.py) against the numpy path they
replace, bit for bit (np.array_equal on the float bits, not a tolerance): the controllers'
fields, the intruders' moves and Python's hypot.  docs/architecture.md: a mission's record
must not change with the path that computed it."""
import math

import numba
import numpy as np
import pytest

from lfo.world import intruders as intr
from lfo.world import kernels
from lfo.world.controllers import Library

from .test_batch_engine import random_intruders


def _bits(a):
    return np.ascontiguousarray(a, float).view(np.int64)


def _states(rng, B):
    """Teams spread out and bunched up, and intruders inside r_r, in the band (r_r, r_R] and
    beyond, so that every goal rule's branches run."""
    p = rng.uniform(-1.5, 1.5, (B, 5, 2)) * rng.choice([1.0, 0.2, 0.02], (B, 1, 1))
    e = rng.uniform(-1.6, 1.6, (B, 3, 2)) * rng.choice([1.0, 0.6, 0.3], (B, 3, 1))
    return p, e


def test_the_compiled_controller_fields_equal_numpys(cfg, monkeypatch):
    """Library.saturated_batch with the kernel vs without it (each controller's numpy
    field over its teams), for mixed controllers in one batch."""
    lib = Library.from_config(cfg)
    rng = np.random.default_rng(11)
    r_r2, r_R2 = cfg.regions.r_r ** 2, cfg.regions.r_R ** 2
    for _ in range(60):
        B = int(rng.integers(2, 40))
        p, e = _states(rng, B)
        j = rng.integers(0, len(lib), B)
        monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
        numpy_calls = []
        with monkeypatch.context() as m:  # the kernel's path leaves only cyclic pursuit to numpy
            m.setattr(lib, "saturated", lambda c, *a: numpy_calls.append(c) or Library.saturated(lib, c, *a))
            fast = lib.saturated_batch(j, p, e)
        assert set(numpy_calls) <= {lib.index("cyclic_pursuit")}
        monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
        slow = lib.saturated_batch(j, p, e)
        assert np.array_equal(_bits(fast), _bits(slow))
        for c in range(len(lib)):  # and each the one-controller call on its teams
            sel = j == c
            if sel.any():
                assert np.array_equal(_bits(fast[sel]), _bits(lib.saturated(c, p[sel], e[sel])))
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    rule = lib._compiled_spec()[0]
    assert sorted(rule.tolist()) == [-1, 0, 1, 2, 3]  # four formations compiled, cyclic pursuit not
    d2 = (e ** 2).sum(-1)
    assert (d2 <= r_r2).any() and ((d2 > r_r2) & (d2 <= r_R2)).any() and (d2 > r_R2).any()


def test_a_library_without_builtin_formations_runs_numpy(cfg, monkeypatch):
    """A library of cyclic pursuit alone has nothing to compile: saturated_batch is the
    numpy call."""
    from lfo.world.controllers.cyclic_pursuit import CyclicPursuit
    lib = Library((CyclicPursuit(cfg),), cfg.controllers.si_speed_max)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    assert lib._compiled_spec() is None
    p, e = _states(np.random.default_rng(12), 9)
    assert np.array_equal(lib.saturated_batch(np.zeros(9, np.int64), p, e), lib.saturated(0, p, e))


@numba.njit
def _many_hypots(x, y, out):
    for i in range(x.size):
        out[i] = kernels.py_hypot(x[i], y[i])


def test_py_hypot_is_pythons_hypot():
    """py_hypot vs math.hypot over many magnitudes (and zeros, and equal arguments); numpy's
    (the C library's) hypot differs on some of the same values, which is why it exists."""
    rng = np.random.default_rng(13)
    x = rng.standard_normal(200000) * 10.0 ** rng.uniform(-12, 12, 200000)
    y = rng.standard_normal(200000) * 10.0 ** rng.uniform(-3, 3, 200000)
    x[:3], y[:3] = (0.0, -0.0, 0.0), (0.0, 2.5, -3.0)
    y[3:100] = x[3:100]
    got = np.empty(len(x))
    _many_hypots(x, y, got)
    want = np.array(list(map(math.hypot, x.tolist(), y.tolist())))
    assert np.array_equal(_bits(got), _bits(want))
    assert (np.hypot(x, y) != want).any()


def test_the_compiled_intruder_moves_equal_numpys(cfg, monkeypatch):
    """step_intruders_batch with the kernel vs the numpy moves: every mode, arrivals,
    captures and breaches, the waypoint draws from each mission's own stream."""
    rng = np.random.default_rng(14)
    outcomes, arrivals = set(), 0
    for _ in range(150):
        st, centres, seeds = random_intruders(rng)
        st.pos[3, 2], st.mode[3, 2] = (0.001, -0.002), intr.ATTACK  # reaches c_B
        runs, calls = [], []
        for kernel in ("numba", "numpy"):
            monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
            with monkeypatch.context() as m:
                m.setattr(kernels, "intruder_moves", lambda *a, f=kernels.intruder_moves: calls.append(1) or f(*a))
                runs.append(intr.step_intruders_batch(st, centres, cfg, [np.random.default_rng(s) for s in seeds]))
        assert len(calls) == 1  # the kernel ran on the numba side only
        (fast, ev_fast), (slow, ev_slow) = runs
        assert np.array_equal(_bits(fast.pos), _bits(slow.pos)) and np.array_equal(fast.mode, slow.mode)
        assert fast.mode.dtype == slow.mode.dtype and np.array_equal(_bits(fast.target), _bits(slow.target))
        assert ev_fast == ev_slow
        outcomes |= {o for _, _, o in ev_fast}
        arrivals += int((fast.target != st.target).any(axis=-1).sum())
    assert outcomes == {intr.THWARTED, intr.BREACHED} and arrivals > 150


@pytest.mark.parametrize("value", ["numba", "numpy", ""])
def test_the_kernel_switch_reads_the_environment(value, monkeypatch):
    monkeypatch.setenv(kernels.KERNEL_ENV, value)
    assert kernels.enabled() == (value != "numpy")


def _poses(rng, B, spread):
    return np.concatenate([rng.uniform(-1.6, 1.6, (B, 5, 1)) * spread, rng.uniform(-1.0, 1.0, (B, 5, 1)) * spread,
                           rng.uniform(-np.pi, np.pi, (B, 5, 1))], -1)


def test_the_compiled_barrier_rows_equal_numpys(cfg, monkeypatch):
    """barrier_constraints over a batch with the kernel vs numpy's batched arithmetic vs each
    team alone, every bit of A and b (signed zeros included)."""
    from lfo.world.robot import barrier_constraints
    rng = np.random.default_rng(15)
    b, a, r = cfg.barrier, cfg.arena, cfg.robot
    for spread in (1.0, 0.3, 1.1):  # apart, crowded, and centres past the walls' limits
        pose = _poses(rng, 200, spread)
        calls = []
        monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
        with monkeypatch.context() as m:
            m.setattr(kernels, "barrier_rows", lambda *x, f=kernels.barrier_rows: calls.append(1) or f(*x))
            fast = barrier_constraints(pose, b, a, r)
        assert calls
        monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
        slow = barrier_constraints(pose, b, a, r)
        assert np.array_equal(_bits(fast.A), _bits(slow.A)) and np.array_equal(_bits(fast.b), _bits(slow.b))
        for t in range(0, len(pose), 7):
            one = barrier_constraints(pose[t], b, a, r)
            assert np.array_equal(_bits(fast.A[t]), _bits(one.A)) and np.array_equal(_bits(fast.b[t]), _bits(one.b))
    assert (slow.b[:, 10:30] == 0).any() and (slow.b[:, :10] < 0).any()  # held walls, pairs inside R


def test_the_compiled_qp_is_quadprogs_solve_qp(cfg):
    """kernels.barrier_qps (quadprog's routine called from the kernel) vs quadprog.solve_qp
    team by team: the same solutions bit for bit, the same infeasible teams."""
    import quadprog

    from lfo.world.robot import barrier_constraints, projected_nominal_batch
    rng = np.random.default_rng(16)
    solved = infeasible = 0
    for spread in (1.0, 0.3, 0.2):
        pose = _poses(rng, 400, spread)
        u = rng.uniform(-0.3, 0.3, (400, 5, 2))
        unsafe = np.flatnonzero(~projected_nominal_batch(u, pose, cfg.barrier, cfg.arena, cfg.robot)[1])
        qp = barrier_constraints(pose[unsafe], cfg.barrier, cfg.arena, cfg.robot)
        sol, status = np.empty((len(unsafe), 10)), np.empty(len(unsafe), np.int32)
        kernels.barrier_qps(np.ascontiguousarray(u[unsafe]), qp.A, qp.b, sol, status)
        for i, t in enumerate(unsafe.tolist()):
            try:
                want = quadprog.solve_qp(np.eye(10), u[t].reshape(-1), -qp.A[i].T, -qp.b[i], 0, True)[0]
            except ValueError:
                assert status[i] == 1
                infeasible += 1
                continue
            assert status[i] == 0 and np.array_equal(_bits(sol[i]), _bits(want))
            solved += 1
    assert solved > 100 and infeasible > 100


@pytest.mark.parametrize("qp_kernel", [True, False])
def test_the_compiled_barrier_filter_equals_numpys(cfg, monkeypatch, qp_kernel):
    """barrier_filter_batch with the kernels vs without: safe, solved and infeasible teams;
    with quadprog's routine from the kernel, and with solve_qp (a quadprog the kernel does
    not know)."""
    from lfo.world.robot import barrier_filter_batch
    assert kernels.QP_AVAILABLE  # the installed quadprog's routine is the one declared
    monkeypatch.setattr(kernels, "QP_AVAILABLE", qp_kernel)
    rng = np.random.default_rng(17)
    seen = np.zeros(3, int)  # safe, solved, infeasible teams
    for spread in (1.0, 0.3, 0.2):
        pose = _poses(rng, 300, spread)
        u = rng.uniform(-0.3, 0.3, (300, 5, 2)) * rng.uniform(0.0, 1.0, (300, 1, 1))
        monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
        calls = []
        with monkeypatch.context() as m:
            m.setattr(kernels, "barrier_solve", lambda *x, f=kernels.barrier_solve: calls.append(1) or f(*x))
            fast = barrier_filter_batch(u, pose, cfg.barrier, cfg.arena, cfg.robot)
        assert bool(calls) == qp_kernel
        monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
        slow = barrier_filter_batch(u, pose, cfg.barrier, cfg.arena, cfg.robot)
        assert np.array_equal(_bits(fast.u), _bits(slow.u))
        assert np.array_equal(fast.intervened, slow.intervened) and np.array_equal(fast.infeasible, slow.infeasible)
        seen += [(~fast.intervened).sum(), (fast.intervened & ~fast.infeasible).sum(), fast.infeasible.sum()]
    assert (seen > 20).all()


def test_the_compiled_expert_equals_numpys(cfg, monkeypatch):
    """F over a batch with the kernel vs numpy's counts and table: every rule row reached."""
    from lfo.world.expert import expert_policy
    rng = np.random.default_rng(18)
    p, e = _states(rng, 3000)
    p[::3] *= 0.3  # gathered teams
    calls = []
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    with monkeypatch.context() as m:
        m.setattr(kernels, "expert_codes", lambda *x, f=kernels.expert_codes: calls.append(1) or f(*x))
        fast = expert_policy(p, e, cfg)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    slow = expert_policy(p, e, cfg)
    assert calls and fast.dtype == slow.dtype and np.array_equal(fast, slow)
    assert len(set(slow.tolist())) == 5  # all five controllers chosen


@pytest.mark.parametrize("purpose,dropout", [(0, 0.0), (1, 0.0), (0, 0.2)])
def test_whole_missions_are_the_same_with_and_without_the_kernels(cfg, monkeypatch, purpose, dropout):
    """run_missions under F with every kernel vs LFO_ENGINE_KERNEL=numpy: the imitator's own
    view (demonstrations) or the acting team's (evaluation), dropped frames; every field of
    every record, bit for bit."""
    from lfo import config
    from lfo.world.expert import Expert
    from lfo.world.mission import run_missions
    c = config.replace(cfg, **{"mission.episodes_per_mission": 1, "mission.max_steps": 1500,
                               "noise.dropout_rate": dropout})
    calls = []
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    with monkeypatch.context() as m:
        m.setattr(kernels, "observe", lambda *x, f=kernels.observe: calls.append(1) or f(*x))
        fast = run_missions(c, [0, 1, 2], Expert(c), purpose)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    slow = run_missions(c, [0, 1, 2], Expert(c), purpose)
    assert len(calls) > 100
    for a, b in zip(fast, slow):
        for field in a._fields:
            x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
            assert x.dtype == y.dtype and x.shape == y.shape, field
            if x.dtype.kind == "f":
                assert np.array_equal(x.view(np.int64), y.view(np.int64)), field
            else:
                assert np.array_equal(x, y), field
    assert any(r.barrier_intervened.any() for r in fast) and len(set(np.concatenate([r.controller for r in fast]))) >= 3


def test_an_added_controller_and_a_formation_subclass_run_numpy(six_cfg, monkeypatch):
    """A library with a user's sixth controller (tests/rendezvous.py) and a subclass of a
    built-in formation with its own field: both left to numpy by saturated_batch (the
    kernel compiles the built-in classes only), the batch still bit for bit the numpy one."""
    from lfo.world.controllers.circle import Circle

    class Swirl(Circle):
        name = "swirl"

        def velocity(self, p, e):
            return super().velocity(p, e) + 0.1 * np.stack([-p[..., 1], p[..., 0]], -1)

    base = Library.from_config(six_cfg)
    lib = Library(base.controllers + (Swirl(six_cfg),), six_cfg.controllers.si_speed_max)
    rng = np.random.default_rng(19)
    p, e = _states(rng, 40)
    j = rng.integers(0, len(lib), 40)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numba")
    assert lib._compiled_spec()[0].tolist() == [-1, 1, 0, 3, 2, -1, -1]
    fast = lib.saturated_batch(j, p, e)
    monkeypatch.setenv(kernels.KERNEL_ENV, "numpy")
    assert np.array_equal(_bits(fast), _bits(lib.saturated_batch(j, p, e)))
    assert {5, 6} <= set(j.tolist())


def test_the_compiled_bounds_equal_barrier_constraints(cfg):
    """barrier_check's compacted rows and barrier_solve's bounds b vs barrier_constraints of
    the failing teams, every bit (centres exactly on a wall's limit included: numpy's
    maximum(-0.0, 0.0) is +0.0)."""
    from lfo.world.robot import _bound_constants, _check_constants, _layout, _wall_limits, barrier_constraints
    rng = np.random.default_rng(20)
    b_, a, r = cfg.barrier, cfg.arena, cfg.robot
    pose = np.concatenate([_poses(rng, 150, 1.0), _poses(rng, 150, 0.3)])
    limits = _wall_limits(b_, a)
    pose[::5, 0, 0], pose[1::5, 1, 0], pose[2::5, 2, 1] = limits[1], limits[0], limits[3]  # on the limits
    u = rng.uniform(-0.3, 0.3, (300, 5, 2))
    lay = _layout(5)
    U, safe, unsafe = np.empty(u.shape), np.empty(300, bool), np.empty(300, np.int64)
    A, h, gaps = np.empty((300, 50, 10)), np.empty((300, 10)), np.empty((300, 20))
    count = kernels.barrier_check(u, pose, _check_constants(b_, a, r), lay.ii, lay.jj, limits, U, safe, unsafe, A, h,
                                  gaps)
    idx = unsafe[:count]
    want = barrier_constraints(pose[idx], b_, a, r)
    assert np.array_equal(_bits(A[:count]), _bits(want.A))
    b, sol, status = np.empty((count, 50)), np.empty((count, 10)), np.empty(count, np.int32)
    kernels.barrier_solve(u, idx, A[:count], h[:count], h[:count] ** 3, gaps[:count] ** 3, _bound_constants(b_, r), b,
                          sol, status)
    assert np.array_equal(_bits(b), _bits(want.b))
    signed_zero = (want.b == 0) & np.signbit(want.b)
    assert 50 < count < 300 and not signed_zero.any() and (want.b[:, 10:30] == 0).sum() > 20
