"""The scenario-check verdict (issue 16's criteria) on constructed numbers, and one
tiny end-to-end run of the instrument."""
import copy
import re

import pytest

from lfo import config
from lfo.world.controllers import CONTROLLERS
from lfo.errors import LfoError
from lfo.evaluation.scenario import EXPERT, HELD, POLICIES, RANDOM, format_report, main, rejudge, scenario_check, verdict, verdict_line


def _gap(gap, lo):
    """F - policy = ``gap`` with the interval's lower end ``lo``, in the reports' convention
    (policy - F: difference -gap, interval [-(gap + 0.05), -lo])."""
    return {"difference": -gap, "ci95_bootstrap": [-(gap + 0.05), -lo]}


def _policy(rate, gap=None, lo=None, episodes=400, **safety):
    p = {"mission_performance": rate, "episodes": episodes, "collisions": 0, "arena_exits": 0,
         "qp_infeasible": 0, "controller_share": {n: 0.2 for n in CONTROLLERS}}
    p.update(safety)
    if gap is not None:
        p["vs_expert"] = _gap(gap, lo)
    return p


@pytest.fixture
def good():
    pol = {EXPERT: _policy(0.90, 0.0, 0.0), RANDOM: _policy(0.68, 0.22, 0.15)}
    for k, kind in enumerate(HELD):
        pol[kind] = _policy(0.70, 0.20 - 0.01 * k, 0.1)
    return {"missions": 20, "policies": pol}


def test_verdict_passes_when_every_criterion_holds(good):
    v = verdict(good)
    assert v["meaningful"] and v["targets_met"] and all(v["checks"].values())
    assert verdict_line(v) == "verdict: meaningful, every target met"


@pytest.mark.parametrize("break_it, failing", [
    (lambda r: r["policies"][EXPERT].update(mission_performance=0.849), "F thwart rate"),
    (lambda r: r["policies"]["held_star"].update(vs_expert=_gap(0.099, 0.05)), "held_star"),
    (lambda r: r["policies"]["held_circle"].update(vs_expert=_gap(0.30, 0.0)), "held_circle"),
    (lambda r: r["policies"][RANDOM].update(vs_expert=_gap(0.19, 0.1)), ">= 0.20"),
    (lambda r: r["policies"][RANDOM].update(vs_expert=_gap(0.25, -0.01)), (">= 0.20", ">= 0.15")),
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
    failed = [name for name, ok in v["checks"].items() if not ok]
    failing = (failing,) if isinstance(failing, str) else failing
    assert len(failed) == len(failing) and all(f in name for f, name in zip(failing, failed)), failed
    assert not v["targets_met"]
    # only the 20-point target missed: still meaningful; any required check failed: not
    assert v["meaningful"] == (failing == (">= 0.20",))
    assert verdict_line(v).startswith("verdict: meaningful (" if v["meaningful"] else "verdict: NOT meaningful")


def test_random_between_floor_and_target_passes_only_the_floor(good):
    good["policies"][RANDOM]["vs_expert"] = _gap(0.17, 0.05)
    v = verdict(good)
    failed = [n for n, ok in v["checks"].items() if not ok]
    assert len(failed) == 1 and ">= 0.20" in failed[0] and failed == v["targets"]
    assert v["meaningful"] and not v["targets_met"]
    assert "target not met: F - phi_rand >= 0.20" in verdict_line(v)


def test_intervals_from_too_few_missions_are_not_evidence(good):
    """One mission gives a zero-width paired interval that excludes 0 whatever the
    policies: every paired check fails below the minimum number of missions."""
    good["missions"] = 9
    failed = [n for n, ok in verdict(good)["checks"].items() if not ok]
    assert len(failed) == len(HELD) + 2 and all("interval > 0" in n for n in failed)


def test_instrument_runs_every_policy_on_the_same_missions(cfg):
    small = config.replace(cfg, **{"mission.episodes_per_mission": 2})
    rep = scenario_check(small, min_episodes=4, workers=1, seed=5, bootstrap_samples=200)
    assert rep["seed"] == 5 and set(rep["policies"]) == set(POLICIES)
    f = rep["policies"][EXPERT]
    assert f["vs_expert"]["difference"] == 0.0  # F - F over the same missions
    for kind, p in rep["policies"].items():
        assert len(p["per_mission"]["thwarted"]) == rep["missions"] == 2
        assert p["decided"] == sum(p["per_mission"]["thwarted"]) + sum(p["per_mission"]["breached"])
        # the paired difference is the difference of the pooled rates over the same missions
        assert p["vs_expert"]["difference"] == pytest.approx(p["mission_performance"] - f["mission_performance"],
                                                            nan_ok=True)
    text = format_report(rep)
    assert all(kind in text for kind in POLICIES) and "verdict:" in text


def test_a_saved_check_is_rejudged_by_the_current_criteria(good, tmp_path, capsys):
    """The measurements stay as saved; the verdict is recomputed (a stale one replaced)."""
    import json
    rep = _saved(good)
    rep["policies"][RANDOM]["vs_expert"] = _gap(0.17, 0.05)  # between the floor and the target
    rep["verdict"] = {"checks": {"an old criterion": False}, "meaningful": False}
    path = tmp_path / "check.json"
    path.write_text(json.dumps(rep))
    assert main([str(path)]) == 0 and json.loads(path.read_text()) == json.loads(json.dumps(rep))  # read only
    capsys.readouterr()
    assert main([str(path), "--json", str(path), "--text", str(tmp_path / "check.txt")]) == 0
    saved = json.loads(path.read_text())
    assert saved["policies"] == json.loads(json.dumps(rep["policies"]))
    assert saved["verdict"] == rejudge(str(path))["verdict"] and saved["verdict"]["meaningful"]
    assert "an old criterion" not in saved["verdict"]["checks"]
    text = (tmp_path / "check.txt").read_text()
    assert "verdict: meaningful (every required check passes; target not met" in text
    assert text.strip() == capsys.readouterr().out.strip()


def _saved(good):
    rep = copy.deepcopy(good)
    rep.update(seed=777, random_switch_rate=0.2)
    for p in rep["policies"].values():
        p.update(decided=700, ci95_wilson=[0.1, 0.2], ci95_bootstrap=[0.1, 0.2], min_separation=0.2)
        p.setdefault("vs_expert", {"difference": 0.0, "ci95_bootstrap": [0.0, 0.0]})
    return rep


@pytest.mark.parametrize("spoil, named", [
    (lambda r: None, "the file"),
    (lambda r: r.pop("missions"), "missions: missing"),
    (lambda r: r.update(policies="x"), "policies: 'x' is not a dict"),
    (lambda r: r["policies"].pop(EXPERT), "policies.expert: missing"),
    (lambda r: r["policies"]["held_star"].pop("vs_expert"), "policies.held_star.vs_expert: missing"),
    (lambda r: r["policies"][RANDOM].update(collisions="0"), "policies.phi_rand.collisions: '0' is not an int"),
    (lambda r: r["policies"][RANDOM]["vs_expert"].update(ci95_bootstrap=[0.1]),
     "policies.phi_rand.vs_expert.ci95_bootstrap: [0.1] is not an interval"),
    (lambda r: r["policies"][EXPERT]["controller_share"].pop("wedge"),
     "policies.expert.controller_share.wedge: missing"),
])
def test_rejudging_a_report_it_cannot_use_names_the_field(good, tmp_path, spoil, named):
    import json
    rep = _saved(good)
    spoil(rep)
    path = tmp_path / "check.json"
    path.write_text(json.dumps(None if named == "the file" else rep))
    with pytest.raises(LfoError, match=re.escape(f"check.json: {named}")):
        rejudge(str(path))
    assert main([str(path), "--text", str(tmp_path / "t.txt")]) == 2 and not (tmp_path / "t.txt").exists()


def test_rejudging_a_file_that_is_not_a_check_names_it(good, tmp_path, capsys):
    import json
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(LfoError, match="broken.json: cannot read"):
        rejudge(str(tmp_path / "broken.json"))
    assert main([str(tmp_path / "broken.json")]) == 2
    (tmp_path / "ok.json").write_text(json.dumps(_saved(good)))
    assert main([str(tmp_path / "ok.json"), "--text", str(tmp_path)]) == 2  # a folder: named, nothing written
    assert "is a folder" in capsys.readouterr().err and sorted(p.name for p in tmp_path.iterdir()) == [
        "broken.json", "ok.json"]
    bad = _saved(good)
    bad["policies"][EXPERT]["mission_performance"] = 0.5  # F below 0.85: not meaningful, exit 1
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    assert main([str(tmp_path / "bad.json")]) == 1


def test_scenario_check_runs_by_default_as_many_episodes_as_its_verdict_asks():
    from lfo.evaluation.scenario import CRITERIA
    from lfo.pipeline.commands.scenario_check import COMMAND
    assert COMMAND.parser().parse_args([]).episodes == CRITERIA.min_episodes
