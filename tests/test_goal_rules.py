"""Star and wedge goal rules: they see the intruders farther than r_r (all when none
is), and the simulator's one-state path equals the batched path the IMM uses."""
import numpy as np
import pytest

from lfo.world.controllers import LEADER_FOLLOWER, STAR, WEDGE, Library


@pytest.fixture(scope="module")
def lib(cfg):
    return Library.from_config(cfg)


def _at(r, deg):
    a = np.deg2rad(deg)
    return [r * np.cos(a), r * np.sin(a)]


def test_star_ignores_an_intruder_inside_r_r(cfg, lib):
    r_r, r_R = cfg.regions.r_r, cfg.regions.r_R
    e = np.array([_at(0.5 * r_r, 0), _at((r_r + r_R) / 2, 90), _at(1.4, 180)])
    p = np.zeros((cfg.team.n_robots, 2))
    np.testing.assert_allclose(lib.goal(STAR, p, e), e[1] * min(1, cfg.controllers.r_block / np.linalg.norm(e[1])))
    np.testing.assert_allclose(lib.goal(LEADER_FOLLOWER, p, e), e[0])  # leader-follower: nearest of all


def test_every_intruder_inside_r_r_star_takes_the_nearest(cfg, lib):
    r_r = cfg.regions.r_r
    e = np.array([_at(0.8 * r_r, 10), _at(0.3 * r_r, 100), _at(0.6 * r_r, 200)])
    np.testing.assert_allclose(lib.goal(STAR, np.zeros((5, 2)), e), e[1])


def test_wedge_centroid_of_the_band_or_the_nearest_seen(cfg, lib):
    r_r, r_R = cfg.regions.r_r, cfg.regions.r_R
    mid = (r_r + r_R) / 2
    e = np.array([_at(0.5 * r_r, 0), _at(mid, 80), _at(mid, 100)])
    want = (e[1] + e[2]) / 2
    np.testing.assert_allclose(lib.goal(WEDGE, np.zeros((5, 2)), e), want * min(1, cfg.controllers.r_block / np.linalg.norm(want)))
    e = np.array([_at(0.5 * r_r, 0), _at(r_R + 0.3, 80), _at(r_R + 0.1, 100)])  # nobody seen within r_R
    want = e[2] * min(1, cfg.controllers.r_block / np.linalg.norm(e[2]))
    np.testing.assert_allclose(lib.goal(WEDGE, np.zeros((5, 2)), e), want)


@pytest.mark.parametrize("j", [LEADER_FOLLOWER, WEDGE, STAR])
def test_one_state_path_equals_the_batched_path(cfg, lib, j):
    rng = np.random.default_rng(j)
    e = rng.uniform(-1.3, 1.3, (400, 3, 2)) * rng.uniform(0.2, 1.0, (400, 1, 1))
    p = rng.uniform(-1, 1, (400, 5, 2))
    batched = lib.goal(j, p, e)
    one = np.stack([lib.goal(j, p[b], e[b]) for b in range(len(e))])
    np.testing.assert_allclose(batched, one, atol=1e-15)
    d = np.linalg.norm(e, axis=-1)
    assert ((d <= cfg.regions.r_r).any(-1) & (d > cfg.regions.r_r).any(-1)).sum() > 50  # mixed states covered
