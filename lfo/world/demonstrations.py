"""The simulate stage's work: expert missions to MCAP files, in parallel, deterministic."""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

from ..config import Config
from .expert import Expert
from ..io.atomic import write_bytes
from ..io.catalog import mission_path
from ..io.episodes import encode_mission, remove_stale_missions
from .mission import DEMONSTRATION, aggregate, run_missions, summarize
from ..parallel import batches, imap_ordered


def simulate_missions(missions: list[int], cfg: Config) -> list[tuple[bytes, Any]]:
    """Pure task: a batch of expert missions, stepped together -> each one's (MCAP bytes,
    summary)."""
    return [(encode_mission(rec, cfg, "expert", cfg.recording.scene_every), summarize(rec, cfg))
            for rec in run_missions(cfg, missions, Expert(cfg), DEMONSTRATION)]


def simulate(cfg: Config, out_dir: str | Path, workers: int | None = None) -> dict[str, Any]:
    """Run ``cfg.mission.n_missions`` expert missions, write each to
    ``out_dir/mission_NNNN.mcap`` atomically, remove stale mission files, and return
    summary metrics."""
    out_dir = Path(out_dir)
    remove_stale_missions(out_dir, cfg.mission.n_missions)
    summaries = []
    work = batches(list(range(cfg.mission.n_missions)), workers)
    for batch, results in zip(work, imap_ordered(partial(simulate_missions, cfg=cfg), work, workers,
                                                  desc="simulate", size=len)):
        for mission, (data, summary) in zip(batch, results):
            write_bytes(mission_path(out_dir, mission), data)  # streamed: one batch in memory at a time
            summaries.append(summary)
    return {"missions": len(summaries), **aggregate(summaries)}
