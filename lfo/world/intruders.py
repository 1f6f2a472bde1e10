"""Intruders: the environment e(k) (paper section V-A-1, docs/design.md section 2).

Each intruder is a point agent in one of three modes:

* LOITER: wanders in S (points of the arena, ``s_margin`` from the walls, farther
  than r_S from c_B) towards waypoints drawn within ``loiter_step`` of itself;
* ATTACK: heads straight for c_B at ``speed_attack``; a defender centre within
  ``capture_radius`` (eps_d) of it after its step *thwarts* it, reaching r_B is a
  *breach*; either way it switches to RETREAT.  "Within" is a closed disc, as for every
  radius of lfo (r_B, r_r, r_R, r_gather): a centre at exactly eps_d captures
  (``d^2 <= eps_d^2``), and capture is tested before the breach;
* RETREAT: heads to a uniform point of S at ``speed_retreat``, then LOITERs.

Attack initiations are Poisson instants (:func:`next_initiation`) at which a uniformly
random number of the loitering intruders attack (:func:`initiate_attack`); the mission
loops (:func:`lfo.world.mission.run_mission`, the Robotarium export's) call both.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple, Sequence

import numpy as np

from ..config import Config
from ..errors import LfoError

try:  # the engine's compiled kernels (numba); the Robotarium runtime carries no such module
    from . import kernels as _kernels
except ImportError:  # pragma: no cover - numba absent, or the exported runtime: numpy
    _kernels = None

LOITER, ATTACK, RETREAT = 0, 1, 2
MODES = ("loiter", "attack", "retreat")
THWARTED, BREACHED, CENSORED = 0, 1, 2
OUTCOMES = ("thwarted", "breached", "censored")


class IntruderState(NamedTuple):
    pos: np.ndarray  # [intruder, 2] m
    mode: np.ndarray  # [intruder] int8
    target: np.ndarray  # [intruder, 2] m, loiter or retreat waypoint


def in_S(q: np.ndarray, cfg: Config) -> np.ndarray:
    a, r = cfg.arena, cfg.regions
    m = r.s_margin
    inside = ((q[..., 0] >= a.x_min + m) & (q[..., 0] <= a.x_max - m)
              & (q[..., 1] >= a.y_min + m) & (q[..., 1] <= a.y_max - m))
    return inside & (np.linalg.norm(q, axis=-1) > r.r_S)


def _in_S_point(x: float, y: float, cfg: Config) -> bool:
    """:func:`in_S` of one point in plain floats (numpy's per-call cost dominates at this
    size): the same comparisons, its norm sqrt(x * x + y * y) as numpy's (tested)."""
    a, r = cfg.arena, cfg.regions
    m = r.s_margin
    return (x >= a.x_min + m and x <= a.x_max - m and y >= a.y_min + m and y <= a.y_max - m
            and math.sqrt(x * x + y * y) > r.r_S)


def sample_S(rng: np.random.Generator, cfg: Config, near: np.ndarray | None = None) -> np.ndarray:
    """A uniform point of S; with ``near``, uniform in S within loiter_step of it
    (rejection sampling, falling back to all of S)."""
    a, m = cfg.arena, cfg.regions.s_margin
    if near is not None:
        step = cfg.intruders.loiter_step
        cx, cy = near.tolist()
        for _ in range(64):
            q = near + rng.uniform(-step, step, size=2)
            x, y = q.tolist()
            if np.hypot(x - cx, y - cy) <= step and _in_S_point(x, y, cfg):  # numpy's hypot: the C library's
                return q
    for _ in range(100000):
        x, y = rng.uniform(a.x_min + m, a.x_max - m), rng.uniform(a.y_min + m, a.y_max - m)
        if _in_S_point(x, y, cfg):
            return np.array([x, y])
    raise LfoError(f"regions.r_S = {cfg.regions.r_S}: region S is empty (with regions.s_margin = "
                   f"{cfg.regions.s_margin} in this arena)")


def init_intruders(rng: np.random.Generator, cfg: Config) -> IntruderState:
    n = cfg.intruders.n_intruders
    pos = np.stack([sample_S(rng, cfg) for _ in range(n)])
    target = np.stack([sample_S(rng, cfg, near=q) for q in pos])
    return IntruderState(pos, np.full(n, LOITER, dtype=np.int8), target)


def _toward(x: float, y: float, gx: float, gy: float, dist: float) -> tuple[float, float, bool]:
    """Move (x, y) at most ``dist`` towards (gx, gy); True when it arrives."""
    dx, dy = gx - x, gy - y
    n = math.hypot(dx, dy)
    if n <= dist:
        return gx, gy, True
    f = dist / n
    return x + dx * f, y + dy * f, False


def launch(state: IntruderState, which: np.ndarray) -> IntruderState:
    """Switch the intruders ``which`` to ATTACK."""
    mode = state.mode.copy()
    mode[which] = ATTACK
    return IntruderState(state.pos, mode, state.target)


def next_initiation(rng: np.random.Generator, after_s: float, cfg: Config) -> int:
    """The step of the next attack-initiation instant after ``after_s`` seconds: a
    Poisson process of rate ``intruders.attack_rate`` (one exponential draw)."""
    return int(np.ceil((after_s + rng.exponential(1.0 / cfg.intruders.attack_rate)) / cfg.robot.dt))


def initiate_attack(state: IntruderState, rng: np.random.Generator) -> tuple[IntruderState, np.ndarray]:
    """An attack initiation: 1 to L of the L loitering intruders, the number and the
    intruders uniformly random ("a uniformly distributed random number of intruders"),
    switch to ATTACK.  Returns the new state and the attackers, sorted; there must be
    at least one loitering intruder (the caller thins the instant otherwise)."""
    loitering = np.flatnonzero(state.mode == LOITER)
    if not len(loitering):
        raise ValueError("an attack initiation needs a loitering intruder")
    count = 1 + int(rng.integers(len(loitering)))
    which = np.sort(rng.permutation(loitering)[:count])
    return launch(state, which), which


def step_intruders(state: IntruderState, centres: np.ndarray, cfg: Config,
                   rng: np.random.Generator) -> tuple[IntruderState, list[tuple[int, int]]]:
    """Advance every intruder one time step; ``centres`` are the defenders' robot
    centres [robot, 2] after their own step.  Returns the new state and the attack
    outcomes that happened, as (intruder, THWARTED | BREACHED)."""
    # plain floats: three intruders, and numpy's per-call cost would dominate
    ic, dt = cfg.intruders, cfg.robot.dt
    pos, mode, target = state.pos.copy(), state.mode.copy(), state.target.copy()
    cx, cy = centres[:, 0].tolist(), centres[:, 1].tolist()
    cap2, rB = ic.capture_radius ** 2, cfg.regions.r_B
    events: list[tuple[int, int]] = []
    for m, (x, y, md, (gx, gy)) in enumerate(zip(pos[:, 0].tolist(), pos[:, 1].tolist(),
                                                   mode.tolist(), target.tolist())):
        if md == LOITER:
            x, y, reached = _toward(x, y, gx, gy, ic.speed_loiter * dt)
            pos[m] = x, y
            if reached:
                target[m] = sample_S(rng, cfg, near=pos[m])
        elif md == RETREAT:
            x, y, reached = _toward(x, y, gx, gy, ic.speed_retreat * dt)
            pos[m] = x, y
            if reached:
                mode[m] = LOITER
                target[m] = sample_S(rng, cfg, near=pos[m])
        else:
            x, y, _ = _toward(x, y, 0.0, 0.0, ic.speed_attack * dt)
            pos[m] = x, y
            if any((a - x) ** 2 + (b - y) ** 2 <= cap2 for a, b in zip(cx, cy)):
                outcome = THWARTED
            elif math.hypot(x, y) <= rB:
                outcome = BREACHED
            else:
                continue
            events.append((m, outcome))
            mode[m] = RETREAT
            target[m] = sample_S(rng, cfg)
    return IntruderState(pos, mode, target), events


def _hypot(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """``math.hypot`` element by element (numpy's hypot rounds differently in the last
    bit; the one-intruder path and every recorded mission use math.hypot)."""
    return np.array(list(map(math.hypot, dx.ravel().tolist(), dy.ravel().tolist())), float).reshape(dx.shape)


def step_intruders_batch(state: IntruderState, centres: np.ndarray, cfg: Config,
                         rngs: Sequence[np.random.Generator]) -> tuple[IntruderState, list[tuple[int, int, int]]]:
    """:func:`step_intruders` for a batch of missions: ``state`` with a leading mission
    axis ([mission, intruder, ...]), ``centres`` [mission, robot, 2], ``rngs`` each
    mission's waypoint stream.  The moves are vectorised with the one-mission path's
    floating-point operations (so each mission's result is bit for bit its own, whatever
    the batch; tested); the waypoint draws, which reject, are made per mission in intruder
    order.  Returns the new state and the outcomes as (mission row, intruder, outcome)."""
    compiled = _kernels is not None and _kernels.enabled()
    if len(state.pos) == 1 and not compiled:  # one mission: plain floats
        one, events = step_intruders(IntruderState(*(a[0] for a in state)), centres[0], cfg, rngs[0])
        return IntruderState(*(a[None] for a in one)), [(0, m, outcome) for m, outcome in events]
    ic, dt = cfg.intruders, cfg.robot.dt
    pos, mode, target = state.pos, state.mode, state.target
    if compiled:  # the moves compiled, the same arithmetic (a batch of any size)
        new_pos, new_mode = np.empty(pos.shape), np.empty(mode.shape, np.int8)
        outcome, draw_near = np.empty(mode.shape, np.int8), np.empty(mode.shape, bool)
        due = _kernels.intruder_moves(np.ascontiguousarray(pos, float), np.ascontiguousarray(mode),
                                      np.ascontiguousarray(target, float), np.ascontiguousarray(centres, float),
                                      _move_constants(ic, dt, cfg.regions.r_B), new_pos, new_mode, outcome, draw_near)
        if not due:  # no outcome and no waypoint reached: the targets stand
            return IntruderState(new_pos, new_mode, target), []
        return _waypoints(new_pos, new_mode, target.copy(), outcome, draw_near, cfg, rngs)
    attack = mode == ATTACK
    gx = np.where(attack, 0.0, target[..., 0])
    gy = np.where(attack, 0.0, target[..., 1])
    dist = np.where(mode == LOITER, ic.speed_loiter * dt,
                    np.where(mode == RETREAT, ic.speed_retreat * dt, ic.speed_attack * dt))
    x, y = pos[..., 0], pos[..., 1]
    dx, dy = gx - x, gy - y
    n = _hypot(dx, dy)
    reached = n <= dist
    with np.errstate(divide="ignore", invalid="ignore"):
        f = dist / n
    nx, ny = np.where(reached, gx, x + dx * f), np.where(reached, gy, y + dy * f)
    new_pos = np.stack([nx, ny], -1)
    new_mode, new_target = mode.copy(), target.copy()
    draw_near = reached & ~attack  # loiter or retreat waypoint reached: a new loiter waypoint
    new_mode[reached & (mode == RETREAT)] = LOITER
    outcome = np.full(mode.shape, -1, np.int8)
    if attack.any():
        ex = (centres[:, None, :, 0] - nx[..., None]) ** 2 + (centres[:, None, :, 1] - ny[..., None]) ** 2
        caught = attack & (ex <= ic.capture_radius ** 2).any(axis=-1)
        rows, cols = np.nonzero(attack & ~caught)
        breach = np.zeros(mode.shape, bool)
        breach[rows, cols] = _hypot(nx[rows, cols], ny[rows, cols]) <= cfg.regions.r_B
        outcome[caught] = THWARTED
        outcome[breach] = BREACHED
        new_mode[outcome >= 0] = RETREAT
    return _waypoints(new_pos, new_mode, new_target, outcome, draw_near, cfg, rngs)


@functools.lru_cache(maxsize=16)
def _move_constants(ic, dt: float, r_B: float) -> np.ndarray:
    """The loiter, retreat and attack steps, capture_radius^2 and r_B, as the moves' kernel
    reads them (one read-only array: one kernel argument, not five)."""
    out = np.array([ic.speed_loiter * dt, ic.speed_retreat * dt, ic.speed_attack * dt, ic.capture_radius ** 2, r_B])
    out.flags.writeable = False
    return out


def _waypoints(new_pos: np.ndarray, new_mode: np.ndarray, new_target: np.ndarray, outcome: np.ndarray,
               draw_near: np.ndarray, cfg: Config, rngs: Sequence[np.random.Generator]
               ) -> tuple[IntruderState, list[tuple[int, int, int]]]:
    """The rest of :func:`step_intruders_batch` after the moves: each attack outcome draws a
    retreat point of S, each reached waypoint a new loiter one (per mission, in intruder
    order, on its own stream), into ``new_target``; returns the state and the events."""
    events: list[tuple[int, int, int]] = []
    for b, m in zip(*np.nonzero(draw_near | (outcome >= 0))):  # mission-major, intruder order within
        b, m = int(b), int(m)
        if outcome[b, m] >= 0:
            events.append((b, m, int(outcome[b, m])))
            new_target[b, m] = sample_S(rngs[b], cfg)
        else:
            new_target[b, m] = sample_S(rngs[b], cfg, near=new_pos[b, m])
    return IntruderState(new_pos, new_mode, new_target), events
