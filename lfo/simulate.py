"""The simulate stage's work: expert missions to MCAP files, in parallel, deterministic."""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

from .config import Config
from .expert import Expert
from .io.episodes import write_mission
from .mission import DEMONSTRATION, aggregate, run_mission, summarize
from .parallel import imap_ordered


def mission_path(out_dir: Path, mission: int) -> Path:
    return Path(out_dir) / f"mission_{mission:04d}.mcap"


def _one(mission: int, cfg: Config, out_dir: Path):
    rec = run_mission(cfg, mission, Expert(cfg), DEMONSTRATION)
    write_mission(mission_path(out_dir, mission), rec, cfg, "expert", cfg.recording.scene_every)
    return summarize(rec, cfg)


def simulate(cfg: Config, out_dir: str | Path, workers: int | None = None) -> dict[str, Any]:
    """Run ``cfg.mission.n_missions`` expert missions, write each to
    ``out_dir/mission_NNNN.mcap`` atomically, remove stale mission files, and return
    summary metrics."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    wanted = {mission_path(out_dir, m).name for m in range(cfg.mission.n_missions)}
    for stale in out_dir.glob("mission_*.mcap"):
        if stale.name not in wanted:
            stale.unlink()
    summaries = list(imap_ordered(partial(_one, cfg=cfg, out_dir=out_dir), range(cfg.mission.n_missions),
                                  workers, desc="simulate"))
    return {"missions": len(summaries), **aggregate(summaries)}
