"""The goal rule star and wedge share (docs/controllers.md): a blocking post.

Star and wedge *see* the intruders farther than r_r from c_B (all intruders when every
one is within r_r): the paper uses them for intruders "between distances r_R and r_r",
so their goal is a blocking post on the bearing of those, at most r_block from c_B, and
they do not chase an intruder already inside r_r (leader-follower's and cyclic
pursuit's situation).  F only runs them when no intruder is within r_r, so F's
behaviour does not depend on that choice; a policy that runs them elsewhere does.

* star: towards the seen intruder nearest to c_B;
* wedge: towards the centroid of the seen intruders within r_R (the nearest seen
  intruder if none is).
"""
from __future__ import annotations

import numpy as np

from .base import clip_norm


def blocking_post(e: np.ndarray, p_shape: tuple, r_r: float, r_R: float, r_block: float, band_centroid: bool
                  ) -> np.ndarray:
    """The post [..., 2] for intruders ``e [..., intruder, 2]``; ``band_centroid``: wedge's rule."""
    if e.shape[-2] == 0:
        return np.zeros(p_shape[:-2] + (2,))
    d2 = (e ** 2).sum(axis=-1)  # [..., intruder]
    r_r2, r_R2 = r_r ** 2, r_R ** 2
    if e.ndim == 2:  # one state: the simulator's per-step path, plain floats
        d2l = d2.tolist()
        seen = [m for m, x in enumerate(d2l) if x > r_r2] or list(range(len(d2l)))
        band = [m for m in seen if d2l[m] <= r_R2] if band_centroid else []
        if not band:  # star, or a wedge with nobody seen within r_R: the nearest seen
            band = [min(seen, key=d2l.__getitem__)]
        return clip_norm(e[band].sum(axis=0) / len(band), r_block)
    far = d2 > r_r2
    seen = far | ~far.any(axis=-1, keepdims=True)
    nearest_idx = np.argmin(np.where(seen, d2, np.inf), axis=-1)
    nearest = np.take_along_axis(e, nearest_idx[..., None, None], axis=-2)[..., 0, :]
    if not band_centroid:
        return clip_norm(nearest, r_block)
    inside = seen & (d2 <= r_R2)
    n_in = inside.sum(axis=-1, keepdims=True)
    band = np.where(n_in > 0, (e * inside[..., None]).sum(axis=-2) / np.maximum(n_in, 1), nearest)
    return clip_norm(band, r_block)
