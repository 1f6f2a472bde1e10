"""`lfo evaluate` (DVC stage evaluate): the policies in closed loop."""
from __future__ import annotations

import time

from ... import config
from ...io import catalog
from ..command import Command, workers


#: the keys of reports/evaluate/metrics.json (DVC metrics); the rest is in detail.json
HEADLINE = ("episodes_per_policy", "missions_per_policy", "vs_expert", "switch_rates",
            *(f"equivalence.*.{k}" for k in ("missions", "margin", "difference", "ci95_bootstrap", "equivalent")),
            *(f"policies.*.{k}" for k in ("mission_performance", "thwarted", "breached", "censored", "decided",
                                         "ci95_wilson", "ci95_bootstrap", "imitation_accuracy",
                                         "imitation_balanced_accuracy", "switch_rate", "collisions", "arena_exits",
                                         "qp_infeasible")))


def run(args) -> int:
    from ...evaluation import plots
    from ...evaluation.closed_loop import evaluate, evaluated, visible_switch_rate
    from ...world import policies
    from ...world.controllers import labels
    from ...io.reports import pick, read_json, write_json, write_timing
    from ...io.tables import read_truth_column
    from ..tracking import stage_run
    cfg = config.load(args.params)
    out = catalog.evaluate_files(args.out)
    sections = config.SIMULATION + ("train", "evaluate")
    learned = policies.learned()
    variants = tuple(e.variant for e in learned)
    PRETTY, POLICIES = policies.labels(), evaluated()
    with stage_run("evaluate", cfg.sections(sections), args.params) as tracker:
        t0 = time.perf_counter()
        demo = read_truth_column(args.truth, "controller")
        rate = visible_switch_rate([demo[m] for m in sorted(demo)], cfg.robot.dt)
        models = {v: catalog.policy_path(v, args.models) for v in variants}
        animated = policies.entry("phi_imm")  # the paper's Phi_IMM in the episode animation
        keep = (animated.name, cfg.evaluate.animation_mission)
        metrics, kept = evaluate(cfg, models, rate, args.episodes_out, workers(args), keep)
        seconds = time.perf_counter() - t0
        train = {v: read_json(catalog.detail_path(catalog.train_report(v, args.train_reports))) for v in variants}
        metrics["learning"] = {policies.by_variant(v).name: {k: train[v][k] for k in (
            "train_accuracy", "validation_accuracy", "test_accuracy", "test_balanced_accuracy",
            "test_accuracy_vs_truth")} for v in variants}
        write_json(out.metrics, pick(metrics, HEADLINE))  # DVC's: the README's numbers
        write_json(out.detail, metrics)  # and all of it
        write_timing(out.timing, {"wall_seconds": seconds})
        pol = metrics["policies"]
        ev = cfg.evaluate
        plots.mission_performance(out.mission_performance, pol, metrics["vs_expert"], PRETTY,
                                  ev.n_missions, metrics["episodes_per_policy"])
        plots.imitation_panels(out.imitation,
                               {e.label: pol[e.name]["imitation"] for e in policies.learned(labels="imm")},
                               "Closed-loop choice vs F's in the same state, per F's controller (paper fig. 8)",
                               labels(cfg))
        plots.learning_bars(out.learning_accuracy,
                            {policies.by_variant(v).label: {"test accuracy (own labels)": train[v]["test_accuracy"],
                                                  "test accuracy vs the true controller": train[v]["test_accuracy_vs_truth"]}
                             for v in variants},
                            f"Learning accuracy on held-out test episodes ({train['gt']['test_episodes']} of "
                            f"{train['gt']['train_episodes'] + train['gt']['validation_episodes'] + train['gt']['test_episodes']}"
                            ", never used for a choice; paper fig. 7)")
        plots.episode_animation(out.animation, kept, cfg, animated.label, cfg.evaluate.animation_seconds,
                                cfg.evaluate.animation_every)
        tracker.log_metrics({"policies": {p: {k: v for k, v in pol[p].items() if k not in ("imitation", "per_mission")}
                                          for p in POLICIES}, "vs_expert": metrics["vs_expert"],
                             "equivalence": metrics["equivalence"], "switch_rates": metrics["switch_rates"],
                             "wall_seconds": seconds})
        for path in (out.metrics, out.detail, out.mission_performance, out.imitation, out.learning_accuracy,
                     out.animation):
            tracker.log_artifact(path)
    vs = metrics["vs_expert"]
    print("evaluate: mission performance " + ", ".join(
        f"{PRETTY[p]} {pol[p]['mission_performance']:.3f} [{pol[p]['ci95_bootstrap'][0]:.3f}, "
        f"{pol[p]['ci95_bootstrap'][1]:.3f}]" + (f" ({PRETTY[p]} - F {vs[p]['difference']:+.3f} "
                                                 f"[{vs[p]['ci95_bootstrap'][0]:+.3f}, {vs[p]['ci95_bootstrap'][1]:+.3f}])"
                                                 if p in vs else "") for p in POLICIES)
        + "; imitation " + ", ".join(f"{e.label} {pol[e.name]['imitation_accuracy']:.3f}" for e in learned))
    for p, eq in metrics["equivalence"].items():
        print(f"evaluate: equivalence {PRETTY[p]} - F on {eq['missions']} missions {eq['difference']:+.3f} "
              f"[{eq['ci95_bootstrap'][0]:+.3f}, {eq['ci95_bootstrap'][1]:+.3f}]: "
              + ("inside" if eq["equivalent"] else "not inside") + f" ±{eq['margin']:g} (TOST, 2 x 2.5%)")
    return 0


def add_arguments(p) -> None:
    p.add_argument("--truth", default=catalog.TRUTH_TABLE,
                   help="demonstrations' true controllers (Phi_RAND's switching rate)")
    p.add_argument("--models", default=catalog.MODELS, help=f"folder holding <variant>/{catalog.POLICY_FILE}")
    p.add_argument("--train-reports", default=catalog.REPORT_DIRS["train"], help="folder of the train stages' reports")
    p.add_argument("--episodes-out", default=catalog.EVALUATE_EPISODES, help="evaluation missions as MCAP")
    p.add_argument("--out", default=catalog.REPORT_DIRS["evaluate"], help="folder of the metrics and figures")


COMMAND = Command("evaluate", "closed loop: F, Phi_GT, Phi_IMM, Phi_IMM-smoothed, Phi_RAND on the evaluation missions",
                  add_arguments, run, parallel=True)
main = COMMAND.main
