"""`lfo label` (DVC stage label): the IMM filter bank labels every step."""
from __future__ import annotations

import sys
import time

from ... import config
from ...io import catalog
from ..command import Command, workers


def run(args) -> int:
    import numpy as np

    from ...evaluation import plots
    from ...io.reports import pick, write_json, write_timing
    from ...io.tables import ObservationReader, read_truth_column, write_labels
    from ...inference.labelling import METHOD_NAMES, METHODS, label_missions
    from ...world.controllers import labels, names
    from ...evaluation.metrics import accuracy_report
    from ..tracking import stage_run
    cfg = config.load(args.params)
    params = cfg.sections(("robot", "barrier", "team", "intruders", "controllers", "regions", "noise", "imm"))
    with stage_run("label", params, args.params) as tracker:
        t0 = time.perf_counter()
        obs = ObservationReader(args.observations, cfg.team.n_robots, cfg.intruders.n_intruders)
        truth = read_truth_column(args.truth, "controller", obs.lengths)
        pred: dict[str, list[np.ndarray]] = {m: [] for m in METHODS}
        true, pis, first = [], [], []
        filter_counts = np.zeros(3, np.int64)

        def stream():  # write each mission as it comes; keep only its labels for scoring
            for lab, pi in label_missions(cfg, obs, workers(args)):
                true.append(truth[lab.mission])
                filter_counts[:] += lab.filter_counts
                for m in METHODS:
                    pred[m].append(lab.labels[m])
                if not first:
                    first.append(lab)
                if not any(pi is q for q in pis):  # one per batch, by its first mission
                    pis.append(pi)
                yield lab

        write_labels(args.out, stream(), cfg)
        seconds = time.perf_counter() - t0
        true = np.concatenate(true).astype(np.int64)
        metrics = {"steps": int(len(true)), "missions": len(obs.missions)}
        for m in METHODS:
            metrics[m] = accuracy_report(true, np.concatenate(pred[m]).astype(np.int64), names(cfg))
        if cfg.imm.em_iterations:
            metrics["em_transition_matrix"] = [pi.tolist() for pi in pis]
        # what the safety filter of the mode models did (never silently: counted, and said)
        metrics["safety_filter"] = {"motion_model": cfg.imm.motion_model,
                                    "mode_predictions": int(len(true)) * len(names(cfg)),
                                    **dict(zip(("qp_solved", "infeasible", "not_converged"),
                                               map(int, filter_counts)))}
        if filter_counts[1:].any():
            print(f"label: warning: the mode models' safety filter was infeasible {filter_counts[1]} and did not "
                  f"converge {filter_counts[2]} times (those predictions: the safe stop / the last iterate); "
                  f"see {catalog.detail_path(args.metrics)}", file=sys.stderr)
        # DVC's metrics file holds the headline numbers (README table: pooled, balanced and
        # per-controller recall of every method); counts and confusion matrices go to
        # detail.json beside it
        write_json(args.metrics, pick(metrics, ["steps", "missions", *(f"{m}.{k}" for m in METHODS
                                                                        for k in ("accuracy", "balanced_accuracy", "per_controller"))]))
        write_json(catalog.detail_path(args.metrics), metrics)
        timing = {"wall_seconds": seconds, "episode_steps_per_second": len(true) / seconds}
        write_timing(catalog.timing_path(args.metrics), timing)
        plots.inference_recall(args.figure, {f"{METHOD_NAMES[m]}: {metrics[m]['balanced_accuracy']:.3f} balanced, "
                                             f"{metrics[m]['accuracy']:.3f} pooled": metrics[m] for m in METHODS},
                               [f"{METHOD_NAMES[m]}: {metrics[m]['balanced_accuracy']:.3f} balanced, "
                                f"{metrics[m]['accuracy']:.3f} pooled" for m in ("online", "smoothed")],
                               f"Inference per controller, {len(obs.missions)} demonstration missions, "
                               f"{cfg.imm.motion_model.replace('_', '-')} models (paper fig. 6)", labels(cfg))
        lab0 = first[0]
        window = slice(0, min(len(lab0.episode), int(120 / cfg.robot.dt)))
        t = np.arange(len(lab0.episode))[window] * cfg.robot.dt
        plots.mode_timeline(args.timeline, t, truth[lab0.mission][window].astype(int),
                            {METHOD_NAMES[m]: lab0.labels[m][window].astype(int) for m in ("online", "smoothed")},
                            f"IMM on demonstration mission {lab0.mission} (first {t[-1]:.0f} s)", labels(cfg))
        tracker.log_metrics({k: v for k, v in metrics.items() if k != "em_transition_matrix"})
        tracker.log_metrics(timing)
        for path in (args.metrics, catalog.detail_path(args.metrics), args.figure, args.timeline):
            tracker.log_artifact(path)
    print("label: inference accuracy (pooled / balanced) " + ", ".join(
        f"{m} {metrics[m]['accuracy']:.3f} / {metrics[m]['balanced_accuracy']:.3f}" for m in METHODS)
          + f"; {timing['episode_steps_per_second']:.0f} episode-steps/s -> {args.out}")
    return 0


def add_arguments(p) -> None:
    p.add_argument("--observations", default=catalog.OBSERVATIONS_TABLE, help="observations table")
    p.add_argument("--truth", default=catalog.TRUTH_TABLE, help="true controllers, for scoring only")
    p.add_argument("--out", default=catalog.LABELS_TABLE, help="labels table")
    p.add_argument("--metrics", default=catalog.LABEL_METRICS, help="headline metrics file")
    p.add_argument("--figure", default=catalog.LABEL_FIGURE, help="inference figure (fig. 6)")
    p.add_argument("--timeline", default=catalog.LABEL_TIMELINE, help="timeline figure")


COMMAND = Command("label", "IMM filter bank: infer the controller at every step", add_arguments, run, parallel=True)
main = COMMAND.main
