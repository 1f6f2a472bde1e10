"""The simulate stage's work: expert missions to MCAP files, in parallel, deterministic."""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config
from .controllers import CONTROLLERS
from .expert import Expert
from .io.episodes import write_mission
from .mission import DEMONSTRATION, run_mission, summarize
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
    steps = np.sum([s.controller_steps for s in summaries], axis=0)
    decided = sum(s.attacks - s.censored for s in summaries)
    return {
        "missions": len(summaries), "episodes": sum(s.episodes for s in summaries),
        "steps": int(steps.sum()), "attacks": sum(s.attacks for s in summaries),
        "thwarted": sum(s.thwarted for s in summaries), "breached": sum(s.breached for s in summaries),
        "censored": sum(s.censored for s in summaries),
        "thwart_rate": sum(s.thwarted for s in summaries) / decided if decided else float("nan"),
        "collisions": sum(s.collisions for s in summaries), "arena_exits": sum(s.arena_exits for s in summaries),
        "qp_infeasible": sum(s.qp_infeasible for s in summaries),
        "controller_share": {name: float(steps[j] / steps.sum()) for j, name in enumerate(CONTROLLERS)},
    }
