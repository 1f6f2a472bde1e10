"""The mission runner: one continuous simulation of consecutive episodes.

A *mission* steps the defenders (unicycles with barrier certificates) and the
intruders under any policy callable.  An *attack* is one intruder's switch to
ATTACK; an *attack initiation* (a Poisson instant at which a uniformly random
number of the loitering intruders attack) starts a new *episode*.  Episode 0
also holds the prelude before the first initiation; a mission of E episodes
ends just before its (E+1)-th initiation (or at ``mission.max_steps``).  Attacks
still open at the end are *censored*.

Step k, in order: observe, select the controller j(k) = policy(p(k), e_act(k)),
nominal u = sat(f_j(p; e_act)), barrier QP, SI -> unicycle, wheel saturation, Euler
step, process noise v(k); then the intruders move and attack outcomes are logged;
then attack initiations.

Two noisy views of the intruders (docs/design.md section 5):

* ``e_act(k) = e(k) + w_e``: the *acting* team's own view, what its policy and its
  controllers' goal rules act on (the expert in demonstrations, the policy under
  test in evaluation);
* ``e_hat(k)``: the imitator's observation, recorded with z(k) = p(k) + w_x for
  learning.  In demonstrations it is an independent draw of the same noise
  (``noise.imitator_view: independent``) or the expert's very draw (``shared``, an
  ablation).  In evaluation the acting team *is* the imitator: e_hat = e_act.

Random streams come from ``SeedSequence(cfg.seed, spawn_key=(purpose, mission))``
split by use, so mission m's result does not depend on which other missions run
or in what order, and every policy meets the same attack instants (common random
numbers).
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Protocol

import numpy as np

from . import intruders as intr
from ..config import Config
from .controllers import Library, names
from ..errors import LfoError
from .expert import expert_indices, expert_policy
from .policies import Policy, PolicyInput
from .robot import QP_INFEASIBLE, barrier_filter, drive, projected_points

#: spawn_key purposes: demonstration data, closed-loop evaluation, IMM validation.
DEMONSTRATION, EVALUATION, IMM_VALIDATION = 0, 1, 2
#: appended, never reordered: stream i is child i of the mission's SeedSequence
_STREAMS = ("init", "attack_times", "attack_choice", "waypoints", "process", "z", "e", "dropout",
            "policy", "e_imitator")


class MissionRecord(NamedTuple):
    """Per-step arrays of one mission; axis names in brackets (T steps)."""

    mission: int
    seed: tuple  # (entropy, purpose, mission)
    t: np.ndarray  # [time] s
    episode: np.ndarray  # [time] int32
    pose: np.ndarray  # [time, robot, 3] true (x, y, theta) before step k
    controller: np.ndarray  # [time] int8, controller in use
    expert_choice: np.ndarray  # [time] int8, F(p(k), e_act(k)) in the same state
    intruder_pos: np.ndarray  # [time, intruder, 2] true e(k)
    intruder_mode: np.ndarray  # [time, intruder] int8
    z: np.ndarray  # [time, robot, 2] observed SI points (NaN rows: dropped frames)
    e_hat: np.ndarray  # [time, intruder, 2] the imitator's observation of the intruders
    e_act: np.ndarray  # [time, intruder, 2] the acting team's view (policy and goal rules)
    barrier_intervened: np.ndarray  # [time] bool
    qp_infeasible: np.ndarray  # [time] bool
    attack_start: np.ndarray  # [attack] step of initiation
    attack_intruder: np.ndarray  # [attack]
    attack_end: np.ndarray  # [attack] step of outcome, -1 if censored
    attack_outcome: np.ndarray  # [attack] THWARTED, BREACHED or CENSORED
    attack_episode: np.ndarray  # [attack]


def mission_streams(cfg: Config, purpose: int, mission: int) -> dict[str, np.random.Generator]:
    ss = np.random.SeedSequence(cfg.seed, spawn_key=(purpose, mission))
    return {name: np.random.default_rng(child) for name, child in zip(_STREAMS, ss.spawn(len(_STREAMS)))}


def initial_poses(rng: np.random.Generator, cfg: Config, n: int | None = None,
                  spread: float = 0.75, min_sep: float = 0.35) -> np.ndarray:
    """Random robot poses [robot, 3]: centres uniform in the central part of the arena
    (``spread`` of each half-width), pairwise at least ``min_sep`` apart."""
    n = cfg.team.n_robots if n is None else n
    a = cfg.arena
    cx, cy = (a.x_min + a.x_max) / 2, (a.y_min + a.y_max) / 2
    hx, hy = spread * (a.x_max - a.x_min) / 2, spread * (a.y_max - a.y_min) / 2
    for _ in range(10000):
        xy = np.stack([rng.uniform(cx - hx, cx + hx, n), rng.uniform(cy - hy, cy + hy, n)], -1)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(n) * 1e9
        if d.min() >= min_sep:
            return np.concatenate([xy, rng.uniform(-np.pi, np.pi, (n, 1))], axis=1)
    raise LfoError(f"team.n_robots = {n}: could not place the robots apart: arena too small for the team")


class Observation(NamedTuple):
    """What one step shows: the expert's and the imitator's view of the intruders, and
    the noisy SI points the IMM observes (NaN on a dropped-out step)."""

    e_act: np.ndarray  # [intruder, 2] the intruders as F sees them (and acts on)
    e_hat: np.ndarray  # [intruder, 2] as the imitator sees them (e_act when shared)
    z: np.ndarray  # [robot, 2] noisy SI points


def observe(state: intr.IntruderState, p: np.ndarray, rs: dict[str, np.random.Generator], cfg: Config,
            own_view: bool) -> Observation:
    """The observation model of one step (docs/design.md section 5): sigma_e on the intruders
    (a second independent draw for the imitator if ``own_view``), sigma_z on the team's
    SI points ``p``, and the whole step dropped with probability dropout_rate."""
    nz = cfg.noise
    e_act = state.pos + rs["e"].normal(0.0, nz.sigma_e, state.pos.shape)
    e_hat = state.pos + rs["e_imitator"].normal(0.0, nz.sigma_e, state.pos.shape) if own_view else e_act
    z = p + rs["z"].normal(0.0, nz.sigma_z, p.shape)
    if nz.dropout_rate > 0 and rs["dropout"].random() < nz.dropout_rate:
        z[:] = np.nan
    return Observation(e_act, e_hat, z)


class World:
    """Everything constant across the steps of a mission, built once from the config."""

    def __init__(self, cfg: Config, barrier: Callable = barrier_filter):
        self.cfg = cfg
        self.library = Library.from_config(cfg)
        self.barrier = barrier  # (u_nom, pose, barrier, arena, robot) -> BarrierResult

    def move(self, pose: np.ndarray, u_nom: np.ndarray):
        """The robot model's step under the nominal SI command ``u_nom``: the barrier QP, then
        the unicycles with their wheel limits; returns (new pose, barrier result)."""
        cfg = self.cfg
        res = self.barrier(u_nom, pose, cfg.barrier, cfg.arena, cfg.robot)
        return drive(pose, res.u, cfg.robot), res

    def team_step(self, pose: np.ndarray, j: int, e_hat: np.ndarray, p: np.ndarray | None = None):
        """One step of the defenders under controller j, no process noise (the controllers'
        convergence tests): returns (new pose, barrier result).  ``p`` may pass the SI
        points of ``pose`` when the caller has them."""
        p = projected_points(pose, self.cfg.robot.projection_distance) if p is None else p
        return self.move(pose, self.library.saturated(j, p, e_hat))


class StepOutcome(NamedTuple):
    intervened: bool  # the barrier changed the nominal command
    infeasible: bool  # the barrier QP had no solution (the team stopped safely)


class Backend(Protocol):
    """Where the robots are: lfo's own robot model (:class:`ModelBackend`) or a testbed
    (the Robotarium runtime's backend, lfo/testbed/runtime.py)."""

    def start(self, pose: np.ndarray, intruders: intr.IntruderState) -> None:
        """Place the team at ``pose`` [robot, 3] (and whatever else the backend moves)."""

    def team_pose(self) -> np.ndarray:
        """The team's poses [robot, 3] now, before this step's command."""

    def step(self, u_nom: np.ndarray, intruders: intr.IntruderState, k: int) -> StepOutcome:
        """Filter the team's nominal SI command ``u_nom`` [robot, 2] and move one step."""

    def finish(self) -> None:
        """After the last step."""


class ModelBackend:
    """lfo's robot model: the barrier QP over the team, unicycles with wheel limits, the
    injected process noise v(k) (``noise.process_std``, the ``process`` stream)."""

    def __init__(self, world: World, process: np.random.Generator):
        self.world, self.process, self.pose = world, process, None

    def start(self, pose: np.ndarray, intruders: intr.IntruderState) -> None:
        self.pose = pose

    def team_pose(self) -> np.ndarray:
        return self.pose

    def step(self, u_nom: np.ndarray, intruders: intr.IntruderState, k: int) -> StepOutcome:
        cfg = self.world.cfg
        self.pose, res = self.world.move(self.pose, u_nom)
        if cfg.noise.process_std > 0:
            self.pose[:, :2] += self.process.normal(0.0, cfg.noise.process_std, (cfg.team.n_robots, 2))
        return StepOutcome(res.intervened, res.status == QP_INFEASIBLE)

    def finish(self) -> None:
        pass


def run(cfg: Config, rs: dict[str, np.random.Generator], policy: Policy, backend: Backend, *,
        own_view: bool, max_steps: int, episodes: int | None, seed: tuple = (), mission: int = 0,
        library: Library | None = None, on_step: Callable[[int], None] | None = None) -> MissionRecord:
    """The mission engine: one loop for every mission lfo runs (demonstration, evaluation,
    the fig. 4 validation, a Robotarium experiment).

    Step k, in order: the intruders' step k - 1 on the team's centres now; an attack
    initiation if one is due (the mission ends at the (episodes + 1)-th; ``episodes``
    None: no attacks); observe; F's choice and the policy's controller; the nominal
    command sat(f_j(p; e_act)); the backend filters and moves the team.  After the last
    step the intruders take their step on the final centres."""
    library = library or Library.from_config(cfg)
    n, m_int = cfg.team.n_robots, cfg.intruders.n_intruders
    dt, d, T = cfg.robot.dt, cfg.robot.projection_distance, max_steps
    expert_index = expert_indices(cfg)

    pose = initial_poses(rs["init"], cfg)
    state = intr.init_intruders(rs["init"], cfg)
    backend.start(pose, state)

    rec_pose = np.empty((T, n, 3))
    rec_ctrl = np.empty(T, np.int8)
    rec_exp = np.empty(T, np.int8)
    rec_e = np.empty((T, m_int, 2))
    rec_mode = np.empty((T, m_int), np.int8)
    rec_z = np.empty((T, n, 2))
    rec_eh = np.empty((T, m_int, 2))
    rec_ea = np.empty((T, m_int, 2))
    rec_ep = np.empty(T, np.int32)
    rec_int = np.zeros(T, bool)
    rec_inf = np.zeros(T, bool)
    open_attack: dict[int, int] = {}  # intruder -> attack index
    a_start, a_int, a_end, a_out, a_ep = [], [], [], [], []

    def intruder_step(k: int) -> None:  # the intruders' step k - 1, on the team's centres now
        nonlocal state
        state, events = intr.step_intruders(state, backend.team_pose()[:, :2], cfg, rs["waypoints"])
        for w, outcome in events:
            idx = open_attack.pop(w)
            a_end[idx], a_out[idx] = k, outcome

    event_step = intr.next_initiation(rs["attack_times"], 0.0, cfg) if episodes is not None else T
    initiations = 0
    previous = -1
    k = 0
    while k < T:
        if k > 0:
            intruder_step(k)
        if k >= event_step:  # attack initiation (thinned if nobody is loitering)
            event_step = intr.next_initiation(rs["attack_times"], k * dt, cfg)
            if np.any(state.mode == intr.LOITER):
                if initiations == episodes:
                    break
                state, which = intr.initiate_attack(state, rs["attack_choice"])
                initiations += 1
                for w in which:
                    open_attack[int(w)] = len(a_start)
                    a_start.append(k)
                    a_int.append(int(w))
                    a_end.append(-1)
                    a_out.append(intr.CENSORED)
                    a_ep.append(initiations - 1)
        pose = backend.team_pose()
        p = projected_points(pose, d)
        e_act, e_hat, z = observe(state, p, rs, cfg, own_view)
        choice = int(expert_policy(p, e_act, cfg, expert_index))
        j = int(policy(PolicyInput(k, p, e_act, previous), rs["policy"]))
        if not 0 <= j < len(library):
            raise ValueError(f"policy {policy.name!r} returned controller {j} at step {k}")
        rec_pose[k], rec_ctrl[k], rec_e[k], rec_mode[k] = pose, j, state.pos, state.mode
        rec_exp[k] = choice
        rec_z[k], rec_eh[k], rec_ea[k], rec_ep[k] = z, e_hat, e_act, max(initiations - 1, 0)
        out = backend.step(library.saturated(j, p, e_act), state, k)
        rec_int[k], rec_inf[k] = out.intervened, out.infeasible
        previous = j
        k += 1
        if on_step is not None:
            on_step(k)
    if k == T and T > 0:  # ended by the step cap: the intruders' last step
        intruder_step(k)
    backend.finish()

    return MissionRecord(
        mission=mission, seed=seed, t=np.arange(k) * dt,
        episode=rec_ep[:k].copy(), pose=rec_pose[:k].copy(), controller=rec_ctrl[:k].copy(),
        expert_choice=rec_exp[:k].copy(), intruder_pos=rec_e[:k].copy(),
        intruder_mode=rec_mode[:k].copy(), z=rec_z[:k].copy(), e_hat=rec_eh[:k].copy(),
        e_act=rec_ea[:k].copy(),
        barrier_intervened=rec_int[:k].copy(), qp_infeasible=rec_inf[:k].copy(),
        attack_start=np.array(a_start, np.int64), attack_intruder=np.array(a_int, np.int64),
        attack_end=np.array(a_end, np.int64), attack_outcome=np.array(a_out, np.int8),
        attack_episode=np.array(a_ep, np.int64))


def run_mission(cfg: Config, mission: int, policy: Policy, purpose: int = DEMONSTRATION,
                world: World | None = None, on_step: Callable[[int], None] | None = None
                ) -> MissionRecord:
    """Simulate one mission of ``cfg.mission.episodes_per_mission`` episodes under
    ``policy`` on lfo's robot model."""
    world = world or World(cfg)
    rs = mission_streams(cfg, purpose, mission)
    own_view = purpose != EVALUATION and cfg.noise.imitator_view == "independent"
    return run(cfg, rs, policy, ModelBackend(world, rs["process"]), own_view=own_view,
               max_steps=cfg.mission.max_steps, episodes=cfg.mission.episodes_per_mission,
               seed=(cfg.seed, purpose, mission), mission=mission, library=world.library, on_step=on_step)


class MissionSummary(NamedTuple):
    steps: int
    episodes: int
    attacks: int
    thwarted: int
    breached: int
    censored: int
    collisions: int  # steps with some pair of robot centres closer than one diameter
    arena_exits: int  # steps with some robot body outside the arena
    min_separation: float  # m, smallest centre distance seen
    qp_infeasible: int
    controller_steps: np.ndarray  # [controller] steps spent in each controller
    controllers: tuple  # the library's names, in index order


def summarize(rec: MissionRecord, cfg: Config) -> MissionSummary:
    lib = names(cfg)
    xy = rec.pose[..., :2]
    n = xy.shape[1]
    ii, jj = np.triu_indices(n, 1)
    sep = np.linalg.norm(xy[:, ii] - xy[:, jj], axis=-1)  # [time, pair]
    a, rad = cfg.arena, cfg.robot.diameter / 2
    out = ((xy[..., 0] - rad < a.x_min) | (xy[..., 0] + rad > a.x_max)
           | (xy[..., 1] - rad < a.y_min) | (xy[..., 1] + rad > a.y_max)).any(axis=-1)
    o = rec.attack_outcome
    return MissionSummary(
        steps=len(rec.t), episodes=int(rec.episode.max() + 1) if len(rec.t) else 0,
        attacks=len(o), thwarted=int((o == intr.THWARTED).sum()),
        breached=int((o == intr.BREACHED).sum()), censored=int((o == intr.CENSORED).sum()),
        collisions=int((sep < cfg.robot.diameter).any(axis=-1).sum()),
        arena_exits=int(out.sum()), min_separation=float(sep.min()) if sep.size else np.inf,
        qp_infeasible=int(rec.qp_infeasible.sum()),
        controller_steps=np.bincount(rec.controller, minlength=len(lib)), controllers=lib)


def aggregate(summaries: list[MissionSummary]) -> dict[str, Any]:
    """Totals over missions: episodes, steps, attack outcomes, thwart rate (thwarted /
    decided attacks, censored apart), share of time per controller, safety counts."""
    decided = sum(x.attacks - x.censored for x in summaries)
    thwarted = sum(x.thwarted for x in summaries)
    steps = np.sum([x.controller_steps for x in summaries], axis=0)
    return {
        "episodes": sum(x.episodes for x in summaries), "steps": int(steps.sum()),
        "attacks": sum(x.attacks for x in summaries), "thwarted": thwarted,
        "breached": sum(x.breached for x in summaries), "censored": sum(x.censored for x in summaries),
        "thwart_rate": thwarted / decided if decided else float("nan"),
        "controller_share": {name: float(steps[j] / steps.sum()) for j, name in enumerate(summaries[0].controllers)},
        "collisions": sum(x.collisions for x in summaries), "arena_exits": sum(x.arena_exits for x in summaries),
        "qp_infeasible": sum(x.qp_infeasible for x in summaries),
        "min_separation": min(x.min_separation for x in summaries),
    }
