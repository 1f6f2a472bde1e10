"""The extract stage's work: MCAP missions -> parquet tables (observations, truth, attacks)."""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

from .config import Config
from .io.atomic import AtomicGroup
from .io.episodes import EpisodeFileError, params_json, read_mission
from .io.tables import TABLES, TableWriter, columns_for, mission_columns, table_metadata
from .parallel import imap_ordered
from .simulate import mission_path


def _decode(task: tuple[str, bytes], cfg: Config):
    """Pure task: (file name, MCAP bytes) -> the mission's record."""
    path, data = task
    return read_mission(path, cfg, data).record


def _files(paths: list[Path]):
    for p in paths:  # read lazily: the executor's window bounds the bytes in memory
        yield str(p), p.read_bytes()


def mission_files(cfg: Config, episodes_dir: str | Path) -> list[Path]:
    """The mission files params.yaml asks for, all present, none extra."""
    episodes_dir = Path(episodes_dir)
    paths = [mission_path(episodes_dir, m) for m in range(cfg.mission.n_missions)]
    missing = [p for p in paths if not p.exists()]
    if missing:
        raise EpisodeFileError(f"{missing[0]}: missing ({len(missing)} of {len(paths)} mission files "
                               f"absent; re-run simulate)")
    extra = sorted(set(episodes_dir.glob("mission_*.mcap")) - set(paths))
    if extra:
        raise EpisodeFileError(f"{extra[0]}: not part of mission.n_missions = {cfg.mission.n_missions}")
    return paths


def extract(cfg: Config, episodes_dir: str | Path, out_dir: str | Path,
            workers: int | None = None) -> dict[str, Any]:
    """Write ``out_dir/{observations,truth,attacks}.parquet``: all three or none."""
    out_dir = Path(out_dir)
    paths = mission_files(cfg, episodes_dir)
    meta = table_metadata(cfg, params_json(cfg))
    rows = dict.fromkeys(TABLES, 0)
    with AtomicGroup() as group:
        writers = {t: TableWriter(group.path(out_dir / f"{t}.parquet"), columns_for(t, cfg), meta) for t in TABLES}
        try:
            for rec in imap_ordered(partial(_decode, cfg=cfg), _files(paths), workers, desc="extract",
                                    total=len(paths)):
                for table, cols in mission_columns(rec, cfg).items():
                    writers[table].write(cols)
                    rows[table] += len(next(iter(cols.values())))
        finally:
            for w in writers.values():
                w.close()
    return {"missions": len(paths), **{f"rows_{t}": n for t, n in rows.items()}}
