"""A sixth controller, added the way a user adds one (docs/controllers.md): this one module
plus params -- ``controllers.library: [..., tests.rendezvous]`` and its own section
``controllers.rendezvous: {gain: ..., r_meet: ...}``.

Rendezvous at c_B: every robot heads for c_B, ``f_i(p) = -gain (p_i - c_B)`` (the
barrier certificates keep them apart, so they pack around c_B); the team has met when
every SI point is within r_meet of c_B.  Not a formation: the library evaluates it on
its own, beside the stacked formations, in the IMM bank.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lfo.world.controllers.base import Controller, regular_polygon


@dataclass(frozen=True)
class RendezvousParams:
    gain: float  #: 1/s, towards c_B
    r_meet: float  #: m, met when every SI point is this close to c_B

    def _check(self, chk) -> None:
        chk.positive("gain", self.gain)
        chk.positive("r_meet", self.r_meet)


class Rendezvous(Controller):
    name = "rendezvous"
    label = "rendezvous"
    Params = RendezvousParams

    def __init__(self, cfg, params: RendezvousParams):
        super().__init__(cfg, params)
        self.gain, self.r_meet = params.gain, params.r_meet

    def velocity(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return -self.gain * p

    def jacobian(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        n = p.shape[-2]
        J = np.zeros(p.shape[:-2] + (n, 2, n, 2))
        idx = np.arange(n)
        J[..., idx, :, idx, :] = -self.gain * np.eye(2)
        return J

    def goal(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return np.zeros(p.shape[:-2] + (2,))

    def shape(self) -> np.ndarray:
        """Where a met team may stand: a ring inside r_meet."""
        return regular_polygon(self.n, 0.5 * self.r_meet)

    def formation_error(self, p: np.ndarray) -> np.ndarray:
        """How far [m] the farthest SI point is outside r_meet."""
        return np.maximum(np.linalg.norm(p, axis=-1).max(axis=-1) - self.r_meet, 0.0)

    def leader_error(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        return self.formation_error(p)  # no leader: every robot's goal is c_B


CONTROLLER = Rendezvous
