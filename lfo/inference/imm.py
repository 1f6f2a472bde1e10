"""Inferring the expert's controller: a batched Interacting Multiple Model filter bank
(paper section III, docs/design.md section 6), and offline smoothing beyond the paper.

Model of mode j (one EKF per controller of the library), state x = the team's 2N
stacked SI positions (robot-major: x0, y0, x1, y1, ...)::

    x(k+1) = x(k) + dt * u_j(x(k); e_hat(k)) + q,   q ~ N(0, process_std^2 I)
    z(k)   = x(k) + r,                              r ~ N(0, sigma_z^2 I)

with ``u_j = sat(f_j)`` (the paper's *nominal* model) or ``u_j = filter(sat(f_j))``,
the command after the barrier QP's pair rows (the *safety-filtered* model,
:mod:`lfo.inference.safety`; ``imm.motion_model`` in params.yaml chooses).

Transition convention, written once: ``Pi[i, j] = P(mode_k = j | mode_{k-1} = i)``;
rows sum to 1 (filterpy's IMMEstimator code uses the same, whatever its docstring says).

One IMM step (batched over a leading episode axis B; M modes; n = 2N):

1. mixing, in the log domain: ``log cbar_j = logsumexp_i(log Pi_ij + log mu_i)``,
   ``omega_ij = exp(log Pi_ij + log mu_i - log cbar_j)``;
   ``x0_j = sum_i omega_ij x_i``, ``P0_j = sum_i omega_ij (P_i + (x_i - x0_j)(x_i - x0_j)^T)``;
2. EKF prediction at the mixed mean: ``x_j^- = x0_j + dt u_j(x0_j)``,
   ``F_j = I + dt d u_j/dx (x0_j)``, ``P_j^- = F_j P0_j F_j^T + Q``;
3. EKF update with z (H = I): ``S = P^- + R = L L^T`` (Cholesky),
   ``log Lambda_j = -1/2 (||L^-1 y||^2 + 2 sum log diag L + n log 2 pi)``,
   ``K = P^- S^-1``, Joseph form ``P = (I - K) P^- (I - K)^T + K R K^T``, symmetrised;
   a missing frame (NaN z) skips the update (``log Lambda_j = 0``);
4. ``log mu_j = log Lambda_j + log cbar_j - logsumexp(...)``; combined ``x_hat``, ``P_hat``.

Likelihoods never underflow: an outlier that sends every Lambda_j below 1e-308 keeps
the modes' ranking (filterpy floors them and so returns the prior).

Alignment with the expert's controller: the mode that moves the state from step k to
k+1 is the controller applied at step k.  The paper's online MAP f*_k scores
controller(k) with ``mu`` after z(k), literally (``online``: that posterior is about the
mode that moved the state into k, so it lags by one step); the posterior after z(k+1)
is the one-step fixed-lag estimate (``lagged``; for the last step, with no next frame,
the prediction ``cbar``).  :func:`label_sequence` returns both, and the smoothed and
Viterbi labels, per step k.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import fused, linalg, safety
from ..config import Barrier
from ..world.controllers import Library
from ..world.robot import pair_indices

LOG_2PI = float(np.log(2.0 * np.pi))


def transition_matrix(n_modes: int, stay: float) -> np.ndarray:
    """Pi with ``stay`` on the diagonal and the rest spread uniformly over the other modes."""
    if not 0.0 < stay < 1.0:
        raise ValueError(f"stay probability must lie in (0, 1), got {stay!r}")
    pi = np.full((n_modes, n_modes), (1.0 - stay) / (n_modes - 1))
    np.fill_diagonal(pi, stay)
    return pi


def logsumexp(a: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else np.squeeze(out, axis=axis)


class IMMState(NamedTuple):
    """Filter state after an update, batched: B episodes, M modes, n states."""

    x: np.ndarray  # [B, M, n] per-mode means
    P: np.ndarray  # [B, M, n, n] per-mode covariances
    log_mu: np.ndarray  # [B, M] log mode probabilities


#: what the safety filter did in one mode's prediction (IMMStep.filter_status)
FILTER_UNTOUCHED, FILTER_SOLVED, FILTER_INFEASIBLE, FILTER_NOT_CONVERGED = -1, 0, 1, 2


class IMMStep(NamedTuple):
    state: IMMState
    log_cbar: np.ndarray  # [B, M] predicted log mode probabilities (after mixing)
    log_lik: np.ndarray  # [B, M] per-mode measurement log-likelihoods (0 for a missing frame)
    x_hat: np.ndarray  # [B, n] combined estimate
    P_hat: np.ndarray  # [B, n, n]
    #: [B, M] int8: FILTER_UNTOUCHED (nominal command safe, or nominal models), else the
    #: status of the QP solved (lfo.inference.safety: SOLVED, INFEASIBLE, NOT_CONVERGED)
    filter_status: np.ndarray


class IMMResult(NamedTuple):
    """A whole filtered sequence: B episodes, T steps (time axis as in the input)."""

    mu: np.ndarray  # [B, T, M] mode probabilities after the update with z(k)
    log_lik: np.ndarray  # [B, T, M] per-mode log-likelihoods of z(k) (row 0: zeros)
    log_cbar: np.ndarray  # [B, T, M] predicted log mode probabilities at step k
    x_hat: np.ndarray  # [B, T, n]
    P_hat: np.ndarray  # [B, T, n, n]
    #: [B, T, 3] int8: per step into k, how many modes' safety filter solved its QP,
    #: found it infeasible, did not converge (row 0: zeros)
    filter_counts: np.ndarray


class IMMModel(NamedTuple):
    library: Library
    dt: float
    log_pi: np.ndarray  # [M, M]
    Q: np.ndarray  # [n, n]
    R: np.ndarray  # [n, n]
    #: the safety filter the mode models pass sat(f_j) through (its pair rows,
    #: :mod:`lfo.inference.safety`); None: the paper's nominal models
    barrier: Barrier | None = None


def make_model(library: Library, dt: float, pi: np.ndarray, process_std: float, sigma_z: float,
               barrier: Barrier | None = None) -> IMMModel:
    """The filter bank; ``barrier`` given: safety-filtered mode models (module doc)."""
    n = 2 * library.n
    if not np.allclose(pi.sum(axis=1), 1.0):
        raise ValueError("transition matrix rows must sum to 1 (Pi[i, j] = P(j now | i before))")
    with np.errstate(divide="ignore"):
        log_pi = np.log(pi)
    return IMMModel(library, dt, log_pi, process_std ** 2 * np.eye(n), sigma_z ** 2 * np.eye(n), barrier)


def initial_state(z0: np.ndarray, model: IMMModel, mu0: np.ndarray | None = None) -> IMMState:
    """x = z0 for every mode, P = R, mu uniform (or ``mu0``).  z0: [B, n]."""
    B, n = z0.shape
    M = model.log_pi.shape[0]
    mu0 = np.full(M, 1.0 / M) if mu0 is None else np.asarray(mu0, float)
    x = np.broadcast_to(z0[:, None, :], (B, M, n)).copy()
    P = np.broadcast_to(model.R, (B, M, n, n)).copy()
    with np.errstate(divide="ignore"):
        log_mu = np.broadcast_to(np.log(mu0), (B, M)).copy()
    return IMMState(x, P, log_mu)


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def _moments(w: np.ndarray, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mixture moments: for weights w [B, J, M] over M components (x [B, M, n], P [B, M, n, n]),
    mean_j = sum_i w_ji x_i and cov_j = sum_i w_ji (P_i + (x_i - mean_j)(x_i - mean_j)^T),
    the latter as sum_i w_ji (P_i + c_i c_i^T) - (mean_j - o)(mean_j - o)^T with c_i = x_i - o
    about o = the components' mean (small numbers, no cancellation), all as matmuls."""
    B, M, n = x.shape
    o = x.mean(axis=1, keepdims=True)
    c = x - o
    mean = w @ x
    second = (P + c[..., :, None] * c[..., None, :]).reshape(B, M, n * n)
    dm = mean - o
    cov = (w @ second).reshape(B, -1, n, n) - dm[..., :, None] * dm[..., None, :]
    return mean, cov


def imm_step(state: IMMState, z: np.ndarray, e_hat: np.ndarray, model: IMMModel,
             combined_covariance: bool = True, kernel: str | None = None) -> IMMStep:
    """One IMM cycle: mix, predict with e_hat(k-1), update with z(k).

    z: [B, n] (a row of NaN = missing frame), e_hat: [B, n_intruders, 2] (the
    environment during the predicted step).  ``kernel``: "fused" (compiled,
    :mod:`lfo.inference.fused`) or "numpy" (this module's batched numpy); default
    ``$LFO_IMM_KERNEL``, else fused if numba is importable."""
    if fused.resolve_kernel(kernel) == "fused" and _diagonal(model):
        return _fused_step(state, z, e_hat, model, combined_covariance)
    lib, dt = model.library, model.dt
    B, M, n = state.x.shape
    # 1. mixing (log domain)
    a = model.log_pi[None, :, :] + state.log_mu[:, :, None]  # [B, i, j]
    log_cbar = logsumexp(a, axis=1)  # [B, j]
    omega = np.exp(a - log_cbar[:, None, :])  # [B, i, j]
    x0, P0 = _moments(np.swapaxes(omega, 1, 2), state.x, state.P)
    # 2. EKF predictions at the mixed means
    eye = np.eye(n)
    p0 = x0.reshape(B, M, lib.n, 2)
    u, J = lib.bank(p0, e_hat)
    if model.barrier is not None:  # what the team runs: sat(f_j) through its safety filter
        filt = safety.filter_with_jacobian(u, J, p0, model.barrier)
        u, J = filt.u, filt.J
        filter_status = np.where(filt.intervened, filt.status, FILTER_UNTOUCHED).astype(np.int8)
    else:
        filter_status = np.full((B, M), FILTER_UNTOUCHED, np.int8)
    F = eye + dt * J.reshape(B, M, n, n)
    xp = x0 + dt * u.reshape(B, M, n)
    Pp = F @ P0 @ np.swapaxes(F, -1, -2) + model.Q
    # 3. EKF updates (H = I), through the Cholesky factor of S
    seen = ~np.isnan(z).any(axis=-1)  # [B]
    all_seen = bool(seen.all())
    zz = z if all_seen else np.where(seen[:, None], z, 0.0)
    S = Pp + model.R
    L = np.linalg.cholesky(S)
    Linv = linalg.lower_inverse(L)
    y = zz[:, None, :] - xp  # [B, M, n]
    w = (Linv @ y[..., None])[..., 0]  # L^-1 y
    logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1)
    log_lik = -0.5 * ((w ** 2).sum(-1) + logdet + n * LOG_2PI)
    Kt = np.swapaxes(Linv, -1, -2) @ (Linv @ Pp)  # (P^- S^-1)^T = S^-1 P^-
    K = np.swapaxes(Kt, -1, -2)
    IK = eye - K
    Pu = _sym(IK @ Pp @ np.swapaxes(IK, -1, -2) + K @ model.R @ Kt)
    xu = xp + (K @ y[..., None])[..., 0]
    if all_seen:
        x_new, P_new = xu, Pu
    else:
        sm = seen[:, None]
        x_new = np.where(sm[..., None], xu, xp)
        P_new = np.where(sm[..., None, None], Pu, Pp)
        log_lik = np.where(sm, log_lik, 0.0)
    # 4. mode probabilities
    post = log_lik + log_cbar
    log_mu = post - logsumexp(post, axis=1, keepdims=True)
    mu = np.exp(log_mu)
    if combined_covariance:
        x_hat, P_hat = _moments(mu[:, None, :], x_new, P_new)
        x_hat, P_hat = x_hat[:, 0], P_hat[:, 0]
    else:  # the combined mean only (P_hat left empty)
        x_hat, P_hat = np.einsum("bj,bjn->bn", mu, x_new), np.empty((B, 0, 0))
    return IMMStep(IMMState(x_new, P_new, log_mu), log_cbar, log_lik, x_hat, P_hat, filter_status)


def _diagonal(model: IMMModel) -> bool:
    """The fused kernel takes diagonal Q and R (make_model's); others run the numpy path."""
    return all(np.count_nonzero(m - np.diag(np.diagonal(m))) == 0 for m in (model.Q, model.R))


def _barrier_args(model: IMMModel) -> tuple:
    """The safety filter's pair indices and parameters as the kernels take them."""
    bar = model.barrier
    if bar is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), 0.0, 0.0, 0.0
    ii, jj = pair_indices(model.library.n)
    return (np.ascontiguousarray(ii, np.int64), np.ascontiguousarray(jj, np.int64), float(bar.gamma),
            float(bar.recovery_rate), float(bar.safety_radius ** 2))


def _fused_step(state: IMMState, z: np.ndarray, e_hat: np.ndarray, model: IMMModel,
                combined_covariance: bool) -> IMMStep:
    """imm_step through the compiled kernels (:mod:`lfo.inference.fused`): the same
    algebra, the modes' fields from the library's bank (compiled for the built-in
    controllers, :func:`fused.bank`)."""
    lib = model.library
    B, M, n = state.x.shape
    log_cbar, x0, P0 = np.empty((B, M)), np.empty((B, M, n)), np.empty((B, M, n, n))
    dims = fused.state_dims(n)
    fused.mix(dims, model.log_pi, state.log_mu, np.ascontiguousarray(state.x), np.ascontiguousarray(state.P),
              log_cbar, x0, P0)
    u, J = fused.bank(lib, x0, np.ascontiguousarray(e_hat, dtype=float))
    bar = model.barrier
    ii, jj, gamma, recovery, r2 = _barrier_args(model)
    x_new, P_new = np.empty((B, M, n)), np.empty((B, M, n, n))
    log_mu, log_lik, x_hat = np.empty((B, M)), np.empty((B, M)), np.empty((B, n))
    P_hat = np.empty((B, n, n)) if combined_covariance else np.empty((B, 0, 0))
    status = np.empty((B, M), np.int8)
    ok = fused.update(dims, x0, P0, u, J, np.ascontiguousarray(z, dtype=float), float(model.dt),
                      np.diagonal(model.Q).copy(), np.diagonal(model.R).copy(), bar is not None, ii, jj,
                      gamma, recovery, r2, combined_covariance, x_new, P_new, log_mu, log_cbar, log_lik, x_hat,
                      P_hat, status)
    if not ok:
        raise np.linalg.LinAlgError("Matrix is not positive definite (an IMM innovation covariance)")
    return IMMStep(IMMState(x_new, P_new, log_mu), log_cbar, log_lik, x_hat, P_hat, status)


def imm_filter(z: np.ndarray, e_hat: np.ndarray, model: IMMModel, mu0: np.ndarray | None = None,
               keep_covariance: bool = True, kernel: str | None = None,
               lengths: np.ndarray | None = None) -> IMMResult:
    """Run the IMM over whole sequences.  z: [B, T, n] (row 0 must be observed),
    e_hat: [B, T, n_intruders, 2].  The step into k uses e_hat(k-1).  ``kernel``: as
    :func:`imm_step`'s.  ``lengths`` [B]: filter episode b up to step lengths[b] - 1 only
    (1 <= lengths[b] <= T); its later steps are not computed: log_lik and the counts 0,
    mu, log_cbar, x_hat and P_hat NaN.

    With the fused kernel and a library of built-in controllers the whole sequence runs
    in one compiled call (:func:`fused.run`, episode by episode); otherwise step by step."""
    kernel = fused.resolve_kernel(kernel)
    B, T, n = z.shape
    M = model.log_pi.shape[0]
    if np.isnan(z[:, 0]).any():
        raise ValueError("the first frame of every sequence must be observed (it initialises the filter)")
    steps = np.full(B, T, np.int64) if lengths is None else np.asarray(lengths, np.int64)
    if steps.shape != (B,) or (steps < 1).any() or (steps > T).any():
        raise ValueError(f"lengths must be [B] values in 1..{T}")
    state = initial_state(z[:, 0], model, mu0)
    log_mu = np.empty((B, T, M))
    log_lik = np.zeros((B, T, M))
    log_cbar = np.empty((B, T, M))
    x_hat = np.empty((B, T, n))
    P_hat = np.empty((B, T, n, n)) if keep_covariance else np.empty((B, 0, n, n))
    counts = np.zeros((B, T, 3), np.int8)
    log_mu[:, 0] = state.log_mu
    log_cbar[:, 0] = state.log_mu
    x_hat[:, 0] = z[:, 0]
    if keep_covariance:
        P_hat[:, 0] = model.R
    spec = fused.compiled_bank_spec(model.library) if kernel == "fused" and _diagonal(model) else None
    if spec is not None:
        ok = fused.run(fused.state_dims(n), model.log_pi, np.ascontiguousarray(state.log_mu[0]),
                       np.ascontiguousarray(model.R, dtype=float), np.ascontiguousarray(z, dtype=float),
                       np.ascontiguousarray(e_hat, dtype=float), steps, float(model.dt),
                       np.diagonal(model.Q).copy(), np.diagonal(model.R).copy(), model.barrier is not None,
                       *_barrier_args(model), spec.kind, spec.goal, spec.adjacency, spec.delta, spec.gains,
                       spec.blocking, spec.pursuit, spec.leader, spec.si_speed_max,
                       log_mu, log_lik, log_cbar, x_hat, P_hat, counts)
        if not ok:
            raise np.linalg.LinAlgError("Matrix is not positive definite (an IMM innovation covariance)")
    else:
        for k in range(1, int(steps.max())):
            step = imm_step(state, z[:, k], e_hat[:, k - 1], model, keep_covariance, kernel)
            state = step.state
            log_mu[:, k] = state.log_mu
            log_lik[:, k] = step.log_lik
            log_cbar[:, k] = step.log_cbar
            x_hat[:, k] = step.x_hat
            if keep_covariance:
                P_hat[:, k] = step.P_hat
            for c, code in enumerate((FILTER_SOLVED, FILTER_INFEASIBLE, FILTER_NOT_CONVERGED)):
                counts[:, k, c] = (step.filter_status == code).sum(-1)
    after = np.arange(T)[None] >= steps[:, None]  # [B, T] steps not filtered
    if after.any():
        for a in (log_mu, log_cbar, x_hat) + ((P_hat,) if keep_covariance else ()):
            a[after] = np.nan
        log_lik[after] = 0.0
        counts[after] = 0
    return IMMResult(np.exp(log_mu), log_lik, log_cbar, x_hat, P_hat, counts)


# --------------------------------------------------------------------------- smoothing
class Posterior(NamedTuple):
    filtered: np.ndarray  # [B, T, M] forward (= the IMM's mu)
    smoothed: np.ndarray  # [B, T, M] forward-backward marginals
    log_evidence: np.ndarray  # [B]


def _passes(log_lik: np.ndarray, log_pi: np.ndarray, log_prior: np.ndarray, kernel: str | None = None):
    """Normalised forward and backward messages (log) and the log evidence (compiled:
    :func:`fused.passes`, the same sums in the same order, to rounding)."""
    B, T, M = log_lik.shape
    prev = np.broadcast_to(log_prior, (B, M))
    if fused.resolve_kernel(kernel) == "fused":
        log_alpha, log_beta, log_ev = np.empty((B, T, M)), np.empty((B, T, M)), np.empty(B)
        fused.passes(np.ascontiguousarray(log_lik, dtype=float), np.ascontiguousarray(log_pi, dtype=float),
                     np.ascontiguousarray(prev, dtype=float), log_alpha, log_beta, log_ev)
        return log_alpha, log_beta, log_ev
    log_alpha = np.empty((B, T, M))
    log_ev = np.zeros(B)
    for k in range(T):
        a = logsumexp(prev[:, :, None] + log_pi[None], axis=1) + log_lik[:, k]
        c = logsumexp(a, axis=1, keepdims=True)
        log_alpha[:, k] = prev = a - c
        log_ev += c[:, 0]
    log_beta = np.zeros((B, T, M))
    for k in range(T - 2, -1, -1):
        b = logsumexp(log_pi[None] + (log_lik[:, k + 1] + log_beta[:, k + 1])[:, None, :], axis=2)
        log_beta[:, k] = b - logsumexp(b, axis=1, keepdims=True)
    return log_alpha, log_beta, log_ev


def forward_backward(log_lik: np.ndarray, log_pi: np.ndarray, log_prior: np.ndarray,
                     kernel: str | None = None) -> Posterior:
    """HMM forward-backward over stored per-mode log-likelihoods.

    log_lik: [B, T, M] emission log-likelihoods for the modes m_1..m_T;
    log_prior: [B, M] or [M], the distribution of the mode *before* m_1 (the IMM's
    initial mu), so that ``p(m_1) = prior @ Pi`` exactly as the IMM mixes.
    The forward pass reproduces the IMM's mu.  ``kernel``: as :func:`imm_step`'s (the
    compiled passes equal numpy's to rounding, docs/inference.md)."""
    kernel = fused.resolve_kernel(kernel)
    log_alpha, log_beta, log_ev = _passes(log_lik, log_pi, log_prior, kernel)
    if kernel == "fused":
        g = np.empty(log_alpha.shape)
        fused.smoothed(log_alpha, log_beta, g)
    else:
        g = log_alpha + log_beta
        g -= logsumexp(g, axis=2, keepdims=True)
    return Posterior(np.exp(log_alpha), np.exp(g), log_ev)


def viterbi(log_lik: np.ndarray, log_pi: np.ndarray, log_prior: np.ndarray, kernel: str | None = None) -> np.ndarray:
    """Most probable mode sequence [B, T] (same model as :func:`forward_backward`;
    ``kernel`` as there; ties go to the lowest mode on both paths)."""
    B, T, M = log_lik.shape
    log_prior = np.broadcast_to(log_prior, (B, M))
    if fused.resolve_kernel(kernel) == "fused":
        path = np.empty((B, T), np.int64)
        fused.viterbi(np.ascontiguousarray(log_lik, dtype=float), np.ascontiguousarray(log_pi, dtype=float),
                      np.ascontiguousarray(log_prior, dtype=float), path)
        return path
    delta = logsumexp(log_prior[:, :, None] + log_pi[None], axis=1) + log_lik[:, 0]
    back = np.empty((B, T, M), np.int64)
    for k in range(1, T):
        cand = delta[:, :, None] + log_pi[None]  # [B, i, j]
        back[:, k] = np.argmax(cand, axis=1)
        delta = np.take_along_axis(cand, back[:, k][:, None, :], axis=1)[:, 0] + log_lik[:, k]
    path = np.empty((B, T), np.int64)
    path[:, -1] = np.argmax(delta, axis=1)
    for k in range(T - 1, 0, -1):
        path[:, k - 1] = np.take_along_axis(back[:, k], path[:, k][:, None], axis=1)[:, 0]
    return path


def em_transition(log_lik: np.ndarray, log_pi: np.ndarray, log_prior: np.ndarray,
                  mask: np.ndarray | None = None, floor: float = 1e-6, kernel: str | None = None) -> np.ndarray:
    """One Baum-Welch M-step for Pi on fixed emissions: expected transition counts
    sum_k xi_k(i, j) over valid consecutive steps, rows normalised (counts floored at
    ``floor``).  mask: [B, T] valid steps.  ``kernel``: the passes' (:func:`forward_backward`)."""
    B, T, M = log_lik.shape
    log_alpha, log_beta, _ = _passes(log_lik, log_pi, log_prior, kernel)
    valid = np.ones((B, T), bool) if mask is None else mask
    counts = np.zeros((M, M))
    for k in range(T - 1):
        xi = log_alpha[:, k, :, None] + log_pi[None] + (log_lik[:, k + 1] + log_beta[:, k + 1])[:, None, :]
        xi = np.exp(xi - logsumexp(xi.reshape(B, -1), axis=1)[:, None, None])
        counts += xi[valid[:, k] & valid[:, k + 1]].sum(axis=0)
    counts = np.maximum(counts, floor)
    return counts / counts.sum(axis=1, keepdims=True)


# ----------------------------------------------------------------- per-step labels
class Labels(NamedTuple):
    """Per-step inference of the controller applied at step k (see module doc)."""

    mu_online: np.ndarray  # [B, T, M] the paper's online posterior: mu after z(k)
    mu_lagged: np.ndarray  # [B, T, M] one-step fixed lag: mu after z(k+1)
    mu_smoothed: np.ndarray  # [B, T, M] forward-backward posterior of controller(k)
    online: np.ndarray  # [B, T] argmax mu_online (the paper's f*_k)
    lagged: np.ndarray  # [B, T] argmax mu_lagged
    smoothed: np.ndarray  # [B, T] argmax mu_smoothed
    viterbi: np.ndarray  # [B, T]
    x_hat: np.ndarray  # [B, T, n] filtered estimate of x(k)
    log_pi: np.ndarray  # [M, M] the transition matrix used (EM-estimated if asked)
    #: [B, 3] over each sequence's valid steps (final pass): mode predictions whose safety
    #: filter solved a QP, found it infeasible (safe stop predicted), did not converge
    filter_counts: np.ndarray


def label_sequence(z: np.ndarray, e_hat: np.ndarray, model: IMMModel, em_iterations: int = 0,
                   lengths: np.ndarray | None = None, kernel: str | None = None) -> Labels:
    """Filter, smooth and decode sequences z [B, T, n], e_hat [B, T, n_intruders, 2].

    One missing frame is appended, so that the one-step-lag posterior (mu after
    z(k+1)) exists for every k (the last one: the one-step prediction).  With
    ``em_iterations`` > 0, Pi is re-estimated by Baum-Welch on the IMM's per-mode
    likelihoods and the IMM re-run.  ``lengths`` [B]: valid steps per sequence
    (z after them must be NaN; e_hat finite): each is filtered to its appended frame
    only, so its online and lagged posteriors after that are NaN (their labels
    meaningless) and its smoothed and Viterbi ones those of missing frames.
    ``kernel``: as :func:`imm_step`'s."""
    B, T, n = z.shape
    M = model.log_pi.shape[0]
    z_ext = np.concatenate([z, np.full((B, 1, n), np.nan)], axis=1)
    e_ext = np.concatenate([e_hat, e_hat[:, -1:]], axis=1)
    mask = np.ones((B, T), bool) if lengths is None else np.arange(T)[None] < np.asarray(lengths)[:, None]
    log_prior = np.full(M, -np.log(M))
    # each sequence filtered to its appended frame only: after it, the log-likelihoods
    # (all the smoothing reads there) are 0, as those of missing frames are
    steps = None if lengths is None else np.asarray(lengths, np.int64) + 1
    for _ in range(em_iterations):
        res = imm_filter(z_ext, e_ext, model, keep_covariance=False, kernel=kernel, lengths=steps)
        pi = em_transition(res.log_lik[:, 1:], model.log_pi, log_prior, mask, kernel=kernel)
        model = model._replace(log_pi=np.log(pi))
    res = imm_filter(z_ext, e_ext, model, keep_covariance=False, kernel=kernel, lengths=steps)
    emis = res.log_lik[:, 1:]  # emission of controller(k) = likelihood of z(k+1)
    post = forward_backward(emis, model.log_pi, log_prior, kernel)
    online, lagged = res.mu[:, :T], res.mu[:, 1:]
    # the prediction into step k + 1 is controller(k)'s: counted for the valid k
    counts = (res.filter_counts[:, 1:].astype(np.int64) * mask[..., None]).sum(axis=1)
    return Labels(online, lagged, post.smoothed, online.argmax(-1), lagged.argmax(-1), post.smoothed.argmax(-1),
                  viterbi(emis, model.log_pi, log_prior, kernel), res.x_hat[:, :T], model.log_pi, counts)
