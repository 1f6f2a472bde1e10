"""The extract stage's work: MCAP missions -> parquet tables (observations, truth, attacks)."""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

from ..config import Config
from .atomic import AtomicGroup
from .episodes import EpisodeFileError, check_identity, params_json, read_mission
from .tables import TABLES, TableWriter, columns_for, mission_columns, table_metadata
from ..parallel import imap_ordered
from .catalog import MISSION_GLOB, mission_path, table_path


def _decode(task: tuple[str, int, bytes], cfg: Config):
    """Pure task: (file name, its mission number, MCAP bytes) -> the mission's record,
    which must be the expert's demonstration of that mission under these params."""
    path, mission, data = task
    mf = read_mission(path, cfg, data)
    check_identity(path, mf, cfg, mission)
    return mf.record


def _files(paths: list[Path]):
    for m, p in enumerate(paths):  # read lazily: the executor's window bounds the bytes in memory
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise EpisodeFileError(f"{p}: cannot read ({exc.strerror})") from exc
        yield str(p), m, data


def mission_files(cfg: Config, episodes_dir: str | Path) -> list[Path]:
    """The mission files params.yaml asks for, all present, none extra."""
    episodes_dir = Path(episodes_dir)
    paths = [mission_path(episodes_dir, m) for m in range(cfg.mission.n_missions)]
    missing = [p for p in paths if not p.exists()]
    odd = [p for p in paths if p.exists() and not p.is_file()]
    if odd:
        raise EpisodeFileError(f"{odd[0]}: not a file")
    if missing:
        raise EpisodeFileError(f"{missing[0]}: missing ({len(missing)} of {len(paths)} mission files "
                               f"absent; re-run simulate)")
    extra = sorted(set(episodes_dir.glob(MISSION_GLOB)) - set(paths))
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
        writers = {t: TableWriter(group.path(table_path(out_dir, t)), columns_for(t, cfg), meta) for t in TABLES}
        try:
            for rec in imap_ordered(partial(_decode, cfg=cfg), _files(paths), workers, desc="extract",
                                    total=len(paths)):
                for table, cols in mission_columns(rec, cfg).items():
                    writers[table].write(cols)
                    rows[table] += len(next(iter(cols.values())))
        except BaseException:
            _close_all(writers.values(), raise_first=False)
            raise
        _close_all(writers.values(), raise_first=True)
    return {"missions": len(paths), **{f"rows_{t}": n for t, n in rows.items()}}


def _close_all(writers, raise_first: bool) -> None:
    """Close every writer; the first failure (a full disk) raised if ``raise_first``."""
    first = None
    for w in writers:
        try:
            w.close()
        except Exception as exc:  # noqa: BLE001
            first = first or exc
    if first is not None and raise_first:
        raise first
