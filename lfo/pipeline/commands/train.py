"""`lfo train --variant gt|imm|imm_smoothed` (DVC stages train_gt, train_imm, train_imm_smoothed)."""
from __future__ import annotations

import time
from pathlib import Path

from ... import config
from ...io import catalog
from ..command import Command

#: the keys of reports/train/<variant>.json (DVC metrics); the rest is in the detail file
HEADLINE = ("rows", "epochs_run", "label_accuracy_vs_truth", "train_accuracy", "validation_accuracy",
            "test_accuracy", "test_balanced_accuracy", "test_accuracy_vs_truth")


def run(args) -> int:
    from tqdm import tqdm

    from ...evaluation import plots
    from ...learning import serving
    from ...learning.datasets import build_dataset
    from ...learning.imitator import SPLITS, TEST, TRAIN, VALIDATION, MLPPolicy, layout_from_config, save_policy, split_episodes, train_policy
    from ...io.reports import pick, write_json, write_timing
    from ...evaluation.metrics import accuracy_report
    from ...world.controllers import names
    from ...world.policies import by_variant
    from ...io.atomic import raise_if_stopped
    from ..tracking import stage_run
    import torch
    cfg = config.load(args.params)
    args.out = args.out or str(catalog.model_dir(args.variant))
    args.report = args.report or str(catalog.train_report(args.variant))
    args.curve = args.curve or str(catalog.train_curve(args.variant))
    deterministic_torch(torch)
    variant = args.variant
    sections = ("team", "intruders", "train") + (("imm",) if variant != "gt" else ())
    with stage_run(f"train_{variant}", {"variant": variant, **cfg.sections(sections)}, args.params) as tracker:
        t0 = time.perf_counter()
        layout = layout_from_config(cfg)
        ds = build_dataset(variant, layout, args.observations, args.truth, args.labels)
        split = split_episodes(ds.keys, cfg.train.validation_fraction, cfg.train.test_fraction, cfg.train.seed)
        bar = tqdm(total=cfg.train.epochs, desc=f"train {variant}", unit="epoch", leave=False)

        def on_epoch(epoch, history) -> None:
            raise_if_stopped()  # a stop lost in a callback ends training at the epoch's end
            bar.update()
            bar.set_postfix(val_acc=f"{history['val_accuracy'][-1]:.3f}")

        res = train_policy(ds.X, ds.y, split, cfg.train, len(layout.controllers), on_epoch=on_epoch)
        bar.close()
        seconds = time.perf_counter() - t0
        policy_file = Path(args.out) / catalog.POLICY_FILE
        save_policy(policy_file, res, layout, cfg.train, variant)
        # the tracking agent logs the model (its longest job) while this process scores and plots
        serving.log(tracker, policy_file, ds.X[:5], f"phi_{variant}")  # the whole policy
        tracker.log_artifact(policy_file)
        pol = MLPPolicy(policy_file, layout)
        pred = pol.choose(ds.X)
        report = {"variant": variant, "policy": by_variant(variant).label, "rows": int(len(ds.y)),
                  "epochs_run": len(res.history["val_loss"]), "best_epoch": res.best_epoch,
                  "history": res.history, "features": list(layout.features),
                  "label_accuracy_vs_truth": float((ds.y == ds.truth).mean())}
        for code, name in zip((TRAIN, VALIDATION, TEST), SPLITS):
            rows = split == code
            report[f"{name}_rows"] = int(rows.sum())
            report[f"{name}_episodes"] = int(len(set(ds.keys[rows])))
            report[f"{name}_accuracy"] = float((pred[rows] == ds.y[rows]).mean())
        test = split == TEST
        # the reported learning accuracy: on the held-out test episodes, against the
        # variant's own labels (the paper's) and against the expert's true controller
        report["test"] = accuracy_report(ds.y[test], pred[test], names(cfg))
        report["test_balanced_accuracy"] = report["test"]["balanced_accuracy"]
        report["test_vs_truth"] = accuracy_report(ds.truth[test], pred[test], names(cfg))
        report["test_accuracy_vs_truth"] = report["test_vs_truth"]["accuracy"]
        # DVC's metrics file: the headline accuracies; everything (history, per-controller
        # reports, split sizes) in <variant>_detail.json beside it
        write_json(args.report, pick(report, HEADLINE))
        write_json(catalog.detail_path(args.report), report)
        write_timing(catalog.timing_path(args.report, variant), {"wall_seconds": seconds})
        plots.learning_curve(args.curve, res.history, f"Learning curve, {by_variant(variant).label}")
        tracker.log_metrics({k: v for k, v in report.items() if k not in ("history",)})
        tracker.log_metrics({"wall_seconds": seconds})
        for epoch, (tl, vl, ta, va) in enumerate(zip(*(res.history[k] for k in
                                                         ("train_loss", "val_loss", "train_accuracy", "val_accuracy")))):
            tracker.log_metrics({"epoch_train_loss": tl, "epoch_val_loss": vl, "epoch_train_accuracy": ta,
                                 "epoch_val_accuracy": va}, step=epoch)
        tracker.log_artifact(args.report)
        tracker.log_artifact(catalog.detail_path(args.report))
        tracker.log_artifact(args.curve)
    print(f"train {variant}: accuracy train {report['train_accuracy']:.3f}, validation {report['validation_accuracy']:.3f}, "
          f"test {report['test_accuracy']:.3f} (vs truth {report['test_accuracy_vs_truth']:.3f}), "
          f"{report['epochs_run']} epochs, {seconds:.1f} s -> {args.out}")
    return 0


def deterministic_torch(torch) -> None:
    """One thread (the same bytes run to run on one machine, not across CPU types) and
    deterministic algorithms for every eager op: what ``torch.use_deterministic_algorithms(True)``
    sets, without the import of torch._inductor (1.4 s a stage) that it makes only to set the
    compiler's flag too; lfo never compiles a model."""
    torch.set_num_threads(1)
    torch._C._set_deterministic_algorithms(True, warn_only=False)


def add_arguments(p) -> None:
    p.add_argument("--variant", choices=catalog.VARIANTS, required=True,
                   help="gt: true labels; imm: online IMM labels (the paper); imm_smoothed: smoothed IMM "
                        "labels (required)")
    p.add_argument("--observations", default=catalog.OBSERVATIONS_TABLE, help="observations table")
    p.add_argument("--truth", default=catalog.TRUTH_TABLE, help="true controllers (gt's labels)")
    p.add_argument("--labels", default=catalog.LABELS_TABLE, help="IMM labels (imm, imm_smoothed)")
    p.add_argument("--out", default=None, help=f"model folder (default: {catalog.MODELS}/<variant>)")
    p.add_argument("--report", default=None,
                   help=f"metrics file (default: {catalog.train_report('<variant>')})")
    p.add_argument("--curve", default=None, help=f"learning curve (default: {catalog.train_curve('<variant>')})")


COMMAND = Command("train", "learn Phi_GT, Phi_IMM or Phi_IMM-smoothed (MLP controller-selection policy)",
                  add_arguments, run)
main = COMMAND.main
