"""`lfo extract` (DVC stage extract): MCAP missions -> data/observations/*.parquet."""
from __future__ import annotations

import time

from ... import config
from ...io import catalog
from ..command import Command, workers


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
        write_timing(catalog.timing_path(args.metrics), {"wall_seconds": seconds})
        tracker.log_metrics({**metrics, "wall_seconds": seconds})
    print(f"extract: {metrics['missions']} missions, {metrics['rows_observations']} rows, "
          f"{seconds:.1f} s -> {args.out}")
    return 0


def add_arguments(p) -> None:
    p.add_argument("--episodes", default=catalog.EPISODES, help="folder of the mission MCAP files")
    p.add_argument("--out", default=catalog.OBSERVATIONS, help="folder of the parquet tables")
    p.add_argument("--metrics", default=catalog.EXTRACT_METRICS, help="metrics file")


COMMAND = Command("extract", f"MCAP missions -> {catalog.OBSERVATIONS}/*.parquet", add_arguments, run, parallel=True)
main = COMMAND.main
