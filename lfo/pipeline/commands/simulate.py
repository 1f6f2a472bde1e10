"""`lfo simulate` (DVC stage simulate): expert missions -> data/episodes/*.mcap."""
from __future__ import annotations

import time

from ... import config
from ...io import catalog
from ..command import Command, workers


def run(args) -> int:
    from ...io.reports import write_json, write_timing
    from ...world.demonstrations import simulate
    from ..tracking import stage_run
    cfg = config.load(args.params)
    with stage_run("simulate", cfg.sections(config.SIMULATION), args.params) as tracker:
        t0 = time.perf_counter()
        metrics = simulate(cfg, args.out, workers(args))
        seconds = time.perf_counter() - t0
        write_json(args.metrics, metrics)
        write_timing(catalog.timing_path(args.metrics), {"wall_seconds": seconds})
        tracker.log_metrics({**metrics, "wall_seconds": seconds})
        tracker.log_artifact(args.metrics)
    print(f"simulate: {metrics['missions']} missions, {metrics['episodes']} episodes, {metrics['steps']} steps, "
          f"expert thwart rate {metrics['thwart_rate']:.3f}, {seconds:.1f} s -> {args.out}")
    return 0


def add_arguments(p) -> None:
    p.add_argument("--out", default=catalog.EPISODES, help="folder of the mission MCAP files")
    p.add_argument("--metrics", default=catalog.SIMULATE_METRICS, help="metrics file")


COMMAND = Command("simulate", f"expert missions -> {catalog.EPISODES}/*.mcap", add_arguments, run, parallel=True)
main = COMMAND.main
