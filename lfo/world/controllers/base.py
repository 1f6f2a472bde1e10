"""What a controller is (docs/controllers.md): one class per controller, one instance per
library, built from the config.

A controller maps the team's SI points ``p [..., robot, 2]`` and the intruders it sees
``e [..., intruder, 2]`` to nominal SI velocities ``f(p; e)`` of the same shape, and
gives its analytic Jacobian ``J[..., i, a, k, b] = d f[i, a] / d p[k, b]``.  Leading
axes are batch axes: every method broadcasts over them.

:class:`Formation` is the family of distance-based formations (paper section III-B):
``u_i = k_f sum_j A_ij (||p_i - p_j||^2 - delta_ij^2)(p_j - p_i)`` (the negative
gradient of ``(k_f / 4) sum_ij A_ij (||p_i - p_j||^2 - delta_ij^2)^2``) plus the
leader's goal term ``k_g (g(p, e) - p_leader)``.  A formation only states its graph,
its template and its goal rule; the library evaluates every formation of a bank as one
stacked batch.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """v scaled down (along the last axis) so that its norm is at most ``limit``."""
    n = np.hypot(v[..., 0], v[..., 1])
    return v * np.minimum(1.0, limit / np.maximum(n, 1e-300))[..., None]


def leader_order(n: int, leader: int) -> list[int]:
    """The robots in formation order: the leader first, then the others by index."""
    return [leader] + [i for i in range(n) if i != leader]


def regular_polygon(n: int, radius: float) -> np.ndarray:
    """The regular n-gon of ``radius`` about the origin, vertex 0 on the x axis [n, 2]."""
    ang = 2 * np.pi * np.arange(n) / n
    return radius * np.stack([np.cos(ang), np.sin(ang)], -1)


class Controller:
    """One controller of the library.  Subclasses set the class attributes and implement
    :meth:`velocity`, :meth:`jacobian`, :meth:`goal` and :meth:`shape`."""

    #: the controller's name: params key, column and channel names, policy files
    name: ClassVar[str]
    #: how figures and reports show it
    label: ClassVar[str]
    #: a dataclass of the controller's own params section ``controllers.<name>``
    #: (None: it reads only keys of the shared ``controllers`` section)
    Params: ClassVar[type | None] = None
    #: converges from uniformly random starts (else only from near its formation)
    converges_globally: ClassVar[bool] = True
    #: a start near the formation lays it along the arena's long side (a wide formation
    #: that fits the arena only that way in a large team)
    aligned_start: ClassVar[bool] = False

    def __init__(self, cfg: Any, params: Any = None):
        self.n, self.leader = cfg.team.n_robots, cfg.team.leader
        self.params = params

    def velocity(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """f(p; e): nominal SI velocities ``[..., robot, 2]`` (before sat and barriers)."""
        raise NotImplementedError

    def jacobian(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """d f / d p as ``[..., robot, 2, robot, 2]``."""
        raise NotImplementedError

    def goal(self, p: np.ndarray, e: np.ndarray) -> np.ndarray | None:
        """The point the controller steers its leader (or its centre) to, ``[..., 2]``."""
        raise NotImplementedError

    def shape(self) -> np.ndarray:
        """The formation the team converges to [robot, 2], up to a rigid motion."""
        raise NotImplementedError

    def formation_error(self, p: np.ndarray) -> np.ndarray:
        """Max absolute pairwise-distance error [m] from :meth:`shape` ``[...]``."""
        t = self.shape()
        want = np.linalg.norm(t[:, None] - t[None], axis=-1)
        dist = np.linalg.norm(p[..., None, :, :] - p[..., :, None, :], axis=-1)
        return np.abs(dist - want).max(axis=(-1, -2))

    def leader_error(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Distance [m] of the leader from its goal ``[...]`` (what convergence means besides
        the formation)."""
        return np.linalg.norm(p[..., self.leader, :] - self.goal(p, e), axis=-1)


class Formation(Controller):
    """A distance-based formation with a goal-seeking leader (see the module docstring)."""

    def __init__(self, cfg: Any, params: Any = None):
        super().__init__(cfg, params)
        c = cfg.controllers
        self.formation_gain, self.goal_gain = c.formation_gain, c.goal_gain
        self.adjacency, self.delta = self.graph()
        self.delta2 = self.delta ** 2

    def graph(self) -> tuple[np.ndarray, np.ndarray]:
        """(A [robot, robot], delta [robot, robot]): A[i, j] = 1 if j in N_i, desired distances.
        Default: the complete graph over :meth:`shape`'s pairwise distances."""
        t = self.shape()
        return np.ones((self.n, self.n)) - np.eye(self.n), np.linalg.norm(t[:, None] - t[None], axis=-1)

    def formation_error(self, p: np.ndarray) -> np.ndarray:
        dist = np.linalg.norm(p[..., None, :, :] - p[..., :, None, :], axis=-1)
        return (self.adjacency * np.abs(dist - self.delta)).max(axis=(-1, -2))

    def goal_jacobian(self, J: np.ndarray) -> None:
        """Add d(k_g g)/dp to the leader's rows of ``J`` in place (goals that depend on p);
        the goal term's -k_g I on the leader is already in ``J``."""

    def velocity(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        u = distance_velocity(self.formation_gain, self.adjacency, self.delta2, p)
        g = self.goal(p, e)
        u[..., self.leader, :] += self.goal_gain * (g - p[..., self.leader, :])
        return u

    def jacobian(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        J = distance_jacobian(self.formation_gain, self.adjacency, self.delta, p)
        J[..., self.leader, :, self.leader, :] -= self.goal_gain * np.eye(2)
        self.goal_jacobian(J)
        return J


def distance_velocity(k: float, A: np.ndarray, D2: np.ndarray, p: np.ndarray) -> np.ndarray:
    """u_i = k sum_j W_ij (p_j - p_i), W_ij = A_ij (||p_i - p_j||^2 - delta_ij^2).  A and D2
    may carry leading (stacked-controller) axes that broadcast with p's."""
    x, y = p[..., 0], p[..., 1]
    dx, dy = x[..., None, :] - x[..., :, None], y[..., None, :] - y[..., :, None]
    W = A * (dx * dx + dy * dy - D2)
    out = np.empty(p.shape)
    out[..., 0] = k * (W * dx).sum(axis=-1)
    out[..., 1] = k * (W * dy).sum(axis=-1)
    return out


def distance_jacobian(k: float, A: np.ndarray, D: np.ndarray, p: np.ndarray) -> np.ndarray:
    """d u / d p of :func:`distance_velocity` as ``[..., i, a, j, b]``."""
    d = p[..., None, :, :] - p[..., :, None, :]
    s = (d ** 2).sum(-1) - D ** 2
    eye = np.eye(2)
    # block[i, j] = k A_ij (s_ij I + 2 d_ij d_ij^T) = d u_i / d p_j (j != i)
    block = k * A[..., None, None] * (s[..., None, None] * eye + 2.0 * d[..., :, None] * d[..., None, :])
    n = p.shape[-2]
    J = np.swapaxes(block, -3, -2).copy()  # [..., i, a, j, b]
    diag = block.sum(axis=-3)  # [..., i, 2, 2]
    idx = np.arange(n)
    J[..., idx, :, idx, :] = -np.moveaxis(diag, -3, 0)
    return J
