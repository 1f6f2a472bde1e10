"""The fused IMM kernels (lfo/inference/fused.py) against the plain numpy path and
filterpy: random small cases with an asymmetric transition matrix and dropped frames,
the compiled bank against the library's, the fallbacks."""
import numpy as np
import pytest

from lfo import config
from lfo.inference import fused, imm, safety
from lfo.inference.labelling import build_model
from lfo.world.controllers import Library
from tests.conftest import with_sixth
from tests.oracle import filterpy_imm

pytestmark = pytest.mark.skipif(not fused.available(), reason="numba is not installed")


def _random_case(cfg, seed, B=3, T=80, drop=0.15, spread=0.03):
    """Teams near a formation with noise, intruders anywhere (inside r_r, in the band,
    far), frames dropped at random (never the first)."""
    rng = np.random.default_rng(seed)
    lib = Library.from_config(cfg)
    N = lib.n
    shape = lib.controllers[rng.integers(len(lib))].shape() * rng.uniform(0.5, 0.8)  # compact: barrier on
    start = rng.uniform(-0.6, 0.6, (B, 1, 1, 2)) + shape[None, None]
    walk = np.cumsum(rng.normal(0, 0.004, (B, T, N, 2)), axis=1)
    z = (start + walk + rng.normal(0, spread / 3, (B, T, N, 2))).reshape(B, T, 2 * N)
    z[:, 1:][rng.uniform(size=(B, T - 1)) < drop] = np.nan
    e = rng.uniform(-1.3, 1.3, (B, T, cfg.intruders.n_intruders, 2))
    return z, e


def _asymmetric_pi(M, rng):
    pi = rng.uniform(0.02, 1.0, (M, M)) + np.diag(rng.uniform(2.0, 8.0, M))
    pi /= pi.sum(axis=1, keepdims=True)
    assert not np.allclose(pi, pi.T)
    return pi


@pytest.mark.parametrize("motion_model", ["nominal", "safety_filtered"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fused_equals_numpy_on_random_cases(cfg, motion_model, seed):
    c = config.replace(cfg, **{"imm.motion_model": motion_model})
    z, e = _random_case(c, seed)
    pi = _asymmetric_pi(5, np.random.default_rng(seed + 100))
    model = build_model(c, pi=pi)
    ref = imm.imm_filter(z, e, model, kernel="numpy")
    new = imm.imm_filter(z, e, model, kernel="fused")
    for f in ("mu", "log_cbar", "x_hat", "P_hat"):
        np.testing.assert_allclose(getattr(new, f), getattr(ref, f), rtol=0, atol=1e-12, err_msg=f)
    # log Lambda = -(chi2 + ...)/2 with chi2 = |L^-1 (z - x^-)|^2: one ulp of x (2e-16 m) in
    # an innovation of 1 cm moves chi2 ~ 30 by ~1e-12, so the log-likelihoods agree to
    # 1e-12 relative to their size (docs/inference.md, "The fused IMM step")
    np.testing.assert_allclose(new.log_lik, ref.log_lik, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(new.filter_counts, ref.filter_counts)
    if motion_model == "safety_filtered":
        assert new.filter_counts[..., 0].sum() > 0  # the QP ran
    # and the labels over it (smoothed, Viterbi) are the same
    a = imm.label_sequence(z, e, model, kernel="numpy")
    b = imm.label_sequence(z, e, model, kernel="fused")
    for m in ("online", "lagged", "smoothed", "viterbi"):
        np.testing.assert_array_equal(getattr(a, m), getattr(b, m))


def test_fused_equals_filterpy_with_an_asymmetric_pi_and_dropped_frames(cfg):
    z, e = _random_case(cfg, 7, B=1, T=60, drop=0.2)
    model = build_model(cfg, pi=_asymmetric_pi(5, np.random.default_rng(3)))
    res = imm.imm_filter(z, e, model, kernel="fused")
    # filterpy, a dropped frame: the prediction alone (each filter's prior, mu = cbar)
    f = filterpy_imm(model.library, model.dt, np.exp(model.log_pi), model.Q, model.R, z[0, 0], model.barrier)
    mu_f, x_f = np.empty(res.mu[0].shape), np.empty(res.x_hat[0].shape)
    mu_f[0], x_f[0] = f.mu, z[0, 0]
    for k in range(1, z.shape[1]):
        for m in f.filters:
            m.e_hat = e[0, k - 1]
        f.predict()
        if np.isnan(z[0, k]).any():
            f.mu = f.cbar.copy()
            for m in f.filters:
                m.x, m.P = m.x_prior.copy(), m.P_prior.copy()
            f._compute_mixing_probabilities()  # what filterpy's update ends with
            f._compute_state_estimate()
        else:
            f.update(z[0, k])
        mu_f[k], x_f[k] = f.mu, f.x
    assert np.isnan(z[0]).any(axis=-1).sum() > 5
    np.testing.assert_allclose(res.mu[0], mu_f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(res.x_hat[0], x_f, rtol=0, atol=1e-10)


def test_compiled_bank_equals_the_librarys(cfg):
    lib = Library.from_config(cfg)
    assert fused.compiled_bank_spec(lib) is not None
    rng = np.random.default_rng(5)
    B, M, N = 40, len(lib), lib.n
    x0 = rng.uniform(-1.2, 1.2, (B, M, 2 * N)) * rng.uniform(0.05, 1.0, (B, 1, 1))
    for radius in (0.3, 0.75, 1.2):  # intruders inside r_r, in the band, outside r_R
        e = rng.normal(size=(B, cfg.intruders.n_intruders, 2))
        e *= radius * rng.uniform(0.7, 1.3, (B, e.shape[1], 1)) / np.linalg.norm(e, axis=-1, keepdims=True)
        u0, J0 = fused.bank(lib, x0, e, compiled=False)
        u1, J1 = fused.bank(lib, x0, e, compiled=True)
        np.testing.assert_allclose(u1, u0, rtol=0, atol=1e-13)
        np.testing.assert_allclose(J1, J0, rtol=1e-13, atol=1e-12)


def test_a_user_controller_keeps_the_numpy_bank_inside_the_fused_filter(cfg):
    six = with_sixth(cfg)
    model = build_model(six)
    assert fused.compiled_bank_spec(model.library) is None
    z, e = _random_case(six, 11, B=2, T=40)
    ref = imm.imm_filter(z, e, model, kernel="numpy")
    new = imm.imm_filter(z, e, model, kernel="fused")
    np.testing.assert_allclose(new.mu, ref.mu, rtol=0, atol=1e-12)
    np.testing.assert_allclose(new.x_hat, ref.x_hat, rtol=0, atol=1e-12)


def test_projection_kernel_equals_the_numpy_solver(cfg):
    """The compiled QP and Jacobian against lfo.inference.safety on compact teams (many
    active rows, both branches of alpha), statuses included."""
    rng = np.random.default_rng(2)
    K, N = 300, cfg.team.n_robots
    p = rng.uniform(-0.2, 0.2, (K, N, 2))
    u0 = rng.normal(0, 0.15, (K, N, 2))
    J0 = rng.normal(0, 1.0, (K, N, 2, N, 2))
    ref = safety.filter_with_jacobian(u0, J0, p, cfg.barrier)
    from lfo.world.robot import pair_indices
    ii, jj = (np.ascontiguousarray(a, np.int64) for a in pair_indices(N))
    m, n = len(ii), 2 * N
    qp, dims = fused._qp_scratch(n, m), fused.state_dims(n)
    u, J = np.empty(n), np.empty((n, n))
    bar = cfg.barrier
    for k in range(K):
        st = fused._safety_filter(dims, u0[k].reshape(n), J0[k].reshape(n, n), p[k].reshape(n), ii, jj, bar.gamma,
                                  bar.recovery_rate, bar.safety_radius ** 2, u, J, qp)
        assert st == (ref.status[k] if ref.intervened[k] else fused.FILTER_UNTOUCHED)
        uk, Jk = (u0[k].reshape(n), J0[k].reshape(n, n)) if st == fused.FILTER_UNTOUCHED else (u, J)  # untouched: u0, J0 stand
        np.testing.assert_allclose(uk, ref.u[k].reshape(n), rtol=0, atol=1e-12)
        np.testing.assert_allclose(Jk, ref.J[k].reshape(n, n), rtol=1e-10, atol=1e-10)
    assert ref.intervened.mean() > 0.5


def test_safe_screen_implies_the_exact_test(cfg):
    """fused._clearly_safe (h * h * h, four terms) may say True only where the exact row
    test (pow, the dense rows) finds no violation above 1e-12: commands scaled so that a
    row sits just above, at and just below the threshold, and far inside."""
    from lfo.world.robot import pair_indices
    rng = np.random.default_rng(5)
    N, bar = cfg.team.n_robots, cfg.barrier
    ii, jj = (np.ascontiguousarray(a, np.int64) for a in pair_indices(N))
    m, n = len(ii), 2 * N
    A, b, diff, slope = np.empty((m, n)), np.empty(m), np.empty((m, 2)), np.empty(m)
    s = np.empty(m)
    said, exact_safe = [], []
    for _ in range(400):
        x = rng.uniform(-0.6, 0.6, n)
        u0 = rng.normal(0, 0.1, n)
        fused._pair_rows(x, ii, jj, bar.gamma, bar.recovery_rate, bar.safety_radius ** 2, A, b, diff, slope)
        # scale u0 so that its worst row's scaled violation is a chosen value near 1e-12
        au = A @ u0
        p = int(np.argmax((au - b) / (1 + np.abs(b))))
        target = rng.choice([2e-12, 1.0001e-12, 1e-12, 0.9999e-12, 0.5e-12, 0.4e-12, -1.0])
        if au[p] != 0:
            u0 = u0 * (b[p] + target * (1 + abs(b[p]))) / au[p]
        fused._violations(fused.state_dims(n), A, b, u0, s)
        ok = bool((s <= 1e-12).all())
        screen = fused._clearly_safe(u0, x, ii, jj, bar.gamma, bar.recovery_rate, bar.safety_radius ** 2)
        said.append(screen)
        exact_safe.append(ok)
        assert not screen or ok
    assert any(said) and not all(said) and not all(exact_safe)


def test_kernel_choice(monkeypatch):
    monkeypatch.delenv(fused.KERNEL_ENV, raising=False)
    assert fused.resolve_kernel(None) == "fused"
    assert fused.resolve_kernel("numpy") == "numpy"
    monkeypatch.setenv(fused.KERNEL_ENV, "numpy")
    assert fused.resolve_kernel(None) == "numpy"
    assert fused.resolve_kernel("fused") == "fused"  # the argument wins
    monkeypatch.setenv(fused.KERNEL_ENV, "fast")
    with pytest.raises(ValueError, match="LFO_IMM_KERNEL"):
        fused.resolve_kernel(None)


def test_same_bytes_run_to_run(cfg):
    z, e = _random_case(cfg, 4, B=2, T=50)
    model = build_model(cfg)
    a = imm.imm_filter(z, e, model, kernel="fused")
    b = imm.imm_filter(z, e, model, kernel="fused")
    # and alone vs in a batch: the kernels loop over episodes independently
    c = imm.imm_filter(z[1:], e[1:], model, kernel="fused")
    for f in ("mu", "log_lik", "x_hat", "P_hat"):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes()
        assert getattr(a, f)[1:].tobytes() == getattr(c, f).tobytes()


def _emissions(rng, B=3, T=120, M=5):
    """Per-mode log-likelihoods with sojourns (the true mode's a few nats above the
    others), some all-zero rows (missing frames) and an outlier row."""
    truth = np.repeat(rng.integers(M, size=(B, T // 10 + 1)), 10, axis=1)[:, :T]
    ll = rng.normal(-30.0, 2.0, (B, T, M))
    ll += 4.0 * (np.arange(M)[None, None] == truth[..., None])
    ll[:, 1::17] = 0.0
    ll[0, 40] -= 900.0  # every mode far below: exp underflows without the max shift
    return ll


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("zeros", [False, True])
def test_compiled_smoothing_and_viterbi_equal_numpys(seed, zeros):
    """fused.passes / smoothed / viterbi against imm's numpy loops on an asymmetric Pi
    (with zero entries: log Pi = -inf), a per-episode prior, to 1e-12; Viterbi paths equal."""
    rng = np.random.default_rng(seed)
    M = 5
    pi = _asymmetric_pi(M, rng)
    if zeros:
        pi[0, 3] = pi[2, 1] = pi[4, 0] = 0.0
        pi /= pi.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        log_pi = np.log(pi)
    ll = _emissions(rng)
    prior = np.log(rng.dirichlet(np.ones(M), size=ll.shape[0]))
    ref = imm.forward_backward(ll, log_pi, prior, kernel="numpy")
    new = imm.forward_backward(ll, log_pi, prior, kernel="fused")
    for f in ("filtered", "smoothed", "log_evidence"):
        np.testing.assert_allclose(getattr(new, f), getattr(ref, f), rtol=1e-14, atol=1e-12, err_msg=f)
    assert not np.allclose(ref.smoothed, ref.filtered, atol=1e-3)  # smoothing did something
    path = imm.viterbi(ll, log_pi, prior, kernel="numpy")
    np.testing.assert_array_equal(imm.viterbi(ll, log_pi, prior, kernel="fused"), path)
    assert len(np.unique(path)) > 2
    mask = rng.uniform(size=ll.shape[:2]) > 0.1
    np.testing.assert_allclose(imm.em_transition(ll, log_pi, prior, mask, kernel="fused"),
                               imm.em_transition(ll, log_pi, prior, mask, kernel="numpy"), rtol=0, atol=1e-12)


def test_compiled_viterbi_breaks_ties_like_numpy():
    """Equal candidates (a symmetric Pi, equal emissions): both take the lowest mode."""
    log_pi = np.log(imm.transition_matrix(4, 0.7))
    ll = np.zeros((2, 30, 4))
    ll[1, 10:, 2] = ll[1, 10:, 3] = 1.0
    prior = np.full(4, -np.log(4))
    path = imm.viterbi(ll, log_pi, prior, kernel="numpy")
    np.testing.assert_array_equal(imm.viterbi(ll, log_pi, prior, kernel="fused"), path)
    assert (path[0] == 0).all() and (path[1, 10:] == 2).all()
    # ties inside the recursion too: a uniform Pi, equal emissions up to step 20 (every
    # back-pointer a tie among all modes: the lowest), mode 3 favoured after it
    log_pi = np.log(imm.transition_matrix(4, 0.25))
    ll = np.zeros((1, 30, 4))
    ll[0, 20:, 3] = 1.0
    path = imm.viterbi(ll, log_pi, prior, kernel="numpy")
    np.testing.assert_array_equal(imm.viterbi(ll, log_pi, prior, kernel="fused"), path)
    np.testing.assert_array_equal(path[0], [0] * 20 + [3] * 10)


@pytest.mark.parametrize("kernel", ["fused", "numpy"])
def test_filter_lengths_stop_each_episode(cfg, kernel):
    """imm_filter(lengths=...): an episode's steps before its length are those of the whole
    run (the same bytes), after it log_lik and the counts 0, the rest NaN."""
    z, e = _random_case(cfg, 7, B=3, T=60)
    model = build_model(cfg)
    full = imm.imm_filter(z, e, model, keep_covariance=True, kernel=kernel)
    lengths = np.array([60, 25, 1])
    short = imm.imm_filter(z, e, model, keep_covariance=True, kernel=kernel, lengths=lengths)
    for b, T in enumerate(lengths):
        for f in ("mu", "log_lik", "log_cbar", "x_hat", "P_hat", "filter_counts"):
            assert getattr(short, f)[b, :T].tobytes() == getattr(full, f)[b, :T].tobytes(), (f, b)
        assert (short.log_lik[b, T:] == 0).all() and (short.filter_counts[b, T:] == 0).all()
        for f in ("mu", "log_cbar", "x_hat", "P_hat"):
            assert np.isnan(getattr(short, f)[b, T:]).all(), f
    assert full.filter_counts[1, 25:, 0].sum() > 0  # the steps left out had work in them
    with pytest.raises(ValueError, match="lengths"):
        imm.imm_filter(z, e, model, kernel=kernel, lengths=np.array([60, 0, 5]))


def test_missions_labelled_apart_equal_their_batch(cfg, monkeypatch):
    """label_missions with one task per mission (separable: fused, built-in library, no
    EM) gives the bytes the whole batches give, in any worker count."""
    from lfo.inference import labelling
    from lfo.io.tables import MissionObservations
    c = config.replace(cfg, **{"imm.batch_missions": 3})
    obs = []
    for k, T in enumerate((70, 40, 55, 90, 30, 64, 48)):
        z, e = _random_case(c, 20 + k, B=1, T=T, drop=0.0)
        obs.append(MissionObservations(100 + k, np.zeros(T, np.int64) + k % 2, z[0].reshape(T, -1, 2), e[0]))
    assert labelling.separable(c)
    assert not labelling.separable(config.replace(c, **{"imm.em_iterations": 1}))
    apart = [lab for lab, _ in labelling.label_missions(c, obs, workers=1)]
    two = [lab for lab, _ in labelling.label_missions(c, obs, workers=2)]
    monkeypatch.setattr(labelling, "separable", lambda cfg: False)
    batched = [lab for lab, _ in labelling.label_missions(c, obs, workers=1)]
    assert [lab.mission for lab in apart] == [o.mission for o in obs] == [lab.mission for lab in batched]
    for a, t, b in zip(apart, two, batched):
        for f in ("mu", "mu_lagged", "mu_smoothed", "x_hat", "filter_counts", "episode"):
            assert getattr(a, f).tobytes() == getattr(b, f).tobytes() == getattr(t, f).tobytes(), f
        for m in labelling.METHODS:
            assert a.labels[m].tobytes() == b.labels[m].tobytes() == t.labels[m].tobytes()
