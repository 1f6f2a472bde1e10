"""`lfo extract` (DVC stage extract): MCAP missions -> data/observations/*.parquet."""
from __future__ import annotations

import time
from pathlib import Path

from ... import config
from . import workers


def run(args) -> int:
    from ...io.extraction import extract
    from ...io.reports import write_json, write_timing
    from ..tracking import stage_run
    cfg = config.load(args.params)
    with stage_run("extract", cfg.sections(config.SIMULATION), args.params) as tracker:
        t0 = time.perf_counter()
        metrics = extract(cfg, args.episodes, args.out, workers(args))
        seconds = time.perf_counter() - t0
        write_json(args.metrics, metrics)
        write_timing(Path(args.metrics).with_name("timing.json"), {"wall_seconds": seconds})
        tracker.log_metrics({**metrics, "wall_seconds": seconds})
    print(f"extract: {metrics['missions']} missions, {metrics['rows_observations']} rows, "
          f"{seconds:.1f} s -> {args.out}")
    return 0
