"""The expert policy F(x, e_hat) -> controller index (paper section V-A-2, docs/design.md section 4).

With d_m = ||e_hat_m - c_B|` (c_B = origin), the rule table (:data:`RULES`, the one copy):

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
c_B), so F stays a function of the state.  F names its controllers; their indices
come from the library (``controllers.library``), which must hold all five.
Vectorised over leading batch axes.
"""
from __future__ import annotations

import functools

import numpy as np

from ..config import Config
from .controllers import LibraryError, names

try:  # the engine's compiled kernels (numba); the Robotarium runtime carries no such module
    from . import kernels as _kernels
except ImportError:  # pragma: no cover - numba absent, or the exported runtime: numpy
    _kernels = None

#: (intruders within r_r, intruders in (r_r, r_R], team gathered) -> controller: the first
#: matching row wins; None matches anything
RULES = (
    ("1", None, None, "leader_follower"),
    ("2+", None, False, "circle"),
    ("2+", None, True, "cyclic_pursuit"),
    ("0", "1", None, "star"),
    ("0", "2+", None, "wedge"),
    ("0", "0", None, "circle"),
)


def gathered(p: np.ndarray, r_gather: float) -> np.ndarray:
    """Every robot's SI point within r_gather of c_B.  p: [..., robot, 2] -> [...]."""
    return ((p ** 2).sum(axis=-1) <= r_gather ** 2).all(axis=-1)


def _count_matches(count, rule: str | None):
    if rule is None:
        return True
    return count == 1 if rule == "1" else (count >= 2 if rule == "2+" else count == 0)


def expert_indices(cfg: Config) -> dict[str, int]:
    lib = names(cfg)
    missing = [r[3] for r in RULES if r[3] not in lib]
    if missing:
        raise LibraryError(f"controllers.library {list(lib)} lacks {missing[0]!r}, which the expert F runs")
    return {name: lib.index(name) for name in lib}


def _one_state(p: np.ndarray, e_hat: np.ndarray, cfg: Config, index: dict[str, int]) -> int:
    """F for one state [robot, 2], [intruder, 2]: the vectorised path's counts and gathered
    test in plain Python (numpy's per-call cost dominates at this size), then its table."""
    r = cfg.regions
    d2 = (e_hat[:, 0] ** 2 + e_hat[:, 1] ** 2).tolist()
    n_in_r = sum(x <= r.r_r ** 2 for x in d2)
    n_band = sum(r.r_r ** 2 < x <= r.r_R ** 2 for x in d2)
    together = bool(((p[:, 0] ** 2 + p[:, 1] ** 2) <= cfg.expert.r_gather ** 2).all())
    return int(_table(tuple(index.items()))[6 * min(n_in_r, 2) + 2 * min(n_band, 2) + together])


def expert_policy(p: np.ndarray, e_hat: np.ndarray, cfg: Config, index: dict[str, int] | None = None) -> np.ndarray:
    """F(p, e_hat): p [..., robot, 2], e_hat [..., intruder, 2] -> int [...].  ``index``:
    the library's name -> index map (looked up from cfg when not given)."""
    index = expert_indices(cfg) if index is None else index
    r = cfg.regions
    if p.ndim == 3 and _kernels is not None and _kernels.enabled():  # a batch (of any size): the same counts, compiled
        out = np.empty(len(p), np.int64)
        _kernels.expert_codes(np.ascontiguousarray(p, float), np.ascontiguousarray(e_hat, float),
                              _radii(r, cfg.expert.r_gather), _table(tuple(index.items())), out)
        return out
    if p.ndim == 2 or (p.ndim == 3 and len(p) == 1):  # one state: plain floats
        one = _one_state(p.reshape(-1, 2), e_hat.reshape(-1, 2), cfg, index)
        return np.int64(one) if p.ndim == 2 else np.array([one], np.int64)
    d2 = e_hat[..., 0] ** 2 + e_hat[..., 1] ** 2  # squared distances against squared radii
    n_in_r = (d2 <= r.r_r ** 2).sum(axis=-1)
    n_band = ((d2 > r.r_r ** 2) & (d2 <= r.r_R ** 2)).sum(axis=-1)
    together = gathered(p, cfg.expert.r_gather)
    code = 6 * np.minimum(n_in_r, 2) + 2 * np.minimum(n_band, 2) + together
    return _table(tuple(index.items()))[code]


@functools.lru_cache(maxsize=8)
def _radii(regions, r_gather: float) -> np.ndarray:
    """(r_r^2, r_R^2, r_gather^2), F's squared radii, for its kernel (one read-only array)."""
    out = np.array([regions.r_r ** 2, regions.r_R ** 2, r_gather ** 2])
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def _table(index: tuple) -> np.ndarray:
    """RULES as a lookup table: entry 6 a + 2 b + g is the controller of the first row
    matching a intruders within r_r, b in (r_r, r_R] (0, 1, 2 = two or more) and gathered
    g; built from RULES by its first-matching-row rule (no second copy of the table)."""
    idx = dict(index)
    out = np.empty(18, np.int64)
    for a in range(3):
        for b in range(3):
            for g in (0, 1):
                out[6 * a + 2 * b + g] = next(idx[name] for inner, band, gather, name in RULES
                                              if _count_matches(a, inner) and _count_matches(b, band)
                                              and (gather is None or gather == bool(g)))
    return out


class Expert:
    """F as a mission policy (see :class:`lfo.world.policies.PolicyInput`)."""

    name = "expert"

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.index = expert_indices(cfg)

    def __call__(self, inp, rngs) -> np.ndarray:
        return expert_policy(inp.p, inp.e_hat, self.cfg, self.index)
