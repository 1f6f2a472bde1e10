"""The scenario-check verdict (issue 16's criteria) on constructed numbers, and one
tiny end-to-end run of the instrument."""
import copy

import pytest

from lfo import config
from lfo.controllers import CONTROLLERS
from lfo.scenario import EXPERT, HELD, POLICIES, RANDOM, format_report, scenario_check, verdict


def _policy(rate, diff=None, lo=None, episodes=400, **safety):
    p = {"thwart_rate": rate, "episodes": episodes, "collisions": 0, "arena_exits": 0, "qp_infeasible": 0,
         "controller_share": {n: 0.2 for n in CONTROLLERS}}
    p.update(safety)
    if diff is not None:
        p["expert_minus"] = [diff, lo, diff + 0.05]
    return p


@pytest.fixture
def good():
    pol = {EXPERT: _policy(0.90, 0.0, 0.0), RANDOM: _policy(0.68, 0.22, 0.15)}
    for k, kind in enumerate(HELD):
        pol[kind] = _policy(0.70, 0.20 - 0.01 * k, 0.1)
    return {"policies": pol}


def test_verdict_passes_when_every_criterion_holds(good):
    v = verdict(good)
    assert v["meaningful"] and all(v["checks"].values())


@pytest.mark.parametrize("break_it, failing", [
    (lambda r: r["policies"][EXPERT].update(thwart_rate=0.849), "F thwart rate"),
    (lambda r: r["policies"]["held_star"].update(expert_minus=[0.099, 0.05, 0.15]), "held_star"),
    (lambda r: r["policies"]["held_circle"].update(expert_minus=[0.30, 0.0, 0.5]), "held_circle"),
    (lambda r: r["policies"][RANDOM].update(expert_minus=[0.19, 0.1, 0.3]), ">= 0.20"),
    (lambda r: r["policies"][RANDOM].update(expert_minus=[0.25, -0.01, 0.3]), (">= 0.20", ">= 0.15")),
    (lambda r: r["policies"][EXPERT]["controller_share"].update(wedge=0.029), "every controller"),
    (lambda r: r["policies"]["held_wedge"].update(collisions=1), "0 collisions"),
    (lambda r: r["policies"][RANDOM].update(arena_exits=3), "0 collisions"),
    (lambda r: r["policies"][EXPERT].update(qp_infeasible=1), "0 collisions"),
    (lambda r: r["policies"]["held_leader_follower"].update(episodes=399), "episodes"),
    (lambda r: r["policies"].pop("held_cyclic_pursuit"), "every policy run"),
])
def test_verdict_fails_exactly_the_broken_criterion(good, break_it, failing):
    rep = copy.deepcopy(good)
    break_it(rep)
    v = verdict(rep)
    assert not v["meaningful"]
    failed = [name for name, ok in v["checks"].items() if not ok]
    failing = (failing,) if isinstance(failing, str) else failing
    assert len(failed) == len(failing) and all(f in name for f, name in zip(failing, failed)), failed


def test_random_between_floor_and_target_passes_only_the_floor(good):
    good["policies"][RANDOM]["expert_minus"] = [0.17, 0.05, 0.25]
    failed = [n for n, ok in verdict(good)["checks"].items() if not ok]
    assert len(failed) == 1 and ">= 0.20" in failed[0]


def test_instrument_runs_every_policy_on_the_same_missions(cfg):
    small = config.replace(cfg, **{"mission.episodes_per_mission": 2})
    rep = scenario_check(small, min_episodes=4, workers=1, seed=5, bootstrap_samples=200)
    assert rep["seed"] == 5 and set(rep["policies"]) == set(POLICIES)
    f = rep["policies"][EXPERT]
    assert f["expert_minus"][0] == 0.0  # F - F over the same missions
    for p in rep["policies"].values():
        assert len(p["per_mission"]["decided"]) == rep["missions"] == 2
        assert p["decided"] == sum(p["per_mission"]["decided"])
    text = format_report(rep)
    assert all(kind in text for kind in POLICIES) and "verdict:" in text
