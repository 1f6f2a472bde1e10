"""The IMM filter bank against independent references."""
import itertools

import numpy as np
import pytest

from lfo import config
from lfo.inference import imm, linalg
from lfo.world.controllers import LEADER_FOLLOWER, STAR, WEDGE, Library
from lfo.world.expert import Expert
from lfo.inference.labelling import build_model
from tests.oracle import filterpy_imm, run_filterpy
from lfo.world.mission import run_mission
from lfo.inference.validation import switching_sequences


@pytest.fixture(scope="module")
def sequences(cfg):
    """Sequences from the real controller library: random switching, noisy z, e_hat."""
    return switching_sequences(cfg, n=2, duration_s=12.0, min_sojourn_s=1.0, rate=0.5)


def test_batched_linalg_matches_numpy():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 4, 10, 10))
    S = A @ np.swapaxes(A, -1, -2) + 10 * np.eye(10)
    L = np.linalg.cholesky(S)
    np.testing.assert_allclose(linalg.lower_inverse(L), np.linalg.inv(L), rtol=1e-10, atol=1e-12)


def test_transition_convention():
    pi = imm.transition_matrix(5, 0.9)
    np.testing.assert_allclose(pi.sum(axis=1), 1.0)  # rows = "from"
    assert pi[2, 2] == 0.9 and pi[2, 0] == pytest.approx(0.025)
    lopsided = np.array([[0.9, 0.1], [0.5, 0.5]])
    # with mu = (1, 0) the predicted probability of mode 1 is P(1 | 0) = Pi[0, 1]
    log_cbar = imm.logsumexp(np.log(lopsided)[None] + np.log(np.array([[1.0, 1e-300]]))[:, :, None], axis=1)
    np.testing.assert_allclose(np.exp(log_cbar[0]), [0.9, 0.1], atol=1e-12)
    with pytest.raises(ValueError):
        imm.transition_matrix(5, 1.0)


@pytest.mark.parametrize("motion_model", ["nominal", "safety_filtered"])
def test_matches_filterpy_imm(cfg, sequences, motion_model):
    model = build_model(config.replace(cfg, **{"imm.motion_model": motion_model}))
    assert (model.barrier is None) == (motion_model == "nominal")
    pi = np.exp(model.log_pi)
    res = imm.imm_filter(sequences.z, sequences.e_hat, model)
    for b in range(sequences.z.shape[0]):
        mu_f, x_f = run_filterpy(model.library, model.dt, pi, model.Q, model.R, sequences.z[b], sequences.e_hat[b],
                                 model.barrier)
        np.testing.assert_allclose(res.mu[b], mu_f, rtol=0, atol=1e-10)
        np.testing.assert_allclose(res.x_hat[b], x_f, rtol=0, atol=1e-10)
    # and the filter is informative: over twice the 0.2 of guessing among five controllers
    # (12 s of switching every ~3 s; star, wedge and leader-follower, compact at the
    # default formation sizes, are often confused by the nominal models: 0.51 measured)
    lab = imm.label_sequence(sequences.z, sequences.e_hat, model)
    assert (lab.online == sequences.controller).mean() > 0.4


def test_safety_filtered_matches_filterpy_on_a_real_mission(cfg):
    """A demonstration mission (the expert, lfo's simulator, barrier active on most star,
    wedge and leader-follower steps): filterpy with the same safety-filtered transition
    (quadprog, the KKT Jacobian of tests/oracle.py) gives lfo's mu and x_hat to 1e-10, and
    the safety-filtered models recognise the controllers better than the nominal ones."""
    short = config.replace(cfg, **{"mission.max_steps": 900})
    rec = run_mission(short, 6, Expert(short))
    used = np.bincount(rec.controller, minlength=5)
    assert (used[[LEADER_FOLLOWER, WEDGE, STAR]] > 40).all() and rec.barrier_intervened.mean() > 0.3
    z, e = rec.z.reshape(1, len(rec.z), -1), rec.e_hat[None]
    model = build_model(cfg)
    assert model.barrier is not None  # the default
    res = imm.imm_filter(z, e, model)
    mu_f, x_f = run_filterpy(model.library, model.dt, np.exp(model.log_pi), model.Q, model.R, z[0], e[0],
                             model.barrier)
    np.testing.assert_allclose(res.mu[0], mu_f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(res.x_hat[0], x_f, rtol=0, atol=1e-10)
    filtered = imm.label_sequence(z, e, model).smoothed[0]
    nominal = imm.label_sequence(z, e, model._replace(barrier=None)).smoothed[0]
    assert (filtered == rec.controller).mean() > (nominal == rec.controller).mean() + 0.1


def test_underflow_keeps_the_ranking(cfg, sequences):
    model = build_model(cfg)
    z, e = sequences.z[:1, :40].copy(), sequences.e_hat[:1, :40]
    z[0, 30] += 0.6  # an outlier of 60 sigma: every mode's likelihood < 1e-308
    res = imm.imm_filter(z, e, model)
    assert (res.log_lik[0, 30] < np.log(1e-308)).all()
    assert res.log_lik[0, 30].max() - res.log_lik[0, 30].min() > 1.0  # the modes still differ
    # lfo: the posterior follows the likelihood ranking, not the prior
    expected = res.log_lik[0, 30] + res.log_cbar[0, 30]
    assert np.argmax(res.mu[0, 30]) == np.argmax(expected)
    # filterpy floors every likelihood at the same value and returns the prior cbar
    f = filterpy_imm(model.library, model.dt, np.exp(model.log_pi), model.Q, model.R, z[0, 0])
    for k in range(1, 31):
        for flt in f.filters:
            flt.e_hat = e[0, k - 1]
        f.predict()
        cbar = f.cbar.copy()
        f.update(z[0, k])
    np.testing.assert_allclose(f.mu, cbar / cbar.sum(), atol=1e-12)
    assert not np.allclose(res.mu[0, 30], f.mu, atol=1e-3)


def test_missing_frames_are_predicted(cfg, sequences):
    model = build_model(cfg)
    z = sequences.z[:1, :60].copy()
    z[0, 20:25] = np.nan
    res = imm.imm_filter(z, sequences.e_hat[:1, :60], model)
    assert np.isfinite(res.x_hat).all() and np.isfinite(res.mu).all()
    np.testing.assert_array_equal(res.log_lik[0, 20:25], 0.0)
    # prediction only: the mode probabilities are the mixing prediction
    np.testing.assert_allclose(res.mu[0, 21], np.exp(res.log_cbar[0, 21]), atol=1e-12)
    lab = imm.label_sequence(z, sequences.e_hat[:1, :60], model)
    assert lab.smoothed.shape == (1, 60)


def test_forward_pass_equals_the_imm(cfg, sequences):
    model = build_model(cfg)
    res = imm.imm_filter(sequences.z, sequences.e_hat, model)
    M = model.log_pi.shape[0]
    post = imm.forward_backward(res.log_lik[:, 1:], model.log_pi, np.full(M, -np.log(M)))
    np.testing.assert_allclose(post.filtered, res.mu[:, 1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(post.smoothed.sum(-1), 1.0)


def _brute_force(log_lik, log_pi, log_prior):
    T, M = log_lik.shape
    best, best_path, joint = -np.inf, None, {}
    for path in itertools.product(range(M), repeat=T):
        lp = imm.logsumexp(log_prior + log_pi[:, path[0]], axis=0) + log_lik[0, path[0]]
        for k in range(1, T):
            lp += log_pi[path[k - 1], path[k]] + log_lik[k, path[k]]
        joint[path] = lp
        if lp > best:
            best, best_path = lp, path
    return np.array(best_path), joint


def test_viterbi_and_smoother_equal_brute_force():
    rng = np.random.default_rng(5)
    M, T = 3, 6
    pi = rng.dirichlet(np.ones(M) * 2, size=M)
    log_pi, log_prior = np.log(pi), np.log(rng.dirichlet(np.ones(M)))
    log_lik = rng.normal(0, 2, (1, T, M))
    path = imm.viterbi(log_lik, log_pi, log_prior)[0]
    ref, joint = _brute_force(log_lik[0], log_pi, log_prior)
    np.testing.assert_array_equal(path, ref)
    post = imm.forward_backward(log_lik, log_pi, log_prior)
    logs = np.array(list(joint.values()))
    Z = imm.logsumexp(logs, axis=0)
    for k in range(T):
        marg = np.zeros(M)
        for p, lp in joint.items():
            marg[p[k]] += np.exp(lp - Z)
        np.testing.assert_allclose(post.smoothed[0, k], marg, atol=1e-12)
    np.testing.assert_allclose(post.log_evidence[0], Z, atol=1e-10)


def test_one_mode_is_a_plain_ekf(cfg, sequences):
    lib = Library.from_config(cfg)
    j = 3
    model = imm.make_model(lib, cfg.robot.dt, np.ones((1, 1)), cfg.imm.process_std, cfg.noise.sigma_z)

    class One:  # the library restricted to controller j
        n = lib.n

        def bank(self, p, e):
            return lib.bank(np.repeat(p, 5, axis=-3), e)[0][..., j:j + 1, :, :], \
                lib.bank(np.repeat(p, 5, axis=-3), e)[1][..., j:j + 1, :, :, :, :]
    model = model._replace(library=One())
    z, e = sequences.z[:1, :50], sequences.e_hat[:1, :50]
    res = imm.imm_filter(z, e, model)
    n = z.shape[-1]
    x, P = z[0, 0].copy(), model.R.copy()
    for k in range(1, 50):
        u, J = lib.saturated_with_jacobian(j, x.reshape(lib.n, 2), e[0, k - 1])
        F = np.eye(n) + cfg.robot.dt * J.reshape(n, n)
        x = x + cfg.robot.dt * u.reshape(n)
        P = F @ P @ F.T + model.Q
        S = P + model.R
        K = P @ np.linalg.inv(S)
        x = x + K @ (z[0, k] - x)
        P = (np.eye(n) - K) @ P @ (np.eye(n) - K).T + K @ model.R @ K.T
        np.testing.assert_allclose(res.x_hat[0, k], x, atol=1e-12)
        np.testing.assert_allclose(res.P_hat[0, k], P, atol=1e-14)
    np.testing.assert_allclose(res.mu, 1.0)


def test_em_recovers_a_sticky_transition_matrix():
    rng = np.random.default_rng(11)
    M, T = 3, 4000
    true_pi = np.array([[0.97, 0.02, 0.01], [0.03, 0.95, 0.02], [0.02, 0.02, 0.96]])
    s = [0]
    for _ in range(T - 1):
        s.append(rng.choice(M, p=true_pi[s[-1]]))
    s = np.array(s)
    means = np.eye(M) * 2.0
    obs = means[s] + rng.normal(0, 1.0, (T, M))
    log_lik = -0.5 * ((obs[:, None, :] - means[None]) ** 2).sum(-1)  # [T, M]
    log_pi = np.log(imm.transition_matrix(M, 0.8))
    for _ in range(30):
        log_pi = np.log(imm.em_transition(log_lik[None], log_pi, np.full(M, -np.log(M))))
    np.testing.assert_allclose(np.exp(log_pi), true_pi, atol=0.02)


def test_safety_filter_events_are_counted(cfg, sequences):
    """Every mode prediction whose safety filter solved a QP is counted (and infeasible or
    unconverged ones apart); the nominal models count nothing."""
    model = build_model(cfg)
    res = imm.imm_filter(sequences.z, sequences.e_hat, model, keep_covariance=False)
    assert (res.filter_counts[:, 0] == 0).all() and res.filter_counts[..., 0].sum() > 100
    assert res.filter_counts[..., 1:].sum() == 0  # distinct robots: always feasible, always converged
    # labels count the predictions out of every valid step k: those into 1..T-1 and the one
    # into the frame label_sequence appends (controller(T-1)'s), at most one per mode
    lab = imm.label_sequence(sequences.z, sequences.e_hat, model)
    extra = lab.filter_counts - res.filter_counts[:, 1:].sum(axis=1)
    assert ((extra >= 0) & (extra <= 5)).all()
    short = imm.label_sequence(sequences.z, sequences.e_hat, model, lengths=np.array([100, 50]))
    within = imm.imm_filter(sequences.z[:, :101], sequences.e_hat[:, :101], model, keep_covariance=False)
    np.testing.assert_array_equal(short.filter_counts[0], within.filter_counts[0, 1:101].sum(axis=0))
    nominal = imm.imm_filter(sequences.z, sequences.e_hat, model._replace(barrier=None), keep_covariance=False)
    assert nominal.filter_counts.sum() == 0


def _lopsided_pi(M, seed):
    """A random asymmetric transition matrix (rows sum to 1), as Baum-Welch estimates them."""
    rng = np.random.default_rng(seed)
    pi = rng.uniform(0.02, 1.0, (M, M)) + np.diag(rng.uniform(1.0, 4.0, M))
    pi /= pi.sum(axis=1, keepdims=True)
    assert np.abs(pi - pi.T).max() > 0.1
    return pi


def _filterpy_steps(model, pi, z, e):
    """filterpy's IMM over one sequence z [T, n]: mu after each z(k) (row 0: the prior),
    the per-mode log-likelihoods of z(k) (row 0: zeros) and the prediction cbar into a frame
    after the last (with the last e_hat), as label_sequence's appended frame."""
    f = filterpy_imm(model.library, model.dt, pi, model.Q, model.R, z[0], model.barrier)
    T, M = len(z), pi.shape[0]
    mu, ll = np.empty((T, M)), np.zeros((T, M))
    mu[0] = f.mu
    for k in range(1, T):
        for m in f.filters:
            m.e_hat = e[k - 1]
        f.predict()
        f.update(z[k])
        mu[k], ll[k] = f.mu, [m.log_likelihood for m in f.filters]
    for m in f.filters:
        m.e_hat = e[T - 1]
    f.predict()
    return mu, ll, f.cbar.copy()


@pytest.mark.parametrize("kernel", ["numpy", "fused"])
def test_asymmetric_pi_matches_filterpy(cfg, sequences, kernel):
    """Mixing reads Pi[i, j] = P(j now | i before): with a lopsided Pi (every other test of
    the filter uses the symmetric default) both kernels give filterpy's mu and x_hat; with
    Pi transposed mu moves by tenths."""
    model = build_model(config.replace(cfg, **{"imm.motion_model": "nominal"}), pi=_lopsided_pi(5, 1))
    pi = np.exp(model.log_pi)
    z, e = sequences.z[:1, :60], sequences.e_hat[:1, :60]
    res = imm.imm_filter(z, e, model, kernel=kernel)
    mu_f, x_f = run_filterpy(model.library, model.dt, pi, model.Q, model.R, z[0], e[0])
    np.testing.assert_allclose(res.mu[0], mu_f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(res.x_hat[0], x_f, rtol=0, atol=1e-10)
    # one step at a time (imm_step: the numpy path, or the fused step without the whole-run kernel)
    state = imm.initial_state(z[:, 0], model)
    for k in range(1, 20):
        step = imm.imm_step(state, z[:, k], e[:, k - 1], model, kernel=kernel)
        state = step.state
        np.testing.assert_allclose(np.exp(state.log_mu[0]), mu_f[k], rtol=0, atol=1e-10)
    transposed = imm.imm_filter(z, e, model._replace(log_pi=model.log_pi.T.copy()), kernel=kernel)
    assert np.abs(transposed.mu - res.mu).max() > 0.05


@pytest.mark.parametrize("kernel", ["numpy", "fused"])
def test_label_alignment_by_hand(cfg, sequences, kernel):
    """label_sequence's per-step posteriors of controller(k) against filterpy run by hand
    (docs/inference.md): online = mu after z(k) (row 0: the prior), lagged = mu after
    z(k+1) and, for the last step, the prediction into the appended frame; smoothed and
    Viterbi = brute force over every mode path with emissions e(k) = log Lambda(z(k+1))
    (0 for the appended frame), prior uniform before m_0."""
    model = build_model(config.replace(cfg, **{"imm.motion_model": "nominal"}), pi=_lopsided_pi(5, 2))
    pi = np.exp(model.log_pi)
    T = 6
    z, e = sequences.z[:1, 40:40 + T], sequences.e_hat[:1, 40:40 + T]
    lab = imm.label_sequence(z, e, model, kernel=kernel)
    mu_f, ll_f, cbar = _filterpy_steps(model, pi, z[0], e[0])
    np.testing.assert_allclose(lab.mu_online[0], mu_f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(lab.mu_lagged[0, :-1], mu_f[1:], rtol=0, atol=1e-10)
    np.testing.assert_allclose(lab.mu_lagged[0, -1], cbar, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(lab.online[0], mu_f.argmax(-1))
    np.testing.assert_array_equal(lab.lagged[0], np.vstack([mu_f[1:], cbar]).argmax(-1))
    assert np.abs(np.diff(mu_f, axis=0)).max() > 1e-3  # a shift by one step would show
    emis = np.vstack([ll_f[1:], np.zeros((1, 5))])
    best, joint = _brute_force(emis, model.log_pi, np.full(5, -np.log(5)))
    logs = np.array(list(joint.values()))
    Z = imm.logsumexp(logs, axis=0)
    marg = np.zeros((T, 5))
    for path, lp in joint.items():
        marg[np.arange(T), path] += np.exp(lp - Z)
    np.testing.assert_allclose(lab.mu_smoothed[0], marg, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(lab.viterbi[0], best)
    np.testing.assert_allclose(lab.x_hat[0, 1:], run_filterpy(model.library, model.dt, pi, model.Q, model.R, z[0],
                                                              e[0])[1][1:], rtol=0, atol=1e-10)


def test_em_step_equals_brute_force_expected_counts():
    """One Baum-Welch M-step: the expected transition counts sum_k P(m_k = i, m_k+1 = j | all)
    over the valid consecutive steps, by enumeration of every mode path, normalised per row
    ("from" i); floored at 1e-6 before normalising."""
    rng = np.random.default_rng(8)
    M, T = 3, 6
    log_pi = np.log(rng.dirichlet(np.ones(M) * 2, size=M))
    log_prior = np.log(rng.dirichlet(np.ones(M)))
    log_lik = rng.normal(0, 2, (1, T, M))
    mask = np.ones((1, T), bool)
    mask[0, 4] = False  # the transitions into and out of step 4 are not counted
    _, joint = _brute_force(log_lik[0], log_pi, log_prior)
    Z = imm.logsumexp(np.array(list(joint.values())), axis=0)
    counts = np.zeros((M, M))
    for path, lp in joint.items():
        for k in range(T - 1):
            if mask[0, k] and mask[0, k + 1]:
                counts[path[k], path[k + 1]] += np.exp(lp - Z)
    counts = np.maximum(counts, 1e-6)
    want = counts / counts.sum(axis=1, keepdims=True)
    for kernel in ("numpy", "fused"):
        got = imm.em_transition(log_lik, log_pi, log_prior, mask, kernel=kernel)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.abs(want.sum(axis=0) - 1).max() > 0.05  # rows, not columns, sum to 1


@pytest.mark.filterwarnings("ignore:divide by zero encountered in log:RuntimeWarning")  # log 0 = -inf
def test_an_unreachable_mode_has_probability_zero_in_the_smoother():
    """A Pi with a zero column (a mode no mode switches to; Baum-Welch can drive counts
    there): logsumexp over all -inf is -inf, not NaN, so that mode has probability 0 in the
    forward pass, the smoother and Viterbi, on both kernels."""
    rng = np.random.default_rng(4)
    pi = imm.transition_matrix(4, 0.7)
    pi[:, 3] = 0.0
    pi /= pi.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        log_pi = np.log(pi)
    ll = rng.normal(-5.0, 2.0, (2, 30, 4))
    prior = np.full(4, -np.log(4))
    for kernel in ("numpy", "fused"):
        post = imm.forward_backward(ll, log_pi, prior, kernel=kernel)
        for f in (post.filtered, post.smoothed):
            assert np.isfinite(f).all() and (f[..., 3] == 0).all()
        assert np.isfinite(post.log_evidence).all()
        assert (imm.viterbi(ll, log_pi, prior, kernel=kernel) != 3).all()
        em = imm.em_transition(ll, log_pi, prior, kernel=kernel)
        assert np.isfinite(em).all() and (em[:3, 3] <= 1e-6).all()  # only the floor's mass
