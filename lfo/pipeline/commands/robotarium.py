"""`lfo robotarium export|check|import|compare`: lfo on the real Robotarium (no DVC stage)."""
from __future__ import annotations

from ... import config


def run(args) -> int:
    from ...testbed import export as testbed
    if args.action == "export":
        cfg = config.load(args.params)
        purpose = {None: None, "demonstration": 0, "evaluation": 1}[args.purpose]
        s = testbed.export(cfg, args.policy, args.out, args.episodes, args.mission, purpose, args.models)
        print(f"robotarium export: {args.policy}, mission {args.mission}, {s['episodes']} episodes, {s['steps']} steps "
              f"({s['seconds']:.0f} s of the {cfg.testbed.time_limit_s:g} s limit) in lfo's model: thwart rate "
              f"{s['thwart_rate']:.3f}, {s['collisions']} collisions -> {args.out} (run it: lfo robotarium check "
              f"{args.out})")
        return 0
    if args.action == "check":
        res = testbed.check(args.folder, args.run)
        v, m = res["verdict"], res["metrics"]
        print("\n".join(f"rps: {line}" for line in v["lines"]))
        print(f"robotarium check: rps verdict {'OK' if v['ok'] else 'ERRORS'} (boundary {v['boundary']}, collision "
              f"{v['collision']}, actuator {v['actuator']}); mission: {m['episodes']} episodes, {m['steps']} steps, "
              f"{m['attacks']} attacks, {m['thwarted']} thwarted, {m['breached']} breached, {m['censored']} censored, "
              f"thwart rate {m['thwart_rate']:.3f}; min centre distance {m['min_separation_all_robots']:.3f} m "
              f"(all robots), intruder robots' lag mean {m['intruder_robot_lag_mean']:.3f} m, max "
              f"{m['intruder_robot_lag_max']:.3f} m -> {res['run']}")
        if args.json:
            from ...io.reports import write_json
            write_json(args.json, {k: res[k] for k in ("verdict", "metrics", "spec", "run")})
        return 0 if v["ok"] else 1
    if args.action == "import":
        info = testbed.import_run(args.run, args.mcap)
        print(f"robotarium import: {info['policy']} mission {info['mission']}, {info['steps']} steps -> {args.mcap} "
              f"(extract it with params whose mission section matches {args.run}/run.json)")
        return 0
    cfg = config.load(args.params)
    res = testbed.compare(cfg, args.missions, args.episodes, args.models, args.work)
    from ...io.reports import write_json
    write_json(args.out, res)
    inf, phi, exp = res["inference"], res["phi_imm"], res["expert_demonstrations"]
    ok = sum(v["ok"] for v in res["verdicts"].values())
    print(f"robotarium compare: {args.missions} missions x {args.episodes} episodes, seed {res['seed']}; rps verdicts "
          f"{ok}/{len(res['verdicts'])} 'No errors'")
    for side in ("lfo", "rps"):
        print(f"  {side}-run demonstrations: IMM online {inf[side]['online']['accuracy']:.3f} pooled / "
              f"{inf[side]['online']['balanced_accuracy']:.3f} balanced, smoothed "
              f"{inf[side]['smoothed']['accuracy']:.3f} / {inf[side]['smoothed']['balanced_accuracy']:.3f} "
              f"({inf[side]['steps']} steps); Phi_IMM thwart rate {phi[side]['thwart_rate']:.3f} "
              f"({phi[side]['thwarted']}/{phi[side]['thwarted'] + phi[side]['breached']}, "
              f"{phi[side]['censored']} censored); F on the demonstrations {exp[side]['thwart_rate']:.3f} "
              f"({exp[side]['thwarted']}/{exp[side]['thwarted'] + exp[side]['breached']})")
    print(f"  -> {args.out}")
    return 0
