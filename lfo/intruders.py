"""Intruders: the environment e(k) (paper section V-A-1, DESIGN.md section 2).

Each intruder is a point agent in one of three modes:

* LOITER: wanders in S (points of the arena, ``s_margin`` from the walls, farther
  than r_S from c_B) towards waypoints drawn within ``loiter_step`` of itself;
* ATTACK: heads straight for c_B at ``speed_attack``; a defender centre closer than
  ``capture_radius`` (eps_d) *thwarts* it, reaching r_B is a *breach*; either way it
  switches to RETREAT;
* RETREAT: heads to a uniform point of S at ``speed_retreat``, then LOITERs.

Attack initiations (Poisson instants, a uniformly random number of the loitering
intruders) are scheduled by :mod:`lfo.mission`.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .config import Config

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


def sample_S(rng: np.random.Generator, cfg: Config, near: np.ndarray | None = None) -> np.ndarray:
    """A uniform point of S; with ``near``, uniform in S within loiter_step of it
    (rejection sampling, falling back to all of S)."""
    a, m = cfg.arena, cfg.regions.s_margin
    if near is not None:
        step = cfg.intruders.loiter_step
        for _ in range(64):
            q = near + rng.uniform(-step, step, size=2)
            if np.hypot(*(q - near)) <= step and in_S(q, cfg):
                return q
    for _ in range(100000):
        q = np.array([rng.uniform(a.x_min + m, a.x_max - m), rng.uniform(a.y_min + m, a.y_max - m)])
        if in_S(q, cfg):
            return q
    raise RuntimeError("region S is empty: check regions.r_S, regions.s_margin and the arena")


def init_intruders(rng: np.random.Generator, cfg: Config) -> IntruderState:
    n = cfg.intruders.n_intruders
    pos = np.stack([sample_S(rng, cfg) for _ in range(n)])
    target = np.stack([sample_S(rng, cfg, near=q) for q in pos])
    return IntruderState(pos, np.full(n, LOITER, dtype=np.int8), target)


def _toward(pos: np.ndarray, goal: np.ndarray, dist: float) -> tuple[np.ndarray, bool]:
    gap = goal - pos
    n = math.hypot(gap[0], gap[1])
    if n <= dist:
        return goal.copy(), True
    return pos + gap * (dist / n), False


def launch(state: IntruderState, which: np.ndarray) -> IntruderState:
    """Switch the intruders ``which`` to ATTACK."""
    mode = state.mode.copy()
    mode[which] = ATTACK
    return IntruderState(state.pos, mode, state.target)


def step_intruders(state: IntruderState, centres: np.ndarray, cfg: Config,
                   rng: np.random.Generator) -> tuple[IntruderState, list[tuple[int, int]]]:
    """Advance every intruder one time step; ``centres`` are the defenders' robot
    centres [robot, 2] after their own step.  Returns the new state and the attack
    outcomes that happened, as (intruder, THWARTED | BREACHED)."""
    ic, dt = cfg.intruders, cfg.robot.dt
    pos, mode, target = state.pos.copy(), state.mode.copy(), state.target.copy()
    events: list[tuple[int, int]] = []
    for m in range(len(pos)):
        if mode[m] == LOITER:
            pos[m], reached = _toward(pos[m], target[m], ic.speed_loiter * dt)
            if reached:
                target[m] = sample_S(rng, cfg, near=pos[m])
        elif mode[m] == RETREAT:
            pos[m], reached = _toward(pos[m], target[m], ic.speed_retreat * dt)
            if reached:
                mode[m] = LOITER
                target[m] = sample_S(rng, cfg, near=pos[m])
        else:
            pos[m], _ = _toward(pos[m], np.zeros(2), ic.speed_attack * dt)
            gap = centres - pos[m]
            if ((gap * gap).sum(axis=1) < ic.capture_radius ** 2).any():
                outcome = THWARTED
            elif np.hypot(pos[m, 0], pos[m, 1]) <= cfg.regions.r_B:
                outcome = BREACHED
            else:
                continue
            events.append((m, outcome))
            mode[m] = RETREAT
            target[m] = sample_S(rng, cfg)
    return IntruderState(pos, mode, target), events
