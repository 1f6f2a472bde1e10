"""One lfo mission as a Robotarium experiment: the loop an exported ``main.py`` runs.

It is lfo's mission engine (:func:`lfo.world.mission.run`) with the Robotarium as its
backend (:class:`RobotariumBackend`: rps's API ``get_poses()``,
``set_velocities(ids, dxu)``, ``step()``, and its end-of-script check) and the same
random streams, so a mission has the same attack instants, intruder waypoints and
observation noise as in lfo.

Eight robots: the N = 5 defenders and one robot per intruder.  An intruder's
logical position e(k) is lfo's intruder state machine (:mod:`lfo.world.intruders`), as in
lfo: it decides captures, breaches and what the team observes; the intruder's
robot steers its SI point to e(k) (gain ``testbed.intruder_gain``, at most
``controllers.si_speed_max``) and is one of the robots the barrier keeps apart, so
it lags e(k) where the barrier holds it (recorded: ``poses`` beside
``intruder_positions``).  It starts at the free point nearest e(0) (e(0) itself
when that is free: an intruder may start on a defender in lfo, where intruders are
points).  Every robot's command is lfo's barrier certificate over all eight
(:func:`lfo.world.robot.barrier_filter`; on the Robotarium the cvxopt solve of
:mod:`lfo.testbed.qp`) with the wheel rows at ``testbed.base_length`` (0.11 m, the
current Robotarium; certified for 0.105 too), then the near-identity map to (v, w).

Differences from an lfo mission, by design: no injected process noise (the robots
have their own), the intruders' robots take part in the barrier, the intruder state
machine steps on the measured defender centres of the next ``get_poses()``, and the
mission stops at ``max_steps`` (the testbed's time limit) if its episodes have not
ended before.

Only numpy and sibling modules (copied into the exported ``lfo_runtime``).
"""
from __future__ import annotations

import dataclasses
import inspect
import math
import os
from typing import Any, Callable, NamedTuple

import numpy as np

from ..io.recording import EXPERIMENT, POLICY, read_experiment, save_recording
from ..world.expert import Expert
from ..world.mission import EVALUATION, StepOutcome, mission_streams, run
from ..world.robot import barrier_filter, projected_points, si_to_unicycle, unicycle_step

#: the recording: file -> (dtype, shape after the time axis; "n" defenders, "m" intruders, "a" all robots)
RECORDING = {
    "poses": ("float64", ("a", 3)),  # get_poses() at step k, before its command: defenders then intruder robots
    "commands": ("float64", ("a", 2)),  # (v [m/s], w [rad/s]) sent with set_velocities at step k
    "controller": ("int8", ()),  # controller in use
    "expert_choice": ("int8", ()),  # F(p(k), e_act(k))
    "episode": ("int32", ()),
    "intruder_positions": ("float64", ("m", 2)),  # e(k) of the state machine
    "intruder_modes": ("int8", ("m",)),  # LOITER, ATTACK, RETREAT
    "z": ("float64", ("n", 2)),  # observed SI points of the team (sigma_z noise drawn as in lfo)
    "e_hat": ("float64", ("m", 2)),  # the imitator's view of the intruders
    "e_act": ("float64", ("m", 2)),  # the acting team's view (its policy and goal rules)
    "barrier": ("bool", (2,)),  # (barrier intervened, QP infeasible: safe stop)
}
#: attack events [attack, 5]: start step, intruder, end step (-1 open), outcome (lfo.world.intruders), episode
ATTACKS = "attacks"
#: rounding guard: certified wheel speeds are clipped to this fraction of the limit, so that rps's own
#: (differently rounded) wheel map never reads one as above the limit
WHEEL_GUARD = 1.0 - 1e-9


class Spec(NamedTuple):
    """What an exported experiment runs (its ``experiment.json``, with the params)."""

    policy: str  # "expert" or a learned policy's name
    purpose: int  # lfo.world.mission.DEMONSTRATION or EVALUATION: which seeds
    mission: int
    episodes: int
    max_steps: int  # the testbed's time limit, in steps


class NumpyMLP:
    """A trained Phi from its policy file (:func:`lfo.io.policy_file.read_policy`):
    standardise, hidden layers, logits (:func:`lfo.learning.serving.mlp_logits`, as
    :meth:`lfo.learning.imitator.MLPPolicy.logits`)."""

    name = "mlp"

    def __init__(self, policy):
        from ..learning.imitator import FeatureLayout
        self.mean, self.std, self.layers = policy.mean, policy.std, list(policy.layers)
        self.activation = policy.meta["activation"]
        self.layout = FeatureLayout.from_dict(policy.meta["layout"], policy.meta["controllers"])

    def logits(self, X: np.ndarray) -> np.ndarray:
        from ..learning.serving import mlp_logits
        return mlp_logits(X, self.mean, self.std, self.layers, self.activation)

    def __call__(self, inp, rngs) -> np.ndarray:
        """A mission policy (lfo/world/policies.py): Phi(p, e_hat, previous), each team's row
        its own (1, F) product (as :class:`lfo.learning.imitator.MLPPolicy`)."""
        from ..learning.imitator import features
        X = features(self.layout, inp.p, inp.e_hat, inp.previous)
        return self.logits(X[:, None, :])[:, 0, :].argmax(-1)


def avatar_start(e0: np.ndarray, pose: np.ndarray, cfg, robot) -> np.ndarray:
    """Start poses [intruder, 3] of the intruder robots: SI point on e(0), heading to c_B,
    or else the nearest point (rings of 0.05 m, 24 bearings) whose SI point is at least
    safety_radius + 0.03 m from every robot placed before and whose centre is within the
    wall limits.  Deterministic (no random draw)."""
    d, R = robot.projection_distance, cfg.barrier.safety_radius + 0.03
    a, m = cfg.arena, cfg.barrier.wall_margin + 0.02
    placed = list(projected_points(pose, d))
    out = []
    bearings = 2 * np.pi * np.arange(24) / 24
    for q in e0:
        cands = [q] + [q + r * np.array([math.cos(b), math.sin(b)]) for r in np.arange(0.05, 1.5, 0.05)
                       for b in bearings]
        for c in cands:
            th = math.atan2(-c[1], -c[0])
            centre = c - d * np.array([math.cos(th), math.sin(th)])
            inside = a.x_min + m <= centre[0] <= a.x_max - m and a.y_min + m <= centre[1] <= a.y_max - m
            if inside and all(np.hypot(*(c - o)) >= R for o in placed):
                placed.append(c)
                out.append((centre[0], centre[1], th))
                break
        else:
            raise ValueError("no free start point for an intruder robot")
    return np.array(out)


def make_robotarium(cls, n: int, initial: np.ndarray, show_figure: bool, real_time: bool):
    """``cls(...)`` with keyword arguments only (the Robotarium's current simulator takes
    nothing else); ``sim_in_real_time`` and ``skip_initialization=True`` only where the
    constructor takes them (the released rps has no ``skip_initialization``)."""
    params = inspect.signature(cls.__init__).parameters
    anything = any(p.kind == p.VAR_KEYWORD for p in params.values())
    kw: dict[str, Any] = {"number_of_robots": int(n), "show_figure": bool(show_figure),
                          "initial_conditions": np.ascontiguousarray(initial, dtype=float)}
    if anything or "sim_in_real_time" in params:
        kw["sim_in_real_time"] = bool(real_time)
    if anything or "skip_initialization" in params:
        kw["skip_initialization"] = True
    try:
        return cls(**kw)
    except TypeError as exc:
        if not show_figure:
            raise
        # the released rps (1.0) draws with matplotlib's old positional RegularPolygon
        # arguments, which matplotlib >= 3.10 refuses: run without its figure instead
        import sys
        print(f"main.py: rps cannot draw its figure with this matplotlib ({exc}); running without it "
              "(--no-figure)", file=sys.stderr)
        return cls(**{**kw, "show_figure": False})


def finish(r) -> None:
    """The end-of-script check: ``debug()`` (the current simulator) or
    ``call_at_scripts_end()`` (the released one)."""
    if callable(getattr(r, "debug", None)):
        r.debug()
    else:
        r.call_at_scripts_end()


def guard_wheels(vw: np.ndarray, robot, base_length: float) -> np.ndarray:
    """(v, w) [robot, 2] with each wheel speed (at ``base_length``) clipped to
    WHEEL_GUARD * wheel_speed_max: a no-op on certified commands but for rounding
    (and the QP tolerance)."""
    r, half = robot.wheel_radius, base_length / 2.0
    lim = WHEEL_GUARD * robot.wheel_speed_max
    right = np.clip((vw[:, 0] + half * vw[:, 1]) / r, -lim, lim)
    left = np.clip((vw[:, 0] - half * vw[:, 1]) / r, -lim, lim)
    return np.stack([r * (right + left) / 2.0, r * (right - left) / (2.0 * half)], -1)


class ModelRobotarium:
    """lfo's robot model behind rps's API (``get_poses``, ``set_velocities``, ``step``,
    ``call_at_scripts_end``): the dry run of an export (its length, before the
    testbed sees it) and the reference the rps runs are compared with."""

    def __init__(self, number_of_robots: int, show_figure: bool, initial_conditions: np.ndarray,
                 dt: float = 0.033, sim_in_real_time: bool = False):
        self.poses = np.array(initial_conditions, float)  # 3 x N
        self.velocities = np.zeros((2, number_of_robots))
        self.dt, self._iterations = dt, 0

    def get_poses(self) -> np.ndarray:
        return self.poses.copy()

    def set_velocities(self, ids, velocities) -> None:
        self.velocities = np.array(velocities, float)

    def step(self) -> None:
        self.poses = unicycle_step(self.poses.T, self.velocities.T, self.dt).T
        self._iterations += 1

    def call_at_scripts_end(self) -> None:
        pass


class RobotariumBackend:
    """The mission engine's backend (lfo/world/mission.py) on rps's API: the team and one
    robot per intruder, every robot's command through lfo's barrier certificate over all
    of them, then the near-identity map to (v, w); records what it sent."""

    def __init__(self, robotarium_cls, cfg, show_figure: bool, real_time: bool, max_steps: int):
        self.cls, self.cfg, self.show, self.real_time = robotarium_cls, cfg, show_figure, real_time
        self.n, self.m = cfg.team.n_robots, cfg.intruders.n_intruders
        self.robot = dataclasses.replace(cfg.robot, base_length=cfg.testbed.base_length)  # the wheel rows' robot
        self.poses = np.zeros((max_steps, self.n + self.m, 3))
        self.commands = np.zeros((max_steps, self.n + self.m, 2))
        self._x = None  # get_poses() of this step, fetched once

    def start(self, pose: np.ndarray, intruders) -> None:
        start = np.concatenate([pose, avatar_start(intruders.pos, pose, self.cfg, self.robot)])
        self.r = make_robotarium(self.cls, self.n + self.m, start.T, self.show, self.real_time)

    def _now(self) -> np.ndarray:
        if self._x is None:
            self._x = np.asarray(self.r.get_poses(), float).T.copy()  # [robot, 3]
        return self._x

    def team_pose(self) -> np.ndarray:
        return self._now()[:self.n]

    def step(self, u_nom: np.ndarray, intruders, k: int):
        cfg, x, n, d = self.cfg, self._now(), self.n, self.cfg.robot.projection_distance
        gap = intruders.pos - projected_points(x[n:], d)  # intruder robots: SI point to e(k)
        u_int = cfg.testbed.intruder_gain * gap
        norm = np.hypot(u_int[:, 0], u_int[:, 1])
        u_int *= np.minimum(1.0, cfg.controllers.si_speed_max / np.maximum(norm, 1e-300))[:, None]
        res = barrier_filter(np.concatenate([u_nom, u_int]), x, cfg.barrier, cfg.arena, self.robot)
        vw = guard_wheels(si_to_unicycle(res.u, x, d), self.robot, cfg.testbed.base_length)
        self.poses[k], self.commands[k] = x, vw
        self.r.set_velocities(np.arange(n + self.m), vw.T.copy())  # a copy: the released rps clips it in place
        self.r.step()
        self._x = None
        return StepOutcome(res.intervened, res.status != 0)

    def finish(self) -> None:
        finish(self.r)


def run_experiment(robotarium_cls, cfg, spec: Spec, policy=None, show_figure: bool = False,
                   real_time: bool = False, on_step: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Run the experiment on ``robotarium_cls`` (rps's Robotarium, or
    :class:`ModelRobotarium`) through the mission engine; returns the recording
    (``RECORDING`` arrays and ``attacks``).  ``policy``: a mission policy (None: the expert F)."""
    T = min(cfg.mission.max_steps, spec.max_steps)
    rs = mission_streams(cfg, spec.purpose, spec.mission)
    own_view = spec.purpose != EVALUATION and cfg.noise.imitator_view == "independent"
    backend = RobotariumBackend(robotarium_cls, cfg, show_figure, real_time, T)
    rec = run(cfg, rs, policy if policy is not None else Expert(cfg), backend, own_view=own_view, max_steps=T,
              episodes=spec.episodes, seed=(cfg.seed, spec.purpose, spec.mission), mission=spec.mission,
              on_step=on_step)
    k = len(rec.t)
    out = {"poses": backend.poses[:k].copy(), "commands": backend.commands[:k].copy(),
           "controller": rec.controller, "expert_choice": rec.expert_choice, "episode": rec.episode,
           "intruder_positions": rec.intruder_pos, "intruder_modes": rec.intruder_mode, "z": rec.z,
           "e_hat": rec.e_hat, "e_act": rec.e_act,
           "barrier": np.stack([rec.barrier_intervened, rec.qp_infeasible], -1)}
    out = {name: out[name].astype(dtype, copy=False) for name, (dtype, _) in RECORDING.items()}
    out[ATTACKS] = np.stack([rec.attack_start, rec.attack_intruder, rec.attack_end,
                             rec.attack_outcome.astype(np.int64), rec.attack_episode], -1).reshape(-1, 5)
    return out


def main(robotarium_cls, here: str, argv: list[str]) -> int:
    """An exported main.py's body: ``python main.py [--no-figure] [--fast] [--out DIR]``.
    Reads ``experiment.json`` (and ``policy.npz``) beside main.py, runs, saves the
    recording into DIR (default: the working directory, where the Robotarium keeps the
    files an experiment saves)."""
    from ..config import from_dict
    show, real_time, out = True, True, "."
    args = list(argv)
    while args:
        a = args.pop(0)
        if a == "--no-figure":
            show = False
        elif a == "--fast":
            real_time = False
        elif a == "--out" and args:
            out = args.pop(0)
        else:
            raise SystemExit(f"usage: python main.py [--no-figure] [--fast] [--out DIR] (got {a!r})")
    exp = read_experiment(here)
    cfg = from_dict(exp["params"], EXPERIMENT)
    spec = Spec(**exp["spec"])
    policy = None
    if spec.policy != "expert":  # the policy file, refused unless saved for these params and controllers
        from ..io.policy_file import read_policy
        from ..learning.imitator import layout_from_config
        layout = layout_from_config(cfg)
        policy = NumpyMLP(read_policy(os.path.join(here, POLICY), None, layout.controllers, layout.as_dict()))
        policy.name = spec.policy
    recording = run_experiment(robotarium_cls, cfg, spec, policy, show, real_time)
    meta = {"format": exp["format"], "spec": spec._asdict(), "steps": int(len(recording["controller"])),
            "lfo_version": exp["lfo_version"], "origin": "robotarium", "simulator": robotarium_cls.__module__,
            "params": exp["params"]}
    save_recording(out, recording, meta)
    return 0
