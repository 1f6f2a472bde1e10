"""Circle (docs/controllers.md): a distance-based formation (complete graph) of the
regular N-gon of radius r_circle; the leader steers the team's centroid to c_B
(goal g = c_B + p_leader - mean(p)).

Params (shared ``controllers`` section): r_circle.
"""
from __future__ import annotations

import numpy as np

from .base import Formation, leader_order, regular_polygon


class Circle(Formation):
    name = "circle"
    label = "circle"
    converges_globally = False  # a rigid formation: a wrong ordering deadlocks in the barrier

    def __init__(self, cfg, params=None):
        self.r_circle = cfg.controllers.r_circle
        super().__init__(cfg, params)

    def shape(self) -> np.ndarray:
        pts = np.zeros((self.n, 2))
        pts[leader_order(self.n, self.leader)] = regular_polygon(self.n, self.r_circle)
        return pts

    def goal(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return p[..., self.leader, :] - p.sum(axis=-2) / p.shape[-2]

    def goal_jacobian(self, J: np.ndarray) -> None:
        # d/dp of k (p_l - mean p) adds k I at (l, l) and -k/N I everywhere
        l, k, eye = self.leader, self.goal_gain, np.eye(2)
        J[..., l, :, l, :] += k * eye
        J[..., l, :, :, :] -= (k / self.n) * eye[:, None, :]

    def leader_error(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p.mean(axis=-2), axis=-1)  # the centroid on c_B


CONTROLLER = Circle
