"""`lfo evaluate` (DVC stage evaluate): the policies in closed loop."""
from __future__ import annotations

import time

from .. import config
from . import workers


def run(args) -> int:
    from .. import plots
    from ..controllers import CONTROLLERS
    from ..evaluate import POLICIES, evaluate, random_rate
    from ..io.reports import read_json, write_json
    from ..io.tables import read_truth_column
    from ..tracking import stage_run
    cfg = config.load(args.params)
    sections = config.SIMULATION + ("train", "evaluate")
    with stage_run("evaluate", cfg.sections(sections), args.params) as tracker:
        t0 = time.perf_counter()
        demo = read_truth_column(args.truth, "controller")
        rate = random_rate([demo[m] for m in sorted(demo)], cfg.robot.dt)
        models = {"gt": f"{args.models}/gt/policy.pt", "imm": f"{args.models}/imm/policy.pt"}
        keep = ("phi_imm", cfg.evaluate.animation_mission)
        metrics, kept = evaluate(cfg, models, rate, args.episodes_out, workers(args), keep)
        metrics["wall_seconds"] = time.perf_counter() - t0
        train = {v: read_json(f"{args.train_reports}/{v}.json") for v in ("gt", "imm")}
        metrics["learning"] = {f"phi_{v}": {"train_accuracy": train[v]["train_accuracy"],
                                             "validation_accuracy": train[v]["validation_accuracy"]}
                               for v in train}
        write_json(f"{args.out}/metrics.json", metrics)
        pol = metrics["policies"]
        plots.accuracy_bars(f"{args.out}/mission_performance.png",
                            {p: pol[p]["mission_performance"] for p in POLICIES},
                            f"Mission performance, {metrics['episodes_per_policy']} episodes (paper fig. 9)",
                            "thwarted / initiated attacks", {p: pol[p]["ci95"] for p in POLICIES})
        # each policy runs its own trajectories, so counts are comparable within a policy only:
        # the figure is Phi_IMM's (as in the paper); Phi_GT's numbers are in metrics.json
        plots.occurrence_bars(f"{args.out}/imitation.png", pol["phi_imm"]["imitation"]["occurrences"],
                              {"Phi_IMM": pol["phi_imm"]["imitation"]["correct"]},
                              "Phi_IMM's choice vs F's in the same state, per F's controller (paper fig. 8)")
        plots.accuracy_bars(f"{args.out}/learning_accuracy.png",
                            {k.replace("phi_", "Phi_").upper().replace("PHI_", "Phi_"): v["validation_accuracy"]
                             for k, v in metrics["learning"].items()},
                            "Learning accuracy on the validation set (paper fig. 7)", "validation accuracy")
        plots.episode_animation(f"{args.out}/episode.gif", kept, cfg, "Phi_IMM", cfg.evaluate.animation_seconds,
                                cfg.evaluate.animation_every)
        tracker.log_metrics({"policies": {p: {k: v for k, v in pol[p].items() if k != "imitation"} for p in POLICIES}})
        for name in ("metrics.json", "mission_performance.png", "imitation.png", "learning_accuracy.png",
                     "episode.gif"):
            tracker.log_artifact(f"{args.out}/{name}")
    print("evaluate: mission performance " + ", ".join(
        f"{p} {pol[p]['mission_performance']:.3f} [{pol[p]['ci95'][0]:.3f}, {pol[p]['ci95'][1]:.3f}]" for p in POLICIES)
        + f"; imitation Phi_IMM {pol['phi_imm']['imitation_accuracy']:.3f}, Phi_GT {pol['phi_gt']['imitation_accuracy']:.3f}")
    return 0
