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
from .expert import Expert, expert_indices, expert_policy
from .policies import Policy, PolicyInput
from .robot import (CERTIFY_TOL, QP_INFEASIBLE, BarrierWork, _barrier_filter_compiled, _drive_constants, barrier_filter,
                    barrier_filter_batch, drive, projected_points)

try:  # the engine's compiled kernels (numba); the Robotarium runtime carries no such module
    from . import kernels as _kernels
except ImportError:  # pragma: no cover - numba absent, or the exported runtime: numpy
    _kernels = None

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
    SI points ``p``, and the whole step dropped with probability dropout_rate (the mission
    engine never drops a mission's first frame: the IMM starts from it)."""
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
    """Where one team is: a testbed (the Robotarium runtime's backend,
    lfo/testbed/runtime.py) or any single-team robot model; :func:`run` drives it."""

    def start(self, pose: np.ndarray, intruders: intr.IntruderState) -> None:
        """Place the team at ``pose`` [robot, 3] (and whatever else the backend moves)."""

    def team_pose(self) -> np.ndarray:
        """The team's poses [robot, 3] now, before this step's command."""

    def step(self, u_nom: np.ndarray, intruders: intr.IntruderState, k: int) -> StepOutcome:
        """Filter the team's nominal SI command ``u_nom`` [robot, 2] and move one step."""

    def finish(self) -> None:
        """After the last step."""


class BatchBackend(Protocol):
    """Where a batch of teams is (:class:`ModelBackend`: lfo's robot model).  ``rows`` are
    the batch slots (0..B-1, in :func:`run_batch`'s mission order) of the missions still
    running, in increasing order; every array has their axis first."""

    def start(self, pose: np.ndarray, intruders: intr.IntruderState) -> None:
        """Place the teams at ``pose`` [mission, robot, 3]."""

    def team_pose(self, rows: np.ndarray) -> np.ndarray:
        """The poses [row, robot, 3] of those teams now."""

    def step(self, u_nom: np.ndarray, intruders: intr.IntruderState, k: int,
             rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filter the nominal commands [row, robot, 2] and move one step; returns (barrier
        intervened [row], QP infeasible [row])."""

    def finish(self) -> None:
        """After the last step."""


class _Draws:
    """Each mission's per-step noise streams drawn ahead in blocks (one call per stream
    per block instead of one per step).  A stream feeds nothing else, and numpy's
    Generator gives the same values for one draw of K x shape as for K draws of shape
    (tested), so the values are the step-by-step ones.  A block is drawn only for the
    missions still running when it starts (a finished mission's streams feed nothing
    more); the other slots of the block hold zeros."""

    BLOCK = 256

    def __init__(self, streams: list[dict[str, np.random.Generator]], spec: dict[str, tuple]):
        self.streams, self.spec, self.start, self.blocks = streams, spec, 0, {}
        B = len(streams)
        for name, (kind, shape, scale) in spec.items():
            self.blocks[name] = np.zeros((self.BLOCK, B) + (shape if kind == "normal" else ()))
        self._fill(0, np.arange(B))

    def _fill(self, k: int, rows: np.ndarray) -> None:
        self.start = k
        streams, everyone = self.streams, len(rows) == len(self.streams)
        for name, (kind, shape, scale) in self.spec.items():
            if kind == "normal":
                drawn = [streams[b][name].normal(0.0, scale, (self.BLOCK,) + shape) for b in rows.tolist()]
            else:
                drawn = [streams[b][name].random(self.BLOCK) for b in rows.tolist()]
            block = self.blocks[name]
            if everyone:
                block[:] = np.stack(drawn, 1)
            else:
                block[:, rows] = np.stack(drawn, 1)

    def at(self, name: str, k: int, rows: np.ndarray, all_rows: bool) -> np.ndarray:
        """Step k's draw of stream ``name`` for the missions ``rows`` (the missions running
        at step k: steps come in order and a mission never comes back)."""
        block = self.step(name, k, rows)
        return block if all_rows else block[rows]

    def step(self, name: str, k: int, rows: np.ndarray) -> np.ndarray:
        """Step k's draw of stream ``name`` for every slot [mission, ...] (steps in order;
        ``rows`` the missions running at step k, whose slots hold their draws)."""
        if k - self.start >= self.BLOCK:
            self._fill(k, rows)
        return self.blocks[name][k - self.start]


class ModelBackend:
    """lfo's robot model for a batch of teams: the barrier QP over each team (the row check
    vectorised over the teams, quadprog only where a row is violated), unicycles with
    wheel limits, the injected process noise v(k) (``noise.process_std``, each mission's
    ``process`` stream, drawn ahead by the engine's :class:`_Draws`).  The poses of the
    missions still running are kept together (gathered again only when ``rows`` changes)."""

    def __init__(self, world: World, process: list[np.random.Generator]):
        self.world, self.pose = world, None
        cfg = world.cfg
        self._noise = (_Draws([{"process": g} for g in process],
                              {"process": ("normal", (cfg.team.n_robots, 2), cfg.noise.process_std)})
                       if cfg.noise.process_std > 0 else None)
        self._rows, self._live, self._work = None, None, None

    def start(self, pose: np.ndarray, intruders: intr.IntruderState) -> None:
        self.pose = pose.copy()
        self._rows, self._live, self._work = None, None, None  # the buffers sized for this batch

    def _sync(self, rows: np.ndarray) -> np.ndarray:
        """The poses [row, robot, 3] of ``rows`` (the full array written back first when the
        rows change)."""
        if rows is not self._rows:
            self._write_back()
            self._rows = rows
            self._live = self.pose if len(rows) == len(self.pose) else self.pose[rows]
        return self._live

    def _write_back(self) -> None:
        if self._rows is not None:
            if len(self._rows) == len(self.pose):
                self.pose = self._live
            else:
                self.pose[self._rows] = self._live

    def team_pose(self, rows: np.ndarray) -> np.ndarray:
        return self._sync(rows)

    def step(self, u_nom: np.ndarray, intruders: intr.IntruderState, k: int,
             rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg, world = self.world.cfg, self.world
        everyone = len(rows) == len(self.pose)
        pose = self._sync(rows)
        if world.barrier is barrier_filter and _kernels is not None and _kernels.enabled():
            if self._work is None:  # the kernels' constants and buffers, once per batch
                self._work = (BarrierWork(len(self.pose), pose.shape[1], cfg.barrier, cfg.arena, cfg.robot),
                              _drive_constants(cfg.robot))
            work, consts = self._work
            res = _barrier_filter_compiled(u_nom, pose, cfg.barrier, cfg.arena, cfg.robot, CERTIFY_TOL, work)
            new = np.empty(pose.shape)
            if self._noise is not None:
                _kernels.drive_noisy(pose, res.u, consts, self._noise.step("process", k, rows), rows, new)
            else:
                _kernels.drive(pose, res.u, consts, new)
            self._live = new
            return res.intervened, res.infeasible
        if world.barrier is barrier_filter:
            res = barrier_filter_batch(u_nom, pose, cfg.barrier, cfg.arena, cfg.robot)
            u, intervened, infeasible = res.u, res.intervened, res.infeasible
        else:  # a barrier given for one team (e.g. a benchmark's reference solver): team by team
            out = [world.barrier(u_nom[t], pose[t], cfg.barrier, cfg.arena, cfg.robot) for t in range(len(pose))]
            u = np.stack([o.u for o in out])
            intervened = np.array([o.intervened for o in out], bool)
            infeasible = np.array([o.status == QP_INFEASIBLE for o in out], bool)
        new = drive(pose, u, cfg.robot)
        if self._noise is not None:
            new[..., :2] += self._noise.at("process", k, rows, everyone)
        self._live = new
        return intervened, infeasible

    def finish(self) -> None:
        self._write_back()
        self._rows = None


class _OneTeam:
    """A single-team :class:`Backend` seen as a batch of one."""

    def __init__(self, backend: Backend):
        self.backend = backend

    def start(self, pose: np.ndarray, intruders: intr.IntruderState) -> None:
        self.backend.start(pose[0], intr.IntruderState(*(a[0] for a in intruders)))

    def team_pose(self, rows: np.ndarray) -> np.ndarray:
        return self.backend.team_pose()[None]

    def step(self, u_nom, intruders, k, rows):
        out = self.backend.step(u_nom[0], intr.IntruderState(*(a[0] for a in intruders)), k)
        return np.array([out.intervened]), np.array([out.infeasible])

    def finish(self) -> None:
        self.backend.finish()


class _RowStreams:
    """``streams[rows[i]]`` at index i, looked up only when asked (the intruders draw a
    waypoint on few steps; building the list every step cost more)."""

    def __init__(self, streams: list, rows: np.ndarray):
        self.streams, self.rows = streams, rows

    def __getitem__(self, i: int):
        return self.streams[int(self.rows[i])]

    def __len__(self) -> int:
        return len(self.rows)


class _Recorder:
    """Per-step arrays of a batch, written into [block, slot, ...] buffers and handed to each
    mission's lists block by block (one copy per block, not per step and mission).  Step t's
    values of the missions running (``rows``) go to slots 0..len(rows)-1, in order (a slice,
    not a scatter); the rows in force from each step on are kept as segments, and a flush
    hands each mission its columns segment by segment."""

    BLOCK = 512

    def __init__(self, B: int, fields: dict[str, tuple]):
        self.B, self.fields, self.k0 = B, fields, 0
        self.buf = {f: np.zeros((self.BLOCK, B) + shape, dtype) for f, (dtype, shape) in fields.items()}
        self.parts = {f: [[] for _ in range(B)] for f in fields}
        self.segments: list[tuple[int, np.ndarray]] = []  # (first step of the block, rows) in step order
        self._rows = None

    def put(self, k: int, rows: np.ndarray, **values) -> None:
        """Step k's ``values`` of the missions ``rows`` (rows changes only as missions leave:
        a new array, a new segment)."""
        t = k - self.k0
        if rows is not self._rows:
            self.segments.append((t, rows))
            self._rows = rows
        n = len(rows)
        buf = self.buf
        for f, v in values.items():
            buf[f][t, :n] = v

    def flush(self, k: int) -> None:
        """Hand steps k0..k-1 to the missions."""
        end = k - self.k0
        bounds = [s[0] for s in self.segments[1:]] + [end]
        for (t0, rows), t1 in zip(self.segments, bounds):
            if t1 > t0:
                for i, b in enumerate(rows.tolist()):
                    for f in self.fields:
                        self.parts[f][b].append(self.buf[f][t0:t1, i].copy())
        self.segments, self._rows, self.k0 = [], None, k

    def mission(self, b: int, f: str) -> np.ndarray:
        """Mission b's whole array of field f (its blocks released: asked for once)."""
        dtype, shape = self.fields[f]
        parts, self.parts[f][b] = self.parts[f][b], []
        return np.concatenate(parts) if parts else np.zeros((0,) + shape, dtype)


def run(cfg: Config, rs: dict[str, np.random.Generator], policy: Policy, backend: Backend, *,
        own_view: bool, max_steps: int, episodes: int | None, seed: tuple = (), mission: int = 0,
        library: Library | None = None, on_step: Callable[[int], None] | None = None) -> MissionRecord:
    """One mission on a single-team ``backend`` (a Robotarium experiment, a test's robot
    model): :func:`run_batch` with a batch of one.  ``on_step(n)`` after each step with the
    mission-steps it advanced (1 here; before issue 25 it was passed the step count k)."""
    return run_batch(cfg, [rs], policy, _OneTeam(backend), own_view=own_view, max_steps=max_steps,
                     episodes=episodes, seeds=[seed], missions=[mission], library=library,
                     on_step=on_step)[0]


def run_batch(cfg: Config, streams: list[dict[str, np.random.Generator]], policy: Policy,
              backend: BatchBackend, *, own_view: bool, max_steps: int, episodes: int | None,
              seeds: list[tuple] | None = None, missions: list[int] | None = None,
              library: Library | None = None, on_step: Callable[[int], None] | None = None
              ) -> list[MissionRecord]:
    """The mission engine: one loop for every mission lfo runs (demonstration, evaluation,
    the fig. 4 validation, a Robotarium experiment), stepping a batch of missions at once
    (``streams``: each mission's random streams, :func:`mission_streams`).

    Step k of each mission, in order: the intruders' step k - 1 on the team's centres now;
    an attack initiation if one is due (the mission ends at the (episodes + 1)-th;
    ``episodes`` None: no attacks); observe; F's choice and the policy's controller; the
    nominal command sat(f_j(p; e_act)); the backend filters and moves the team.  After the
    last step (the step cap) the intruders take their step on the final centres.

    Every operation is either vectorised over the missions with the one-mission
    arithmetic, element by element, or done per mission on its own streams, so a
    mission's record does not depend on the batch it runs in (tested bit for bit).
    Finished missions leave the batch.  ``on_step(steps)`` after each step, with the
    number of mission-steps it advanced."""
    if _kernels is None:
        return _run_batch(cfg, streams, policy, backend, own_view, max_steps, episodes, seeds, missions, library,
                          on_step)
    with _kernels.pinned():  # $LFO_ENGINE_KERNEL read once for the whole run
        return _run_batch(cfg, streams, policy, backend, own_view, max_steps, episodes, seeds, missions, library,
                          on_step)


def _run_batch(cfg, streams, policy, backend, own_view, max_steps, episodes, seeds, missions, library, on_step):
    """:func:`run_batch`'s loop."""
    library = library or Library.from_config(cfg)
    B = len(streams)
    seeds = seeds if seeds is not None else [()] * B
    missions = missions if missions is not None else list(range(B))
    n, m_int = cfg.team.n_robots, cfg.intruders.n_intruders
    dt, d, T = cfg.robot.dt, cfg.robot.projection_distance, max_steps
    expert_index = expert_indices(cfg)
    policy_is_f = type(policy) is Expert and (policy.cfg is cfg or policy.cfg == cfg)
    view_constants = np.array([d, 1.0 if own_view else 0.0])  # the observation kernel's (d, own_view)
    nz = cfg.noise
    compiled = _kernels is not None and _kernels.enabled()  # the kernels' paths, at any batch size

    starts = [(initial_poses(rs["init"], cfg), intr.init_intruders(rs["init"], cfg)) for rs in streams]
    state = intr.IntruderState(*(np.stack([s[1][f] for s in starts]) for f in range(3)))
    backend.start(np.stack([s[0] for s in starts]), state)

    spec = {"z": ("normal", (n, 2), nz.sigma_z), "e": ("normal", (m_int, 2), nz.sigma_e)}
    if own_view:
        spec["e_imitator"] = ("normal", (m_int, 2), nz.sigma_e)
    if nz.dropout_rate > 0:
        spec["dropout"] = ("uniform", (), None)
    draws = _Draws(streams, spec)
    rec = _Recorder(B, {"pose": (float, (n, 3)), "controller": (np.int8, ()), "expert": (np.int8, ()),
                        "e": (float, (m_int, 2)), "mode": (np.int8, (m_int,)), "z": (float, (n, 2)),
                        "e_hat": (float, (m_int, 2)), "e_act": (float, (m_int, 2)), "episode": (np.int32, ()),
                        "intervened": (bool, ()), "infeasible": (bool, ())})
    open_attack: list[dict[int, int]] = [{} for _ in range(B)]  # intruder -> attack index
    attacks: list[list[list[int]]] = [[] for _ in range(B)]  # [start, intruder, end, outcome, episode]
    waypoints = [rs["waypoints"] for rs in streams]
    policy_rngs = [rs["policy"] for rs in streams]

    rows = np.arange(B)  # the missions still running
    row_waypoints = _RowStreams(waypoints, rows)  # their waypoint streams
    event_step = np.array([intr.next_initiation(rs["attack_times"], 0.0, cfg) if episodes is not None else T
                           for rs in streams], np.int64)
    initiations = np.zeros(B, np.int64)
    previous = np.full(B, -1, np.int64)
    next_due = int(event_step.min()) if B else T  # the first step at which some running mission's event is due
    episode = np.zeros(B, np.int64)  # the running missions' episodes (changed only where events are due)

    def intruder_step(k: int) -> None:  # the intruders' step k - 1, on the team's centres now
        nonlocal state
        state, events = intr.step_intruders_batch(state, backend.team_pose(rows)[..., :2], cfg, row_waypoints)
        for i, w, outcome in events:
            a = attacks[rows[i]][open_attack[rows[i]].pop(w)]
            a[2], a[3] = k, outcome

    k = 0
    while k < T and len(rows):
        if k > 0:
            intruder_step(k)
        due = np.flatnonzero(k >= event_step[rows]) if k >= next_due else ()
        if len(due):  # attack initiations (thinned if nobody is loitering)
            keep = np.ones(len(rows), bool)
            mode, pos, target = state.mode.copy(), state.pos, state.target
            for i in due.tolist():
                b = int(rows[i])
                event_step[b] = intr.next_initiation(streams[b]["attack_times"], k * dt, cfg)
                if not np.any(mode[i] == intr.LOITER):
                    continue
                if initiations[b] == episodes:
                    keep[i] = False
                    continue
                one, which = intr.initiate_attack(intr.IntruderState(pos[i], mode[i], target[i]),
                                                  streams[b]["attack_choice"])
                mode[i] = one.mode
                initiations[b] += 1
                for w in which.tolist():
                    open_attack[b][w] = len(attacks[b])
                    attacks[b].append([k, w, -1, intr.CENSORED, int(initiations[b]) - 1])
            state = intr.IntruderState(pos, mode, target)
            if not keep.all():  # finished missions leave the batch
                rows = rows[keep]
                row_waypoints = _RowStreams(waypoints, rows)
                state = intr.IntruderState(*(a[keep] for a in state))
                if not len(rows):
                    break
            next_due = int(event_step[rows].min())
            episode = np.maximum(initiations[rows] - 1, 0)
        everyone = len(rows) == B
        pose = backend.team_pose(rows)
        if compiled:  # the same sums, one kernel
            p, z, e_act = np.empty((len(rows), n, 2)), np.empty((len(rows), n, 2)), np.empty(state.pos.shape)
            e_hat = np.empty(state.pos.shape) if own_view else e_act
            noise_e = draws.step("e", k, rows)
            _kernels.observe(np.ascontiguousarray(pose, float), state.pos, noise_e,
                             draws.step("e_imitator", k, rows) if own_view else noise_e, draws.step("z", k, rows), rows,
                             view_constants, p, e_act, e_hat, z)
        else:
            p = projected_points(pose, d)
            e_act = state.pos + draws.at("e", k, rows, everyone)
            e_hat = state.pos + draws.at("e_imitator", k, rows, everyone) if own_view else e_act
            z = p + draws.at("z", k, rows, everyone)
        if nz.dropout_rate > 0 and k > 0:  # a mission's first frame is always seen (it starts the IMM)
            z[draws.at("dropout", k, rows, everyone) < nz.dropout_rate] = np.nan
        choice = expert_policy(p, e_act, cfg, expert_index)
        if policy_is_f:  # the policy is F on the acting team's view: its choice is F's (a library index)
            j = choice
        else:
            j = np.asarray(policy(PolicyInput(k, p, e_act, previous[rows], rows),
                                  [policy_rngs[b] for b in rows.tolist()] if not everyone else policy_rngs))
        if not policy_is_f and (j.shape != rows.shape or not ((j >= 0) & (j < len(library))).all()):
            raise ValueError(f"policy {policy.name!r} returned controllers {j!r} at step {k} for "
                             f"{len(rows)} missions (the library has {len(library)})")
        if len(rows) == 1 and not compiled:  # one team: the controllers' one-state paths
            u_nom = library.saturated(int(j[0]), p[0], e_act[0])[None]
        else:  # one call per controller over its teams (the built-in formations: one kernel)
            u_nom = library.saturated_batch(j, p, e_act)
        rec.put(k, rows, pose=pose, controller=j, expert=choice, e=state.pos, mode=state.mode,
                z=z, e_hat=e_hat, e_act=e_act, episode=episode)
        intervened, infeasible = backend.step(u_nom, state, k, rows)
        rec.put(k, rows, intervened=intervened, infeasible=infeasible)
        if not policy_is_f:  # (F's runs never read it)
            previous[rows] = j
        k += 1
        if k - rec.k0 == rec.BLOCK:
            rec.flush(k)
        if on_step is not None:
            on_step(len(rows))
    if k == T and T > 0 and len(rows):  # ended by the step cap: the intruders' last step
        intruder_step(k)
    rec.flush(k)
    backend.finish()

    out = []
    for b in range(B):
        a = np.array(attacks[b], np.int64).reshape(-1, 5)
        controller = rec.mission(b, "controller")
        out.append(MissionRecord(
            mission=missions[b], seed=seeds[b], t=np.arange(len(controller)) * dt,
            episode=rec.mission(b, "episode"), pose=rec.mission(b, "pose"), controller=controller,
            expert_choice=rec.mission(b, "expert"), intruder_pos=rec.mission(b, "e"),
            intruder_mode=rec.mission(b, "mode"), z=rec.mission(b, "z"), e_hat=rec.mission(b, "e_hat"),
            e_act=rec.mission(b, "e_act"), barrier_intervened=rec.mission(b, "intervened"),
            qp_infeasible=rec.mission(b, "infeasible"),
            attack_start=a[:, 0].copy(), attack_intruder=a[:, 1].copy(), attack_end=a[:, 2].copy(),
            attack_outcome=a[:, 3].astype(np.int8), attack_episode=a[:, 4].copy()))
    return out


def run_mission(cfg: Config, mission: int, policy: Policy, purpose: int = DEMONSTRATION,
                world: World | None = None, on_step: Callable[[int], None] | None = None
                ) -> MissionRecord:
    """Simulate one mission of ``cfg.mission.episodes_per_mission`` episodes under
    ``policy`` on lfo's robot model."""
    return run_missions(cfg, [mission], policy, purpose, world, on_step)[0]


def run_missions(cfg: Config, missions: list[int], policy: Policy, purpose: int = DEMONSTRATION,
                 world: World | None = None, on_step: Callable[[int], None] | None = None
                 ) -> list[MissionRecord]:
    """Simulate ``missions`` as one batch (:func:`run_batch`) under ``policy`` on lfo's
    robot model; each record is the one :func:`run_mission` gives for that mission alone."""
    world = world or World(cfg)
    streams = [mission_streams(cfg, purpose, m) for m in missions]
    own_view = purpose != EVALUATION and cfg.noise.imitator_view == "independent"
    return run_batch(cfg, streams, policy, ModelBackend(world, [rs["process"] for rs in streams]),
                     own_view=own_view, max_steps=cfg.mission.max_steps,
                     episodes=cfg.mission.episodes_per_mission,
                     seeds=[(cfg.seed, purpose, m) for m in missions], missions=list(missions),
                     library=world.library, on_step=on_step)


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
