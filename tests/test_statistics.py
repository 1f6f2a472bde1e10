"""Mission-level (cluster) bootstrap and the paired difference, against brute force."""
import itertools

import numpy as np
import pytest

from lfo.evaluation.metrics import mission_bootstrap, paired_bootstrap, thwart_rate, wilson_interval

# four missions of unequal size: per-mission thwarted and decided attacks
TH = np.array([9, 4, 10, 2])
DEC = np.array([10, 7, 10, 6])


def _exact(values_weights):
    """Quantiles 2.5% / 97.5% of a discrete distribution given (value, probability) pairs."""
    vals = np.array([v for v, _ in values_weights])
    w = np.array([p for _, p in values_weights])
    order = np.argsort(vals, kind="stable")
    vals, cdf = vals[order], np.cumsum(w[order])
    return vals[np.searchsorted(cdf, 0.025)], vals[np.searchsorted(cdf, 0.975)]


def _all_resamples(n):
    p = 1.0 / n ** n
    return [(np.array(ix), p) for ix in itertools.product(range(n), repeat=n)]


def test_bootstrap_interval_equals_the_exact_bootstrap_distribution():
    """4 missions: all 4^4 = 256 equally likely resamples enumerated; the Monte Carlo
    percentiles converge to the exact quantiles (no CDF step sits at 2.5% or 97.5%)."""
    exact = _exact([(TH[ix].sum() / DEC[ix].sum(), p) for ix, p in _all_resamples(4)])
    est, lo, hi = mission_bootstrap(TH, DEC, samples=200000, seed=1)
    assert est == pytest.approx(TH.sum() / DEC.sum())
    assert lo == pytest.approx(exact[0], abs=1e-3) and hi == pytest.approx(exact[1], abs=1e-3)


def test_paired_interval_equals_the_exact_joint_resampling():
    th_b = np.array([8, 6, 9, 1])
    exact = _exact([(TH[ix].sum() / DEC[ix].sum() - th_b[ix].sum() / DEC[ix].sum(), p)
                    for ix, p in _all_resamples(4)])
    d, lo, hi = paired_bootstrap(TH, DEC, th_b, DEC, samples=200000, seed=2)
    assert d == pytest.approx(thwart_rate(TH, DEC) - thwart_rate(th_b, DEC))
    assert lo == pytest.approx(exact[0], abs=1e-3) and hi == pytest.approx(exact[1], abs=1e-3)


def test_identical_policies_differ_by_exactly_zero():
    d, lo, hi = paired_bootstrap(TH, DEC, TH, DEC, samples=2000, seed=0)
    assert d == lo == hi == 0.0


def test_pairing_narrows_the_interval_of_correlated_policies():
    """Two policies that share each mission's difficulty: the paired interval is much
    narrower than the difference of independent intervals would suggest."""
    rng = np.random.default_rng(4)
    dec = rng.integers(15, 25, 40)
    p = rng.uniform(0.4, 1.0, 40)  # a mission's difficulty, shared
    a = rng.binomial(dec, p)
    b = np.minimum(dec, a + rng.binomial(3, 0.3, 40))  # b a little better on the same missions
    _, lo, hi = paired_bootstrap(b, dec, a, dec, samples=4000, seed=0)
    ia, ib = mission_bootstrap(a, dec, 4000, 0), mission_bootstrap(b, dec, 4000, 0)
    assert lo > 0  # the small, consistent improvement is resolved
    assert (hi - lo) < 0.5 * ((ia.hi - ia.lo) + (ib.hi - ib.lo)) / 2
    assert ib.lo < ia.hi  # while the marginal intervals overlap


def test_independent_single_attacks_agree_with_wilson():
    """One decided attack per mission: the cluster bootstrap is the ordinary binomial
    bootstrap, which agrees with Wilson's interval at n = 400."""
    th = np.r_[np.ones(340, int), np.zeros(60, int)]
    est, lo, hi = mission_bootstrap(th, np.ones(400, int), samples=20000, seed=3)
    wlo, whi = wilson_interval(340, 400)
    assert est == 0.85
    assert lo == pytest.approx(wlo, abs=0.006) and hi == pytest.approx(whi, abs=0.006)


def test_clustered_attacks_widen_the_interval():
    """Attacks that succeed or fail together per mission: the cluster bootstrap is wider
    than Wilson's interval on the pooled attacks, which assumes independence."""
    dec = np.full(30, 10)
    th = np.where(np.arange(30) < 24, 10, 0)  # whole missions thwarted or lost
    _, lo, hi = mission_bootstrap(th, dec, samples=20000, seed=0)
    wlo, whi = wilson_interval(int(th.sum()), int(dec.sum()))
    assert (hi - lo) > 2 * (whi - wlo)


def test_bootstrap_is_deterministic_and_seeded():
    a = mission_bootstrap(TH, DEC, 5000, seed=7)
    assert a == mission_bootstrap(TH, DEC, 5000, seed=7)
    assert a != mission_bootstrap(TH, DEC, 5000, seed=8)
    with pytest.raises(ValueError, match="same missions"):
        paired_bootstrap(TH, DEC, TH[:3], DEC[:3])


def test_tost_power_is_the_chance_the_interval_lies_inside_the_margin():
    """Against brute force: draw the estimate, build its 95% interval, count inclusions."""
    from lfo.evaluation.sizing import Z95, tost_power
    rng = np.random.default_rng(5)
    for se, delta in ((0.008, 0.0), (0.008, 0.01), (0.012, -0.005), (0.02, 0.0)):
        d = rng.normal(delta, se, 400_000)
        inside = np.mean((d - Z95 * se >= -0.03) & (d + Z95 * se <= 0.03))
        assert tost_power(se, 0.03, delta) == pytest.approx(inside, abs=0.003), (se, delta)
    assert tost_power(0.016, 0.03) == 0.0  # z se above the margin: no interval fits


def test_missions_needed_is_the_smallest_count_with_the_power():
    import math

    from lfo.evaluation.sizing import PairedSpread, missions_needed, tost_power
    s = PairedSpread(difference=-0.004, se=0.0095, missions=24)
    for delta in (0.0, s.difference):
        m = missions_needed(s, 0.03, 0.9, delta)
        power = [tost_power(s.se * math.sqrt(s.missions / k), 0.03, delta) for k in (m - 1, m)]
        assert power[0] < 0.9 <= power[1], (delta, m, power)


def test_paired_spread_is_the_paired_bootstraps_spread():
    """On many synthetic missions the paired interval is close to the difference ± 1.96 SE."""
    from lfo.evaluation.metrics import paired_bootstrap
    from lfo.evaluation.sizing import paired_spread
    rng = np.random.default_rng(2)
    dec = rng.integers(30, 40, 200)
    base = rng.uniform(0.85, 0.99, 200)
    th_a, th_b = rng.binomial(dec, base), rng.binomial(dec, np.clip(base - 0.01, 0, 1))
    s = paired_spread(th_a, dec, th_b, dec)
    iv = paired_bootstrap(th_a, dec, th_b, dec)
    assert s.difference == pytest.approx(iv.estimate, abs=1e-15) and s.missions == 200
    assert (iv.hi - iv.lo) / 2 == pytest.approx(1.96 * s.se, rel=0.05)


def test_accuracy_report_against_counting_by_hand():
    """Confusion C[true, predicted], pooled accuracy, recall per controller and the
    class-balanced accuracy (mean recall over the controllers that occur), counted by loops."""
    from lfo.evaluation.metrics import accuracy_report, confusion
    rng = np.random.default_rng(3)
    names = ("a", "b", "c", "d")
    true = rng.choice(3, size=500, p=[0.7, 0.2, 0.1])  # "d" never occurs
    pred = np.where(rng.uniform(size=500) < 0.6, true, rng.integers(0, 4, 500))
    C = np.zeros((4, 4), int)
    for t, p in zip(true, pred):
        C[t, p] += 1
    np.testing.assert_array_equal(confusion(true, pred, 4), C)
    rep = accuracy_report(true, pred, names)
    assert rep["confusion"] == C.tolist()
    assert rep["accuracy"] == pytest.approx(np.mean(true == pred), abs=1e-15)
    recall = [np.mean(pred[true == i] == i) for i in range(3)]
    assert rep["per_controller"] == pytest.approx({"a": recall[0], "b": recall[1], "c": recall[2], "d": None})
    assert rep["balanced_accuracy"] == pytest.approx(np.mean(recall), abs=1e-15)
    assert rep["occurrences"] == {n: int((true == i).sum()) for i, n in enumerate(names)}
    assert rep["correct"] == {n: int(((true == i) & (pred == i)).sum()) for i, n in enumerate(names)}


@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (47, 50), (120, 240), (240, 240)])
def test_wilson_interval_is_the_score_tests_acceptance_region(k, n):
    """Wilson's interval is the set of p whose score test accepts k of n:
    (k/n - p)^2 <= z^2 p (1 - p) / n, i.e. the roots of a quadratic in p (solved here by
    numpy.roots, apart from the closed form the module uses)."""
    z, ph = 1.959963984540054, k / n
    roots = np.sort(np.roots([1 + z * z / n, -(2 * ph + z * z / n), ph * ph]).real)
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(roots[0], abs=1e-12) and hi == pytest.approx(roots[1], abs=1e-12)
