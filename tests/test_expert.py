import numpy as np
import pytest

from lfo.world.controllers import CIRCLE, CYCLIC_PURSUIT, LEADER_FOLLOWER, STAR, WEDGE
from lfo.world.expert import expert_policy, gathered

FAR = [1.3, 0.0]


def _ring(radius):
    a = 2 * np.pi * np.arange(5) / 5
    return radius * np.stack([np.cos(a), np.sin(a)], -1)


def _at(*dists):
    """Intruders at the given distances from c_B, at spread-out angles; the rest far."""
    pts = [FAR, [-1.3, 0.0], [0.0, 0.97]]
    for i, r in enumerate(dists):
        a = 2.0 * i + 0.3
        pts[i] = [r * np.cos(a), r * np.sin(a)]
    return np.array(pts)


@pytest.mark.parametrize("dists, team_radius, want", [
    ((), 0.5, CIRCLE),  # nobody within r_R
    ((0.4,), 0.5, LEADER_FOLLOWER),  # exactly one within r_r
    ((0.4, 0.7), 0.5, LEADER_FOLLOWER),  # one within r_r, one in the band
    ((0.4, 0.5), 0.9, CIRCLE),  # two within r_r, team spread out: gather first
    ((0.4, 0.5), 0.3, CYCLIC_PURSUIT),  # two within r_r, team gathered about B
    ((0.3, 0.4, 0.5), 0.3, CYCLIC_PURSUIT),
    ((0.7,), 0.5, STAR),  # none within r_r, one in (r_r, r_R]
    ((0.7, 0.8), 0.5, WEDGE),  # none within r_r, two in the band
    ((0.7, 0.75, 0.8), 0.5, WEDGE),
])
def test_rule_table(cfg, dists, team_radius, want):
    got = int(expert_policy(_ring(team_radius), _at(*dists), cfg))
    assert got == want


def test_circle_then_cyclic_pursuit_as_the_team_gathers(cfg):
    e = _at(0.4, 0.5)
    radii = np.linspace(1.0, 0.2, 30)
    choice = [int(expert_policy(_ring(r), e, cfg)) for r in radii]
    switch = choice.index(CYCLIC_PURSUIT)
    assert set(choice[:switch]) == {CIRCLE} and set(choice[switch:]) == {CYCLIC_PURSUIT}
    assert radii[switch] <= cfg.expert.r_gather < radii[switch - 1]


def test_boundaries_and_batching(cfg):
    r = cfg.regions
    p = _ring(0.3)
    assert int(expert_policy(p, _at(r.r_r), cfg)) == LEADER_FOLLOWER  # r_r is inside
    assert int(expert_policy(p, _at(r.r_R), cfg)) == STAR  # r_R is inside the band
    assert int(expert_policy(p, _at(r.r_R + 1e-6), cfg)) == CIRCLE
    batch_p = np.stack([p, _ring(0.9)])
    batch_e = np.stack([_at(0.7), _at(0.4, 0.5)])
    np.testing.assert_array_equal(expert_policy(batch_p, batch_e, cfg), [STAR, CIRCLE])
    assert gathered(_ring(cfg.expert.r_gather - 1e-9), cfg.expert.r_gather)


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
@pytest.mark.parametrize("batch", [None, 1, 3])
def test_radii_are_closed_at_exact_equality(cfg, batch, kernel, monkeypatch):
    """docs/design.md: "within r_r" and "within r_R" are closed discs; intruders placed
    exactly on them (d^2 == r^2 to the bit), on every path: one state ([robot, 2]: plain
    floats), a batch of one and of three, compiled or numpy ($LFO_ENGINE_KERNEL)."""
    monkeypatch.setenv("LFO_ENGINE_KERNEL", kernel)
    r = cfg.regions
    p = _ring(0.3)

    def on(*radii):
        e = np.array([FAR, [-1.3, 0.0], [0.0, 0.97]])
        for i, rad in enumerate(radii):
            e[i] = [rad, 0.0] if i % 2 == 0 else [0.0, -rad]
        return e
    cases = [(on(r.r_r), LEADER_FOLLOWER), (on(r.r_R), STAR), (on(r.r_R, r.r_R), WEDGE),
             (on(r.r_r, r.r_r), CYCLIC_PURSUIT), (on(np.nextafter(r.r_R, 2.0)), CIRCLE),
             (on(np.nextafter(r.r_r, 2.0)), STAR)]
    for e, want in cases:
        if batch is None:
            assert int(expert_policy(p, e, cfg)) == want
            continue
        got = expert_policy(np.stack([p] * batch), np.stack([e] * batch), cfg)
        np.testing.assert_array_equal(got, [want] * batch)
