"""The controller library L (paper section III-B, docs/controllers.md), composed from
the params.

``controllers.library`` lists the controllers in index order (default: the paper's
five, :data:`CONTROLLERS`).  An entry is a built-in controller's name or the dotted
name of a module that defines ``CONTROLLER`` (a :class:`Controller` subclass); a
controller with a ``Params`` dataclass reads it from ``controllers.<name>``.  Everything
that depends on the controllers (the IMM bank, labels, tables, features, policies,
figures, MCAP channels, the scenario check) follows the library: a new controller is
one module plus params.
"""
from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from . import circle, cyclic_pursuit, leader_follower, star, wedge
from ...errors import LfoError
from .base import Controller, Formation, clip_norm

try:  # the engine's compiled kernels (numba); the Robotarium runtime carries no such module
    from .. import kernels as _kernels
except ImportError:  # pragma: no cover - numba absent, or the exported runtime: numpy
    _kernels = None

#: the built-in controllers, by name
BUILTIN: dict[str, type[Controller]] = {m.CONTROLLER.name: m.CONTROLLER
                                        for m in (cyclic_pursuit, leader_follower, circle, wedge, star)}
#: the default library (the paper's five), in index order
CONTROLLERS = ("cyclic_pursuit", "leader_follower", "circle", "wedge", "star")
CYCLIC_PURSUIT, LEADER_FOLLOWER, CIRCLE, WEDGE, STAR = range(5)
N_CONTROLLERS = len(CONTROLLERS)


class LibraryError(LfoError, ValueError):
    """A library entry cannot be resolved to a controller; the message names the entry."""


def resolve(entry: str) -> type[Controller]:
    """The controller class of a library entry: a built-in name, or the dotted name of a
    module importable from the environment or the working directory (the project's root,
    where DVC runs the stages)."""
    if entry in BUILTIN:
        return BUILTIN[entry]
    if "." not in entry:
        raise LibraryError(f"{entry!r} is neither a built-in controller ({', '.join(BUILTIN)}) "
                           f"nor a module's dotted name")
    import os
    import sys
    if os.getcwd() not in sys.path:  # the project's own modules (DVC runs stages from its root)
        sys.path.append(os.getcwd())
    try:
        module = importlib.import_module(entry)
    except ImportError as exc:
        raise LibraryError(f"cannot import {entry!r} (from the environment or the working directory "
                           f"{os.getcwd()}): {exc}") from exc
    cls = getattr(module, "CONTROLLER", None)
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise LibraryError(f"module {entry!r} defines no CONTROLLER (a Controller subclass)")
    return cls


def classes(cfg: Any) -> tuple[type[Controller], ...]:
    return tuple(resolve(e) for e in cfg.controllers.library)


def names(cfg: Any) -> tuple[str, ...]:
    """The library's controller names in index order."""
    return tuple(c.name for c in classes(cfg))


def labels(cfg: Any) -> dict[str, str]:
    """Controller name -> display label, in index order."""
    return {c.name: c.label for c in classes(cfg)}


class Library:
    """The library's controllers for one config, in index order; controller ``j`` by index."""

    def __init__(self, controllers: tuple[Controller, ...], si_speed_max: float):
        self.controllers = tuple(controllers)
        self.names = tuple(c.name for c in self.controllers)
        self.labels = {c.name: c.label for c in self.controllers}
        self.n, self.leader = self.controllers[0].n, self.controllers[0].leader
        self.si_speed_max = si_speed_max
        # formations sharing gains are evaluated as one stacked batch in bank()
        self._stacks = []
        by_gain: dict[tuple, list[int]] = {}
        for j, c in enumerate(self.controllers):
            if isinstance(c, Formation) and type(c).velocity is Formation.velocity \
                    and type(c).jacobian is Formation.jacobian:  # a formation with its own field: alone
                by_gain.setdefault((c.formation_gain, c.goal_gain), []).append(j)
        for (kf, kg), idx in by_gain.items():
            D = np.stack([self.controllers[j].delta for j in idx])
            sel = slice(idx[0], idx[-1] + 1) if idx == list(range(idx[0], idx[-1] + 1)) else idx
            self._stacks.append((idx, sel, kf, kg, np.stack([self.controllers[j].adjacency for j in idx]), D, D ** 2))
        stacked = {j for s in self._stacks for j in s[0]}
        self._single = [j for j in range(len(self.controllers)) if j not in stacked]
        self._spec = False  # saturated_batch's compiled-kernel arrays, built on first use

    @classmethod
    def from_config(cls, cfg: Any) -> "Library":
        built = []
        for entry in cfg.controllers.library:
            c = resolve(entry)
            built.append(c(cfg, cfg.controllers.section(c.name) if c.Params is not None else None))
        if len({c.name for c in built}) != len(built):
            raise LibraryError(f"controllers.library: a controller appears twice in {list(cfg.controllers.library)}")
        return cls(tuple(built), cfg.controllers.si_speed_max)

    def __len__(self) -> int:
        return len(self.controllers)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise LibraryError(f"controller {name!r} is not in the library {list(self.names)}") from None

    # --------------------------------------------------------------- one controller
    def goal(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """g_j(p, e): the point controller j steers its leader to, ``[..., 2]``."""
        return self.controllers[j].goal(p, e)

    def velocity(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """f_j(p; e): nominal SI velocities ``[..., robot, 2]`` (before sat and barriers)."""
        return self.controllers[j].velocity(p, e)

    def jacobian(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """d f_j / d p as ``[..., robot, 2, robot, 2]``."""
        return self.controllers[j].jacobian(p, e)

    def saturated(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """sat(f_j(p; e)): each robot's velocity norm clipped to si_speed_max."""
        return clip_norm(self.velocity(j, p, e), self.si_speed_max)

    def saturated_jacobian(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """d sat(f_j) / d p."""
        return self.saturated_with_jacobian(j, p, e)[1]

    def saturated_with_jacobian(self, j: int, p: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """sat(f_j) and its Jacobian in one pass."""
        return self._saturate(self.velocity(j, p, e), self.jacobian(j, p, e))

    def saturated_batch(self, j: np.ndarray, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """sat(f_j(p; e)) for a batch of teams, each running its own controller: ``j`` [team],
        ``p`` [team, robot, 2], ``e`` [team, intruder, 2] -> [team, robot, 2] (what the mission
        engine steps, docs/architecture.md).  The built-in formations as one compiled kernel
        (:func:`lfo.world.kernels.formation_fields`, the numpy arithmetic element by element),
        every other controller (and all of them without the kernels, ``$LFO_ENGINE_KERNEL=numpy``)
        by :meth:`saturated`, one call over the teams running it; bit for bit the same (tested)."""
        u = np.empty(p.shape)
        spec = self._compiled_spec()
        if spec is not None:
            rule, A, D2, kf, kg, consts = spec
            done = np.empty(len(j), bool)
            if not _kernels.formation_fields(np.ascontiguousarray(p, float), np.ascontiguousarray(e, float),
                                             np.ascontiguousarray(j, np.int64), rule, A, D2, kf, kg, consts, u, done):
                return u  # every team's field compiled
            left = np.flatnonzero(~done)
            for c in np.unique(j[left]).tolist():
                sel = left[j[left] == c]
                u[sel] = self.saturated(c, p[sel], e[sel])
            return u
        for c in np.unique(j).tolist():
            sel = j == c
            u[sel] = self.saturated(c, p[sel], e[sel])
        return u

    def _compiled_spec(self):
        """The arrays :func:`lfo.world.kernels.formation_fields` reads for this library (None:
        no kernels, or none of its controllers is a built-in formation)."""
        if _kernels is None or not _kernels.enabled():
            return None
        spec = self._spec
        if spec is False:  # not built yet
            rules = {circle.Circle: _kernels.CIRCLE_GOAL, leader_follower.LeaderFollower: _kernels.NEAREST_GOAL,
                     star.Star: _kernels.STAR_GOAL, wedge.Wedge: _kernels.WEDGE_GOAL}
            rule = np.array([rules.get(type(c), -1) for c in self.controllers], np.int64)
            posts = {(c.r_r, c.r_R, c.r_block) for c in self.controllers if type(c) in (star.Star, wedge.Wedge)}
            if (rule < 0).all() or len(posts) > 1:
                spec = None
            else:
                n, L = self.n, len(self.controllers)
                A, D2, kf, kg = np.zeros((L, n, n)), np.zeros((L, n, n)), np.zeros(L), np.zeros(L)
                for c, ctl in enumerate(self.controllers):
                    if rule[c] >= 0:
                        A[c], D2[c], kf[c], kg[c] = ctl.adjacency, ctl.delta2, ctl.formation_gain, ctl.goal_gain
                r_r, r_R, r_block = posts.pop() if posts else (0.0, 0.0, 0.0)
                spec = (rule, A, D2, kf, kg, np.array([self.leader, float(self.si_speed_max), float(r_r) ** 2,
                                                       float(r_R) ** 2, float(r_block)]))
            self._spec = spec
        return spec

    # ------------------------------------------------------------------- the bank
    def bank(self, p: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every mode at once, as the IMM needs it: mode j evaluated at ``p[..., j, :, :]``.

        p: [..., mode, robot, 2], e: [..., intruder, 2] -> sat(f_j) [..., mode, robot, 2]
        and d sat(f_j)/dp [..., mode, robot, 2, robot, 2].  The formations are computed as
        one stacked batch."""
        from .base import distance_jacobian, distance_velocity
        n = self.n
        u = np.empty(p.shape)
        J = np.empty(p.shape[:-2] + (n, 2, n, 2))
        l, eye = self.leader, np.eye(2)
        for idx, sel, kf, kg, A, D, D2 in self._stacks:
            pd = p[..., sel, :, :]
            u_d = distance_velocity(kf, A, D2, pd)
            J_d = distance_jacobian(kf, A, D, pd)
            for i, j in enumerate(idx):
                q = pd[..., i, :, :]
                u_d[..., i, l, :] += kg * (self.controllers[j].goal(q, e) - q[..., l, :])
            J_d[..., l, :, l, :] -= kg * eye
            for i, j in enumerate(idx):
                self.controllers[j].goal_jacobian(J_d[..., i, :, :, :, :])
            u[..., sel, :, :], J[..., sel, :, :, :, :] = u_d, J_d
        for j in self._single:  # the mode axis kept (size 1), e broadcast over it
            c, q, ej = self.controllers[j], p[..., j:j + 1, :, :], e[..., None, :, :]
            u[..., j:j + 1, :, :], J[..., j:j + 1, :, :, :, :] = c.velocity(q, ej), c.jacobian(q, ej)
        return self._saturate(u, J)

    def _saturate(self, u: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """sat(u) and its Jacobian from u and du/dp.  For ||u|| > s:
        d(s u/||u||) = (s/||u||)(I - u u^T/||u||^2) du."""
        norm = np.sqrt((u * u).sum(axis=-1))  # [..., robot]
        over = norm > self.si_speed_max
        inv = 1.0 / np.maximum(norm, 1e-300)
        uh = u * inv[..., None]
        S = (self.si_speed_max * inv)[..., None, None] * (np.eye(2) - uh[..., :, None] * uh[..., None, :])
        S = np.where(over[..., None, None], S, np.eye(2))  # [..., robot, 2, 2]
        scale = np.where(over, self.si_speed_max * inv, 1.0)[..., None]
        shape = J.shape
        SJ = S @ J.reshape(shape[:-3] + (2, -1))  # [..., robot, 2, 2N]
        return u * scale, SJ.reshape(shape)


__all__ = ["BUILTIN", "CONTROLLERS", "Controller", "Formation", "Library", "LibraryError", "N_CONTROLLERS",
           "classes", "labels", "names", "resolve", "CYCLIC_PURSUIT", "LEADER_FOLLOWER", "CIRCLE", "WEDGE", "STAR"]
