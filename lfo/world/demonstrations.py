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
from .mission import DEMONSTRATION, aggregate, run_mission, summarize
from ..parallel import imap_ordered


def simulate_mission(mission: int, cfg: Config):
    """Pure task: one expert mission -> (its MCAP bytes, its summary)."""
    rec = run_mission(cfg, mission, Expert(cfg), DEMONSTRATION)
    return encode_mission(rec, cfg, "expert", cfg.recording.scene_every), summarize(rec, cfg)


def simulate(cfg: Config, out_dir: str | Path, workers: int | None = None) -> dict[str, Any]:
    """Run ``cfg.mission.n_missions`` expert missions, write each to
    ``out_dir/mission_NNNN.mcap`` atomically, remove stale mission files, and return
    summary metrics."""
    out_dir = Path(out_dir)
    remove_stale_missions(out_dir, cfg.mission.n_missions)
    summaries = []
    for mission, (data, summary) in enumerate(imap_ordered(partial(simulate_mission, cfg=cfg),
                                                           range(cfg.mission.n_missions), workers, desc="simulate")):
        write_bytes(mission_path(out_dir, mission), data)  # streamed: one mission in memory at a time
        summaries.append(summary)
    return {"missions": len(summaries), **aggregate(summaries)}
