"""Leader-follower (docs/controllers.md): a directed path graph, each follower (in index
order after the leader) keeps delta_f from its predecessor (N_i = {predecessor},
N_leader = {}); the leader steers to the intruder nearest to c_B (c_B if none).

Params (shared ``controllers`` section): delta_f.
"""
from __future__ import annotations

import numpy as np

from .base import Formation, leader_order


class LeaderFollower(Formation):
    name = "leader_follower"
    label = "leader-follower"

    def graph(self):
        n, a = self.n, np.zeros((self.n, self.n))
        order = leader_order(n, self.leader)
        for u, v in zip(order[:-1], order[1:]):
            a[v, u] = 1.0
        return a, np.full((n, n), self.delta_f) * a

    def __init__(self, cfg, params=None):
        self.delta_f = cfg.controllers.delta_f
        super().__init__(cfg, params)

    def goal(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        if e.shape[-2] == 0:
            return np.zeros(p.shape[:-2] + (2,))
        d2 = (e ** 2).sum(axis=-1)  # [..., intruder]
        if e.ndim == 2:
            return e[int(np.argmin(d2))]
        return np.take_along_axis(e, np.argmin(d2, axis=-1)[..., None, None], axis=-2)[..., 0, :]

    def shape(self) -> np.ndarray:
        """A straight chain, delta_f apart, in formation order."""
        t = np.zeros((self.n, 2))
        t[leader_order(self.n, self.leader), 0] = self.delta_f * (np.arange(self.n) - (self.n - 1) / 2)
        return t


CONTROLLER = LeaderFollower
