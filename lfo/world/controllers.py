"""The controller library L (paper section III-B, docs/design.md section 3).

Each controller j maps the team's SI points ``p [..., robot, 2]`` and the observed
intruder positions ``e [..., intruder, 2]`` to single-integrator velocities
``f_j(p; e) = -L_w,j(p) p + v_j(p; e)`` of the same shape: a weighted-Laplacian
consensus term plus a leader/goal term.  A controller's goal point is part of the
controller: ``goal(j, p, e)`` is a deterministic rule defined for every state, so
the imitator's IMM can evaluate every f_j on its own view e_hat.

``jacobian(j, p, e)`` returns ``J[..., i, a, k, b] = d f_j[i, a] / d p[k, b]``
(analytic; tested against central finite differences).  Leading axes are batch
axes (e.g. episode): every function broadcasts over them.

Controllers (index: name)
-------------------------
0 cyclic_pursuit
    With q_i = p_i - c_B (complex), omega = exp(2 pi i / N):
    ``u_i = k R(-pi/N) (q_{i+1} - q_i) - k_c mean(q) + k_r (r_cp^2 - |c1|^2) c1 omega^i``
    with c1 = (1/N) sum_i q_i omega^-i the team's first Fourier mode.  In Fourier
    coordinates the system decouples: the rotated pursuit has eigenvalue
    ``lambda_m = 2 k sin(pi m / N) exp(i (pi/2 + pi (m - 1)/N))`` on mode m, so modes
    2..N-1 decay (Re < 0), mode 0 (the centroid) decays by the centring term, and
    mode 1 obeys the Stuart-Landau equation ``c1' = i Omega c1 + k_r (r^2 - |c1|^2) c1``
    with Omega = 2 k sin(pi / N): |c1| -> r_cp for any c1(0) != 0.  Hence the team
    converges to the regular N-gon of radius r_cp about c_B, robots in index order
    counter-clockwise, rotating at Omega rad/s (edge speed k * side).
1 leader_follower
    Directed path graph: each follower (index order after the leader) keeps
    delta_f from its predecessor (N_i = {predecessor}, N_leader = {}); the leader
    steers to the intruder nearest to c_B (c_B if none).
2 circle
    Distance-based formation (complete graph) of the regular N-gon of radius
    r_circle; the leader steers the team's centroid to c_B
    (goal g = c_B + p_leader - mean(p)).
3 wedge
    Distance-based formation of a V (leader at the apex, wings alternating); the
    leader steers towards the centroid of the *seen* intruders within r_R (to the
    nearest seen intruder if none is), at most r_block from c_B.
4 star
    Distance-based formation with the leader at the centre of N-1 arms of length
    r_star; the leader steers towards the seen intruder nearest to c_B, at most
    r_block from c_B.

Star and wedge *see* the intruders farther than r_r from c_B (all intruders when
every one is within r_r): the paper uses them for intruders "between distances r_R
and r_r", so their goal is a blocking post on the bearing of those, and they do not
chase an intruder that is already inside r_r (leader-follower's and cyclic pursuit's
situation).  F only runs them when no intruder is within r_r, so F's behaviour does
not depend on that choice; a policy that runs them elsewhere does.

Distance term (paper): ``u_i = k_f sum_j A_ij (||p_i - p_j||^2 - delta_ij^2)(p_j - p_i)``,
the negative gradient of ``(k_f / 4) sum_ij A_ij (||p_i - p_j||^2 - delta_ij^2)^2``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Config

CONTROLLERS = ("cyclic_pursuit", "leader_follower", "circle", "wedge", "star")
CYCLIC_PURSUIT, LEADER_FOLLOWER, CIRCLE, WEDGE, STAR = range(5)
N_CONTROLLERS = len(CONTROLLERS)


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """v scaled down (along the last axis) so that its norm is at most ``limit``."""
    n = np.hypot(v[..., 0], v[..., 1])
    return v * np.minimum(1.0, limit / np.maximum(n, 1e-300))[..., None]


def _rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def template(shape: str, n: int, leader: int, cfg: Config) -> np.ndarray:
    """Formation template points [robot, 2]; only pairwise distances matter."""
    c = cfg.controllers
    order = [leader] + [i for i in range(n) if i != leader]
    pts = np.zeros((n, 2))
    if shape == "circle":
        ang = 2 * np.pi * np.arange(n) / n
        pts[order] = c.r_circle * np.stack([np.cos(ang), np.sin(ang)], -1)
    elif shape == "wedge":
        a = np.deg2rad(c.wedge_half_angle)
        for rank, i in enumerate(order[1:], start=1):
            side = 1.0 if rank % 2 else -1.0
            along = (rank + 1) // 2 * c.wedge_spacing
            pts[i] = along * np.array([-np.cos(a), side * np.sin(a)])
    elif shape == "star":
        ang = 2 * np.pi * np.arange(n - 1) / (n - 1)
        pts[order[1:]] = c.r_star * np.stack([np.cos(ang), np.sin(ang)], -1)
    else:
        raise ValueError(f"unknown formation shape {shape!r}")
    return pts


@dataclass(frozen=True)
class Library:
    """The five controllers for a team of ``n`` robots, built once from the config."""

    n: int
    leader: int
    formation_gain: float
    goal_gain: float
    r_cp: float
    pursuit_gain: float
    radius_gain: float
    centre_gain: float
    r_block: float
    r_r: float
    r_R: float
    adjacency: tuple  # per controller A[i, j] = 1 if j in N_i; None for cyclic pursuit
    delta: tuple  # per controller [robot, robot] desired distances
    si_speed_max: float

    @property
    def delta2(self) -> tuple:
        return self._delta2

    def __post_init__(self):
        object.__setattr__(self, "_delta2", tuple(None if d is None else d ** 2 for d in self.delta))
        object.__setattr__(self, "_cp_linear", self._cyclic_linear_jacobian())
        # the four distance-based controllers stacked once, for bank()
        D = np.stack(self.delta[1:])
        object.__setattr__(self, "_stacked", (np.stack(self.adjacency[1:]), D, D ** 2))
        # cyclic pursuit's constants: omega^i, exp(-i pi/N) k, the successor index
        omega = np.exp(2j * np.pi * np.arange(self.n) / self.n)
        object.__setattr__(self, "_cp_const", (omega, omega.conj(), self.pursuit_gain * np.exp(-1j * np.pi / self.n),
                                               np.roll(np.arange(self.n), -1)))

    @classmethod
    def from_config(cls, cfg: Config) -> "Library":
        n, leader = cfg.team.n_robots, cfg.team.leader
        c = cfg.controllers
        adj, dlt = [None], [None]
        # leader-follower: directed path, each follower keeps delta_f from its predecessor
        order = [leader] + [i for i in range(n) if i != leader]
        a = np.zeros((n, n))
        for u, v in zip(order[:-1], order[1:]):
            a[v, u] = 1.0
        adj.append(a)
        dlt.append(np.full((n, n), c.delta_f) * a)
        full = np.ones((n, n)) - np.eye(n)
        for shape in ("circle", "wedge", "star"):
            t = template(shape, n, leader, cfg)
            adj.append(full)
            dlt.append(np.linalg.norm(t[:, None] - t[None], axis=-1))
        return cls(n=n, leader=leader, formation_gain=c.formation_gain, goal_gain=c.goal_gain,
                   r_cp=c.r_cp, pursuit_gain=c.pursuit_gain, radius_gain=c.radius_gain,
                   centre_gain=c.centre_gain, r_block=c.r_block, r_r=cfg.regions.r_r, r_R=cfg.regions.r_R,
                   adjacency=tuple(adj), delta=tuple(dlt), si_speed_max=c.si_speed_max)

    # ----------------------------------------------------------------- goal rules
    def goal(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """g_j(p, e): the point controller j steers its leader to, ``[..., 2]``."""
        if j == CIRCLE:
            return p[..., self.leader, :] - p.sum(axis=-2) / p.shape[-2]
        if j == CYCLIC_PURSUIT or e.shape[-2] == 0:
            return np.zeros(p.shape[:-2] + (2,))
        d2 = (e ** 2).sum(axis=-1)  # [..., intruder]
        if j == LEADER_FOLLOWER:
            if e.ndim == 2:
                return e[int(np.argmin(d2))]
            return np.take_along_axis(e, np.argmin(d2, axis=-1)[..., None, None], axis=-2)[..., 0, :]
        if j not in (WEDGE, STAR):
            raise ValueError(f"unknown controller index {j}")
        # star and wedge see the intruders farther than r_r (all of them if none is)
        r_r2, r_R2 = self.r_r ** 2, self.r_R ** 2
        if e.ndim == 2:  # one state: the simulator's per-step path, plain floats
            d2l = d2.tolist()
            seen = [m for m, x in enumerate(d2l) if x > r_r2] or list(range(len(d2l)))
            band = [m for m in seen if d2l[m] <= r_R2] if j == WEDGE else []
            if not band:  # star, or a wedge with nobody seen within r_R: the nearest seen
                band = [min(seen, key=d2l.__getitem__)]
            return _clip_norm(e[band].sum(axis=0) / len(band), self.r_block)
        far = d2 > r_r2
        seen = far | ~far.any(axis=-1, keepdims=True)
        nearest_idx = np.argmin(np.where(seen, d2, np.inf), axis=-1)
        nearest = np.take_along_axis(e, nearest_idx[..., None, None], axis=-2)[..., 0, :]
        if j == STAR:
            return _clip_norm(nearest, self.r_block)
        inside = seen & (d2 <= r_R2)
        n_in = inside.sum(axis=-1, keepdims=True)
        band = np.where(n_in > 0, (e * inside[..., None]).sum(axis=-2) / np.maximum(n_in, 1), nearest)
        return _clip_norm(band, self.r_block)

    # ---------------------------------------------------------------- velocities
    def velocity(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """f_j(p; e): nominal SI velocities ``[..., robot, 2]`` (before sat and barriers)."""
        if j == CYCLIC_PURSUIT:
            return self._cyclic(p)
        u = self._distance_term(j, p)
        g = self.goal(j, p, e)
        lead = p[..., self.leader, :]
        u[..., self.leader, :] += self.goal_gain * (g - lead)  # circle: = k_g (c_B - mean p)
        return u

    def jacobian(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """d f_j / d p as ``[..., robot, 2, robot, 2]``."""
        if j == CYCLIC_PURSUIT:
            return self._cyclic_jacobian(p)
        J = self._distance_jacobian(j, p)
        l, k, eye = self.leader, self.goal_gain, np.eye(2)
        J[..., l, :, l, :] -= k * eye
        if j == CIRCLE:  # d/dp of k (p_l - mean p) adds k I at (l, l) and -k/N I everywhere
            J[..., l, :, l, :] += k * eye
            J[..., l, :, :, :] -= (k / self.n) * eye[:, None, :]
        return J

    def saturated(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """sat(f_j(p; e)): each robot's velocity norm clipped to si_speed_max."""
        return _clip_norm(self.velocity(j, p, e), self.si_speed_max)

    def saturated_jacobian(self, j: int, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """d sat(f_j) / d p."""
        return self.saturated_with_jacobian(j, p, e)[1]

    def saturated_with_jacobian(self, j: int, p: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """sat(f_j) and its Jacobian in one pass."""
        return self._saturate(self.velocity(j, p, e), self.jacobian(j, p, e))

    def bank(self, p: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every mode at once, as the IMM needs it: mode j evaluated at ``p[..., j, :, :]``.

        p: [..., mode, robot, 2], e: [..., intruder, 2] -> sat(f_j) [..., mode, robot, 2]
        and d sat(f_j)/dp [..., mode, robot, 2, robot, 2].  The four distance-based
        controllers are computed as one stacked batch."""
        l, k, eye = self.leader, self.goal_gain, np.eye(2)
        pd = p[..., 1:, :, :]
        A, D, D2 = self._stacked
        u_d = self._distance_velocity(A, D2, pd)
        J_d = self._distance_jacobian_arrays(A, D, pd)
        for idx, j in enumerate(range(1, N_CONTROLLERS)):
            q = pd[..., idx, :, :]
            u_d[..., idx, l, :] += k * (self.goal(j, q, e) - q[..., l, :])
        J_d[..., l, :, l, :] -= k * eye
        c = CIRCLE - 1
        J_d[..., c, l, :, l, :] += k * eye
        J_d[..., c, l, :, :, :] -= (k / self.n) * eye[:, None, :]
        u = np.concatenate([self._cyclic(p[..., :1, :, :]), u_d], axis=-3)
        J = np.concatenate([self._cyclic_jacobian(p[..., :1, :, :]), J_d], axis=-5)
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

    # ------------------------------------------------------------------ helpers
    def _distance_term(self, j: int, p: np.ndarray) -> np.ndarray:
        return self._distance_velocity(self.adjacency[j], self.delta2[j], p)

    def _distance_jacobian(self, j: int, p: np.ndarray) -> np.ndarray:
        return self._distance_jacobian_arrays(self.adjacency[j], self.delta[j], p)

    def _distance_velocity(self, A: np.ndarray, D2: np.ndarray, p: np.ndarray) -> np.ndarray:
        # u_i = k sum_j W_ij (p_j - p_i), W_ij = A_ij (||p_i - p_j||^2 - delta_ij^2)
        x, y = p[..., 0], p[..., 1]
        dx, dy = x[..., None, :] - x[..., :, None], y[..., None, :] - y[..., :, None]
        W = A * (dx * dx + dy * dy - D2)
        out = np.empty(p.shape)
        out[..., 0] = self.formation_gain * (W * dx).sum(axis=-1)
        out[..., 1] = self.formation_gain * (W * dy).sum(axis=-1)
        return out

    def _distance_jacobian_arrays(self, A: np.ndarray, D: np.ndarray, p: np.ndarray) -> np.ndarray:
        d = p[..., None, :, :] - p[..., :, None, :]
        s = (d ** 2).sum(-1) - D ** 2
        eye = np.eye(2)
        # block[i, j] = k A_ij (s_ij I + 2 d_ij d_ij^T) = d u_i / d p_j (j != i)
        block = self.formation_gain * A[..., None, None] * (
            s[..., None, None] * eye + 2.0 * d[..., :, None] * d[..., None, :])
        n = self.n
        J = np.swapaxes(block, -3, -2).copy()  # [..., i, a, j, b]
        diag = block.sum(axis=-3)  # [..., i, 2, 2]
        idx = np.arange(n)
        J[..., idx, :, idx, :] = -np.moveaxis(diag, -3, 0)
        return J

    def _cyclic_parts(self):
        n = self.n
        k = self.pursuit_gain
        rot = _rot(-np.pi / n)
        phase = np.stack([_rot(2 * np.pi * i / n) for i in range(n)])  # R(2 pi i/N)
        return n, k, rot, phase

    def _cyclic(self, p: np.ndarray) -> np.ndarray:
        # complex form: q_i = x_i + i y_i (c_B = origin), omega = exp(2 pi i / N)
        omega, omega_conj, k_rot, succ = self._cp_const
        q = p[..., 0] + 1j * p[..., 1]
        u = k_rot * (q[..., succ] - q)
        u -= self.centre_gain * q.mean(axis=-1, keepdims=True)
        c1 = (q @ omega_conj)[..., None] / self.n
        u += (self.radius_gain * (self.r_cp ** 2 - (c1.real ** 2 + c1.imag ** 2))) * c1 * omega
        out = np.empty(p.shape)
        out[..., 0], out[..., 1] = u.real, u.imag
        return out

    def _cyclic_linear_jacobian(self) -> np.ndarray:
        """The constant part of cyclic pursuit's Jacobian (rotated pursuit and centring)."""
        n, k, rot, _ = self._cyclic_parts()
        J = np.zeros((n, 2, n, 2))
        idx = np.arange(n)
        J[idx, :, (idx + 1) % n, :] += k * rot
        J[idx, :, idx, :] -= k * rot
        J -= (self.centre_gain / n) * np.eye(2)[:, None, :]
        return J

    def _cyclic_jacobian(self, p: np.ndarray) -> np.ndarray:
        n, _, _, phase = self._cyclic_parts()
        eye = np.eye(2)
        c1 = np.einsum("iba,...ib->...a", phase, p) / n
        r2 = (c1 ** 2).sum(-1)[..., None, None]
        gp = self.radius_gain * ((self.r_cp ** 2 - r2) * eye - 2.0 * c1[..., :, None] * c1[..., None, :])
        # d w_i / d q_m = R(2 pi i/N) g'(c1) R(-2 pi m/N) / N
        left = (phase @ gp[..., None, :, :]) / n  # [..., i, a, c]
        return self._cp_linear + np.einsum("...iac,mdc->...iamd", left, phase)


def formation_error(j: int, p: np.ndarray, lib: Library) -> np.ndarray:
    """Max absolute pairwise-distance error [m] of controller j's formation (cyclic
    pursuit: of the regular N-gon of radius r_cp, plus the radius error)."""
    dist = np.linalg.norm(p[..., None, :, :] - p[..., :, None, :], axis=-1)
    if j == CYCLIC_PURSUIT:
        n = lib.n
        ang = 2 * np.pi * np.arange(n) / n
        t = lib.r_cp * np.stack([np.cos(ang), np.sin(ang)], -1)
        want = np.linalg.norm(t[:, None] - t[None], axis=-1)
        radius = np.abs(np.linalg.norm(p, axis=-1) - lib.r_cp).max(axis=-1)
        return np.maximum(np.abs(dist - want).max(axis=(-1, -2)), radius)
    A, D = lib.adjacency[j], lib.delta[j]
    return (A * np.abs(dist - D)).max(axis=(-1, -2))
