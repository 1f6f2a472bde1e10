"""`lfo validate` (DVC stage validate): the paper's IMM validation (fig. 4)."""
from __future__ import annotations

import time

from .. import config
from . import workers


def run(args) -> int:
    import numpy as np

    from .. import plots
    from ..io.reports import write_json
    from ..tracking import stage_run
    from ..validation import validate
    cfg = config.load(args.params)
    params = cfg.sections(("seed", "robot", "team", "controllers", "noise", "imm", "validation"))
    with stage_run("validate", params, args.params) as tracker:
        t0 = time.perf_counter()
        res = validate(cfg, workers(args))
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
        tracker.log_metrics({"timeline": res["timeline"]})
        for name in ("metrics.json", "timeline.png", "sweep_min_sojourn.png", "sweep_sigma_z.png"):
            tracker.log_artifact(f"{args.out}/{name}")
    tl = res["timeline"]
    print(f"validate: online {tl['online']:.3f}, smoothed {tl['smoothed']:.3f}, viterbi {tl['viterbi']:.3f} "
          f"at minimum sojourn {cfg.validation.min_sojourn_s} s -> {args.out}")
    return 0
