"""The expert policy F(x, e_hat) -> controller index (paper section V-A-2, docs/design.md section 4).

With d_m = ||e_hat_m - c_B|` (c_B = origin):

=============================================  ==================================
intruders within r_R / within r_r               controller
=============================================  ==================================
none within r_R                                 circle (centred in B)
exactly one within r_r                          leader-follower
two or more within r_r, team not gathered       circle (move close to B)
two or more within r_r, team gathered about B   cyclic pursuit
none within r_r, exactly one in (r_r, r_R]      star
none within r_r, two or more in (r_r, r_R]      wedge
=============================================  ==================================

"Gathered" is a test on the team's positions (every SI point within r_gather of
c_B), so F stays a function of the state.  Vectorised over leading batch axes.
"""
from __future__ import annotations

import numpy as np

from ..config import Config
from .controllers import CIRCLE, CYCLIC_PURSUIT, LEADER_FOLLOWER, STAR, WEDGE


def gathered(p: np.ndarray, r_gather: float) -> np.ndarray:
    """Every robot's SI point within r_gather of c_B.  p: [..., robot, 2] -> [...]."""
    return ((p ** 2).sum(axis=-1) <= r_gather ** 2).all(axis=-1)


def expert_policy(p: np.ndarray, e_hat: np.ndarray, cfg: Config) -> np.ndarray:
    """F(p, e_hat): p [..., robot, 2], e_hat [..., intruder, 2] -> int [...]."""
    r = cfg.regions
    if p.ndim == 2:  # one state: the per-step path of the simulator
        return np.int64(_expert_one(p, e_hat, cfg))
    d = np.sqrt((e_hat ** 2).sum(axis=-1))
    n_in_r = (d <= r.r_r).sum(axis=-1)
    n_band = ((d > r.r_r) & (d <= r.r_R)).sum(axis=-1)
    close = np.where(gathered(p, cfg.expert.r_gather), CYCLIC_PURSUIT, CIRCLE)
    band = np.where(n_band == 1, STAR, WEDGE)
    inner = np.where(n_in_r == 1, LEADER_FOLLOWER, close)
    out = np.where(n_in_r >= 1, inner, np.where(n_band >= 1, band, CIRCLE))
    return out.astype(np.int64)


def _expert_one(p: np.ndarray, e_hat: np.ndarray, cfg: Config) -> int:
    r = cfg.regions
    d2 = (e_hat[:, 0] ** 2 + e_hat[:, 1] ** 2).tolist()
    n_in_r = sum(x <= r.r_r ** 2 for x in d2)
    n_band = sum(r.r_r ** 2 < x <= r.r_R ** 2 for x in d2)
    if n_in_r == 1:
        return LEADER_FOLLOWER
    if n_in_r >= 2:
        g = cfg.expert.r_gather ** 2
        return CYCLIC_PURSUIT if bool(((p[:, 0] ** 2 + p[:, 1] ** 2) <= g).all()) else CIRCLE
    if n_band == 1:
        return STAR
    return WEDGE if n_band >= 2 else CIRCLE


class Expert:
    """F as a mission policy (see :class:`lfo.world.mission.PolicyInput`)."""

    name = "expert"

    def __init__(self, cfg: Config):
        self.cfg = cfg

    def __call__(self, inp, rng: np.random.Generator) -> int:
        return int(expert_policy(inp.p, inp.e_hat, self.cfg))
