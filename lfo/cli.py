"""The ``lfo`` command line: ``lfo <command> [options]``.

Each pipeline stage is a command here, and ``stages/<name>.py`` runs exactly it:
the command reads params and inputs, calls the pure package function, writes its
outputs atomically and records an MLflow run.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from . import config


def _workers(args) -> int | None:
    if args.workers is not None:
        return args.workers
    env = os.environ.get("LFO_WORKERS")
    return int(env) if env else None


def _scenario_check(args) -> int:
    import json

    from .scenario import format_report, scenario_check
    rep = scenario_check(config.load(args.params), args.episodes, _workers(args))
    print(format_report(rep))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rep, fh, indent=2)
    return 0


def _simulate(args) -> int:
    from .io.reports import write_json
    from .simulate import simulate
    from .tracking import stage_run
    cfg = config.load(args.params)
    with stage_run("simulate", cfg.sections(config.SIMULATION), args.params) as run:
        t0 = time.perf_counter()
        metrics = simulate(cfg, args.out, _workers(args))
        metrics["wall_seconds"] = time.perf_counter() - t0
        write_json(args.metrics, metrics)
        run.log_metrics(metrics)
        run.log_artifact(args.metrics)
    print(f"simulate: {metrics['missions']} missions, {metrics['episodes']} episodes, {metrics['steps']} steps, "
          f"expert thwart rate {metrics['thwart_rate']:.3f}, {metrics['wall_seconds']:.1f} s -> {args.out}")
    return 0


def _extract(args) -> int:
    from .extract import extract
    from .io.reports import write_json
    from .tracking import stage_run
    cfg = config.load(args.params)
    with stage_run("extract", cfg.sections(config.SIMULATION), args.params) as run:
        t0 = time.perf_counter()
        metrics = extract(cfg, args.episodes, args.out, _workers(args))
        metrics["wall_seconds"] = time.perf_counter() - t0
        write_json(args.metrics, metrics)
        run.log_metrics(metrics)
    print(f"extract: {metrics['missions']} missions, {metrics['rows_observations']} rows, "
          f"{metrics['wall_seconds']:.1f} s -> {args.out}")
    return 0


def _label(args) -> int:
    import numpy as np

    from . import plots
    from .controllers import CONTROLLERS
    from .io.reports import write_json
    from .io.tables import read_observations, read_truth_column, write_labels
    from .label import METHODS, label_missions
    from .metrics import accuracy_report
    from .tracking import stage_run
    cfg = config.load(args.params)
    params = cfg.sections(("robot", "team", "intruders", "controllers", "regions", "noise", "imm"))
    with stage_run("label", params, args.params) as run:
        t0 = time.perf_counter()
        obs = read_observations(args.observations, cfg.team.n_robots, cfg.intruders.n_intruders)
        truth = read_truth_column(args.truth, "controller")
        labels, pis = label_missions(cfg, obs, _workers(args))
        seconds = time.perf_counter() - t0
        write_labels(args.out, labels, cfg, cfg.imm.method)
        true = np.concatenate([truth[lab.mission] for lab in labels]).astype(np.int64)
        metrics = {"method": cfg.imm.method, "steps": int(len(true)), "missions": len(labels),
                   "wall_seconds": seconds, "episode_steps_per_second": len(true) / seconds}
        for m in METHODS:
            pred = np.concatenate([lab.labels[m] for lab in labels]).astype(np.int64)
            metrics[m] = accuracy_report(true, pred)
        metrics["accuracy"] = metrics[cfg.imm.method]["accuracy"]
        if cfg.imm.em_iterations:
            metrics["em_transition_matrix"] = [pi.tolist() for pi in pis]
        write_json(args.metrics, metrics)
        plots.occurrence_bars(args.figure, metrics["online"]["occurrences"],
                              {m: metrics[m]["correct"] for m in METHODS},
                              "Inference accuracy per controller (paper fig. 6)")
        lab0 = labels[0]
        window = slice(0, min(len(lab0.episode), int(120 / cfg.robot.dt)))
        t = np.arange(len(lab0.episode))[window] * cfg.robot.dt
        plots.mode_timeline(args.timeline, t, truth[lab0.mission][window].astype(int),
                            {m: lab0.labels[m][window].astype(int) for m in ("online", "smoothed")},
                            f"IMM on demonstration mission {lab0.mission} (first {t[-1]:.0f} s)")
        run.log_metrics({k: v for k, v in metrics.items() if k != "em_transition_matrix"})
        for path in (args.metrics, args.figure, args.timeline):
            run.log_artifact(path)
    print("label: " + ", ".join(f"{m} {metrics[m]['accuracy']:.3f}" for m in METHODS)
          + f" inference accuracy; {metrics['episode_steps_per_second']:.0f} episode-steps/s -> {args.out}")
    return 0


def _validate(args) -> int:
    import numpy as np

    from . import plots
    from .io.reports import write_json
    from .tracking import stage_run
    from .validation import validate
    cfg = config.load(args.params)
    params = cfg.sections(("seed", "robot", "team", "controllers", "noise", "imm", "validation"))
    with stage_run("validate", params, args.params) as run:
        t0 = time.perf_counter()
        res = validate(cfg, _workers(args))
        truth, online, smoothed = res.pop("_timeline_arrays")
        res["wall_seconds"] = time.perf_counter() - t0
        write_json(f"{args.out}/metrics.json", res)
        t = np.arange(len(truth)) * cfg.robot.dt
        plots.mode_timeline(f"{args.out}/timeline.png", t, truth, {"IMM online (paper)": online,
                                                                   "smoothed": smoothed},
                            f"IMM validation: random switching, minimum sojourn {cfg.validation.min_sojourn_s} s "
                            "(paper fig. 4)")
        methods = ("online", "smoothed", "viterbi")
        so = res["sweep_min_sojourn"]
        plots.sweep_plot(f"{args.out}/sweep_min_sojourn.png", [r["min_sojourn_s"] for r in so],
                         {m: [r[m] for r in so] for m in methods}, "minimum sojourn time [s]",
                         "Accuracy vs minimum sojourn")
        sz = res["sweep_sigma_z"]
        plots.sweep_plot(f"{args.out}/sweep_sigma_z.png", [r["sigma_z"] for r in sz],
                         {m: [r[m] for r in sz] for m in methods}, "observation noise sigma_z [m]",
                         "Accuracy vs observation noise", logx=True)
        run.log_metrics({"timeline": res["timeline"]})
        for name in ("metrics.json", "timeline.png", "sweep_min_sojourn.png", "sweep_sigma_z.png"):
            run.log_artifact(f"{args.out}/{name}")
    tl = res["timeline"]
    print(f"validate: online {tl['online']:.3f}, smoothed {tl['smoothed']:.3f}, viterbi {tl['viterbi']:.3f} "
          f"at minimum sojourn {cfg.validation.min_sojourn_s} s -> {args.out}")
    return 0


def _train(args) -> int:
    from tqdm import tqdm

    from . import plots
    from .datasets import build_dataset
    from .imitator import layout_from_config, save_policy, split_by_episode, train_policy
    from .io.reports import write_json
    from .metrics import accuracy_report
    from .tracking import stage_run
    import torch
    cfg = config.load(args.params)
    torch.set_num_threads(1)  # same bytes on every machine
    torch.use_deterministic_algorithms(True)
    variant = args.variant
    sections = ("team", "intruders", "train") + (("imm",) if variant == "imm" else ())
    with stage_run(f"train_{variant}", {"variant": variant, **cfg.sections(sections)}, args.params) as run:
        t0 = time.perf_counter()
        layout = layout_from_config(cfg)
        ds = build_dataset(variant, layout, args.observations, args.truth, args.labels)
        val = split_by_episode(ds.keys, cfg.train.validation_fraction, cfg.train.seed)
        bar = tqdm(total=cfg.train.epochs, desc=f"train {variant}", unit="epoch", leave=False)
        res = train_policy(ds.X, ds.y, val, cfg.train,
                           on_epoch=lambda e, h: (bar.update(), bar.set_postfix(val_acc=f"{h['val_accuracy'][-1]:.3f}")))
        bar.close()
        seconds = time.perf_counter() - t0
        save_policy(f"{args.out}/policy.pt", res, layout, cfg.train, variant)
        from .imitator import MLPPolicy
        pol = MLPPolicy(f"{args.out}/policy.pt", layout)
        pred = pol.logits(ds.X).argmax(-1)
        report = {"variant": variant, "rows": int(len(ds.y)), "train_rows": int((~val).sum()),
                  "validation_rows": int(val.sum()), "train_episodes": int(len(set(ds.keys[~val]))),
                  "validation_episodes": int(len(set(ds.keys[val]))),
                  "epochs_run": len(res.history["val_loss"]), "best_epoch": res.best_epoch,
                  "train_accuracy": float((pred[~val] == ds.y[~val]).mean()),
                  "validation_accuracy": float((pred[val] == ds.y[val]).mean()),
                  "validation": accuracy_report(ds.y[val], pred[val]),
                  "validation_accuracy_vs_truth": float((pred[val] == ds.truth[val]).mean()),
                  "label_accuracy_vs_truth": float((ds.y == ds.truth).mean()),
                  "history": res.history, "wall_seconds": seconds, "features": list(layout.features)}
        write_json(args.report, report)
        plots.learning_curve(args.curve, res.history, f"Learning curve, Phi_{variant.upper()}")
        run.log_metrics({k: v for k, v in report.items() if k not in ("history",)})
        for epoch, (tl, vl, ta, va) in enumerate(zip(*(res.history[k] for k in
                                                         ("train_loss", "val_loss", "train_accuracy", "val_accuracy")))):
            run.log_metrics({"epoch_train_loss": tl, "epoch_val_loss": vl, "epoch_train_accuracy": ta,
                             "epoch_val_accuracy": va}, step=epoch)
        run.log_artifact(args.report)
        run.log_artifact(args.curve)
        run.log_model(pol.model, ds.X[:5], f"{args.out}/policy.pt")
    print(f"train {variant}: train accuracy {report['train_accuracy']:.3f}, validation {report['validation_accuracy']:.3f}"
          f" (vs truth {report['validation_accuracy_vs_truth']:.3f}), {report['epochs_run']} epochs, "
          f"{seconds:.1f} s -> {args.out}")
    return 0


def _evaluate(args) -> int:
    from . import plots
    from .controllers import CONTROLLERS
    from .evaluate import POLICIES, evaluate, random_rate
    from .io.reports import read_json, write_json
    from .io.tables import read_truth_column
    from .tracking import stage_run
    cfg = config.load(args.params)
    sections = ("seed", "arena", "robot", "barrier", "team", "regions", "intruders", "controllers", "expert",
                "noise", "mission", "recording", "train", "evaluate")
    with stage_run("evaluate", cfg.sections(sections), args.params) as run:
        t0 = time.perf_counter()
        demo = read_truth_column(args.truth, "controller")
        rate = random_rate([demo[m] for m in sorted(demo)], cfg.robot.dt)
        models = {"gt": f"{args.models}/gt/policy.pt", "imm": f"{args.models}/imm/policy.pt"}
        keep = ("phi_imm", cfg.evaluate.animation_mission)
        metrics, kept = evaluate(cfg, models, rate, args.episodes_out, _workers(args), keep)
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
        plots.occurrence_bars(f"{args.out}/imitation.png", pol["phi_imm"]["imitation"]["occurrences"],
                              {"Phi_IMM": pol["phi_imm"]["imitation"]["correct"],
                               "Phi_GT": pol["phi_gt"]["imitation"]["correct"]},
                              "Imitation: the policy's choice vs F's, per F's controller (paper fig. 8)")
        plots.accuracy_bars(f"{args.out}/learning_accuracy.png",
                            {k.replace("phi_", "Phi_").upper().replace("PHI_", "Phi_"): v["validation_accuracy"]
                             for k, v in metrics["learning"].items()},
                            "Learning accuracy on the validation set (paper fig. 7)", "validation accuracy")
        plots.episode_animation(f"{args.out}/episode.gif", kept, cfg, "Phi_IMM", cfg.evaluate.animation_seconds,
                                cfg.evaluate.animation_every)
        run.log_metrics({"policies": {p: {k: v for k, v in pol[p].items() if k != "imitation"} for p in POLICIES}})
        for name in ("metrics.json", "mission_performance.png", "imitation.png", "learning_accuracy.png",
                     "episode.gif"):
            run.log_artifact(f"{args.out}/{name}")
    print("evaluate: mission performance " + ", ".join(
        f"{p} {pol[p]['mission_performance']:.3f} [{pol[p]['ci95'][0]:.3f}, {pol[p]['ci95'][1]:.3f}]" for p in POLICIES)
        + f"; imitation Phi_IMM {pol['phi_imm']['imitation_accuracy']:.3f}, Phi_GT {pol['phi_gt']['imitation_accuracy']:.3f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    def cmd(name: str, func, help: str):
        p = sub.add_parser(name, help=help)
        p.add_argument("--params", default="params.yaml", help="parameter file (default: params.yaml)")
        p.add_argument("--workers", type=int, default=None,
                       help="worker processes (default: $LFO_WORKERS or all cores)")
        p.set_defaults(func=func)
        return p

    sc = cmd("scenario-check", _scenario_check, "expert vs random thwart rates, controller shares, safety")
    sc.add_argument("--episodes", type=int, default=200, help="at least this many episodes per policy")
    sc.add_argument("--json", default=None, help="also write the report as JSON here")
    sim = cmd("simulate", _simulate, "expert missions -> data/episodes/*.mcap")
    sim.add_argument("--out", default="data/episodes")
    sim.add_argument("--metrics", default="reports/simulate/metrics.json")
    ex = cmd("extract", _extract, "MCAP missions -> data/observations/*.parquet")
    ex.add_argument("--episodes", default="data/episodes")
    ex.add_argument("--out", default="data/observations")
    ex.add_argument("--metrics", default="reports/extract/metrics.json")
    lb = cmd("label", _label, "IMM filter bank: infer the controller at every step")
    lb.add_argument("--observations", default="data/observations/observations.parquet")
    lb.add_argument("--truth", default="data/observations/truth.parquet", help="for scoring only")
    lb.add_argument("--out", default="data/labels/labels.parquet")
    lb.add_argument("--metrics", default="reports/label/metrics.json")
    lb.add_argument("--figure", default="reports/label/inference.png")
    lb.add_argument("--timeline", default="reports/label/timeline.png")
    va = cmd("validate", _validate, "the paper's IMM validation (fig. 4): random switching, no mission")
    va.add_argument("--out", default="reports/validation")
    tr = cmd("train", _train, "learn Phi_GT or Phi_IMM (MLP controller-selection policy)")
    tr.add_argument("--variant", choices=("gt", "imm"), required=True)
    tr.add_argument("--observations", default="data/observations/observations.parquet")
    tr.add_argument("--truth", default="data/observations/truth.parquet")
    tr.add_argument("--labels", default="data/labels/labels.parquet")
    tr.add_argument("--out", default=None, help="default: data/models/<variant>")
    tr.add_argument("--report", default=None, help="default: reports/train/<variant>.json")
    tr.add_argument("--curve", default=None, help="default: reports/train/<variant>_curve.png")
    ev = cmd("evaluate", _evaluate, "closed loop: F, Phi_GT, Phi_IMM, Phi_RAND on the evaluation missions")
    ev.add_argument("--truth", default="data/observations/truth.parquet", help="demonstrations (Phi_RAND's rate)")
    ev.add_argument("--models", default="data/models")
    ev.add_argument("--train-reports", default="reports/train")
    ev.add_argument("--episodes-out", default="data/evaluate", help="evaluation missions as MCAP")
    ev.add_argument("--out", default="reports/evaluate")
    args = ap.parse_args(argv)
    if args.command == "train":
        args.out = args.out or f"data/models/{args.variant}"
        args.report = args.report or f"reports/train/{args.variant}.json"
        args.curve = args.curve or f"reports/train/{args.variant}_curve.png"
    try:
        return args.func(args)
    except (config.ConfigError, ValueError) as exc:
        print(f"lfo {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
