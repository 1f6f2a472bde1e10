"""Star (docs/controllers.md): a distance-based formation with the leader at the centre
of N-1 arms of length r_star; the leader steers to the blocking post of
:mod:`.blocking` on the seen intruder nearest to c_B.

Params (shared ``controllers`` section): r_star, r_block.
"""
from __future__ import annotations

import numpy as np

from .base import Formation, leader_order, regular_polygon
from .blocking import blocking_post


class Star(Formation):
    name = "star"
    label = "star"
    converges_globally = False  # a rigid formation: a wrong ordering deadlocks in the barrier

    def __init__(self, cfg, params=None):
        c = cfg.controllers
        self.r_star, self.r_block = c.r_star, c.r_block
        self.r_r, self.r_R = cfg.regions.r_r, cfg.regions.r_R
        super().__init__(cfg, params)

    def shape(self) -> np.ndarray:
        pts = np.zeros((self.n, 2))
        pts[leader_order(self.n, self.leader)[1:]] = regular_polygon(self.n - 1, self.r_star)
        return pts

    def goal(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return blocking_post(e, p.shape, self.r_r, self.r_R, self.r_block, band_centroid=False)


CONTROLLER = Star
