"""`lfo validate` (DVC stage validate): the paper's IMM validation (fig. 4)."""
from __future__ import annotations

import time

from ... import config
from ...io import catalog
from ..command import Command, workers


def run(args) -> int:
    import numpy as np

    from ...evaluation import plots
    from ...io.reports import write_json, write_timing
    from ...inference.labelling import METHOD_NAMES, METHODS
    from ..tracking import stage_run
    from ...inference.validation import validate
    from ...world.controllers import labels
    cfg = config.load(args.params)
    out = catalog.validation_files(args.out)
    params = cfg.sections(("seed", "robot", "barrier", "team", "controllers", "noise", "imm", "validation"))
    with stage_run("validate", params, args.params) as tracker:
        t0 = time.perf_counter()
        res = validate(cfg, workers(args))
        series = res.pop("_timeline_arrays")
        truth = series.pop("truth")
        seconds = time.perf_counter() - t0
        write_json(out.metrics, res)
        write_timing(out.timing, {"wall_seconds": seconds})
        t = np.arange(len(truth)) * cfg.robot.dt
        tm = res["timeline_motion_models"]
        plots.mode_timeline(out.timeline, t, truth, series,
                            f"IMM validation: random switching, minimum sojourn {cfg.validation.min_sojourn_s} s "
                            "(paper fig. 4); online / smoothed over all sequences: "
                            + ", ".join(f"{m} {tm[m]['online']:.3f} / {tm[m]['smoothed']:.3f}" for m in tm), labels(cfg))
        n = cfg.validation.n_sequences
        each = f"{n} sequences x {cfg.validation.duration_s:g} s, the same in every setting; bars: +-1 s.e."
        so = res["sweep_min_sojourn"]
        plots.sweep_plot(out.sweep_min_sojourn, [r["min_sojourn_s"] for r in so],
                         {METHOD_NAMES[m]: [r[m] for r in so] for m in METHODS}, "minimum sojourn time [s]",
                         f"Accuracy vs minimum sojourn\n({each})",
                         errors={METHOD_NAMES[m]: [r[f"{m}_sem"] for r in so] for m in METHODS})
        sz = res["sweep_sigma_z"]
        plots.sweep_plot(out.sweep_sigma_z, [r["sigma_z"] for r in sz],
                         {METHOD_NAMES[m]: [r[m] for r in sz] for m in METHODS}, "observation noise sigma_z [m]",
                         f"Accuracy vs observation noise\n({each})", logx=True,
                         errors={METHOD_NAMES[m]: [r[f"{m}_sem"] for r in sz] for m in METHODS})
        tracker.log_metrics({"timeline": res["timeline"], "timeline_motion_models": tm, "wall_seconds": seconds})
        for path in (out.metrics, out.timeline, out.sweep_min_sojourn, out.sweep_sigma_z):
            tracker.log_artifact(path)
    tl = res["timeline"]
    print("validate: " + ", ".join(f"{m} {tl[m]:.3f}" for m in METHODS)
          + f" at minimum sojourn {cfg.validation.min_sojourn_s} s -> {args.out}")
    return 0


def add_arguments(p) -> None:
    p.add_argument("--out", default=catalog.REPORT_DIRS["validate"], help="folder of the metrics and figures")


COMMAND = Command("validate", "the paper's IMM validation (fig. 4): random switching, no mission", add_arguments, run,
                  parallel=True)
main = COMMAND.main
