"""`lfo robotarium export|check|import|compare`: lfo on the real Robotarium (no DVC stage)."""
from __future__ import annotations

from ... import config
from ...io import catalog
from ..command import Command, add_params, _Help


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


def add_arguments(p) -> None:
    act = p.add_subparsers(dest="action", required=True, metavar="<action>")

    def action(name: str, help: str, params: bool = True):
        a = act.add_parser(name, help=help, description=help, formatter_class=_Help)
        if params:  # check and import read only the folder's own experiment.json / run.json
            add_params(a)
        return a

    rex = action("export", "an experiment folder the Robotarium runs: main.py, the policy file, lfo_runtime/")
    rex.add_argument("out", metavar="OUT/", help="experiment folder to write")
    from ...world.policies import EXPERT, of_kind
    rex.add_argument("--policy", default=EXPERT,
                     help=", ".join(e.name for e in of_kind("expert", "learned")) + " (the policy registry's)")
    rex.add_argument("--episodes", type=int, default=None,
                     help="episodes of the mission (default: half what testbed.time_limit_s holds on "
                          "average, time_limit_s * intruders.attack_rate / 2: 10 at default params)")
    rex.add_argument("--mission", type=int, default=0, help="mission index (its seeds; default: 0)")
    rex.add_argument("--purpose", choices=("demonstration", "evaluation"), default=None,
                     help="whose seeds (default: demonstration for the expert, evaluation otherwise)")
    rex.add_argument("--models", default=catalog.MODELS, help=f"folder holding <variant>/{catalog.POLICY_FILE}")
    rch = action("check", "run an exported folder in the installed rps, no window: rps's verdict, mission metrics",
                 params=False)
    rch.add_argument("folder", metavar="OUT/", help="experiment folder (lfo robotarium export)")
    rch.add_argument("--run", default=None, help="where the recording goes (default: OUT/run)")
    rch.add_argument("--json", default=None, help="also write the verdict and metrics as JSON here")
    rim = action("import", "a recording (RUN/: the .npy files and run.json) -> an episode MCAP extract accepts",
                 params=False)
    rim.add_argument("run", metavar="RUN/", help="recording folder")
    rim.add_argument("mcap", metavar="OUT.mcap", help="episode file to write")
    rcm = action("compare", "K expert missions run in rps vs in lfo: IMM inference accuracy; Phi_IMM's thwart rate")
    rcm.add_argument("--missions", type=int, default=4, help="missions per side")
    rcm.add_argument("--episodes", type=int, default=5, help="episodes per mission")
    rcm.add_argument("--models", default=catalog.MODELS, help=f"folder holding imm/{catalog.POLICY_FILE}")
    rcm.add_argument("--work", default=catalog.TESTBED, help="exports, recordings and MCAPs go here")
    rcm.add_argument("--out", default=catalog.ROBOTARIUM_COMPARE, help="the comparison as JSON")


COMMAND = Command("robotarium", "the real Robotarium: export an experiment, check it in rps, import its recording, "
                  "compare rps-run with lfo-run missions", add_arguments, run, params=False,
                  description="the real Robotarium: export an experiment, check it in rps, import its recording, "
                              "compare rps-run with lfo-run missions (docs/robotarium.md)")
main = COMMAND.main
