"""Wedge (docs/controllers.md): a distance-based formation of a V (leader at the apex,
wings alternating); the leader steers to the blocking post of :mod:`.blocking` on the
centroid of the seen intruders within r_R.

Params (shared ``controllers`` section): wedge_spacing, wedge_half_angle, r_block.
"""
from __future__ import annotations

import numpy as np

from .base import Formation, leader_order
from .blocking import blocking_post


class Wedge(Formation):
    name = "wedge"
    label = "wedge"
    aligned_start = True  # 8 robots: the V only fits along the arena's long side

    def __init__(self, cfg, params=None):
        c = cfg.controllers
        self.spacing, self.half_angle, self.r_block = c.wedge_spacing, c.wedge_half_angle, c.r_block
        self.r_r, self.r_R = cfg.regions.r_r, cfg.regions.r_R
        super().__init__(cfg, params)

    def shape(self) -> np.ndarray:
        a = np.deg2rad(self.half_angle)
        pts = np.zeros((self.n, 2))
        for rank, i in enumerate(leader_order(self.n, self.leader)[1:], start=1):
            side = 1.0 if rank % 2 else -1.0
            along = (rank + 1) // 2 * self.spacing
            pts[i] = along * np.array([-np.cos(a), side * np.sin(a)])
        return pts

    def goal(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return blocking_post(e, p.shape, self.r_r, self.r_R, self.r_block, band_centroid=True)


CONTROLLER = Wedge
