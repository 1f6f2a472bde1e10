"""`lfo train --variant gt|imm` (DVC stages train_gt, train_imm)."""
from __future__ import annotations

import time

from .. import config
from . import workers


def run(args) -> int:
    from tqdm import tqdm

    from .. import plots
    from ..datasets import build_dataset
    from ..imitator import layout_from_config, save_policy, split_by_episode, train_policy
    from ..io.reports import write_json
    from ..metrics import accuracy_report
    from ..tracking import stage_run
    import torch
    cfg = config.load(args.params)
    torch.set_num_threads(1)  # same bytes run to run on one machine (not across CPU types)
    torch.use_deterministic_algorithms(True)
    variant = args.variant
    sections = ("team", "intruders", "train") + (("imm",) if variant == "imm" else ())
    with stage_run(f"train_{variant}", {"variant": variant, **cfg.sections(sections)}, args.params) as tracker:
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
        from ..imitator import MLPPolicy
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
        tracker.log_metrics({k: v for k, v in report.items() if k not in ("history",)})
        for epoch, (tl, vl, ta, va) in enumerate(zip(*(res.history[k] for k in
                                                         ("train_loss", "val_loss", "train_accuracy", "val_accuracy")))):
            tracker.log_metrics({"epoch_train_loss": tl, "epoch_val_loss": vl, "epoch_train_accuracy": ta,
                             "epoch_val_accuracy": va}, step=epoch)
        tracker.log_artifact(args.report)
        tracker.log_artifact(args.curve)
        tracker.log_model(pol.model, ds.X[:5], f"{args.out}/policy.pt")
    print(f"train {variant}: train accuracy {report['train_accuracy']:.3f}, validation {report['validation_accuracy']:.3f}"
          f" (vs truth {report['validation_accuracy_vs_truth']:.3f}), {report['epochs_run']} epochs, "
          f"{seconds:.1f} s -> {args.out}")
    return 0
