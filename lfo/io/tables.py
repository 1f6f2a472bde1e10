"""Parquet I/O for the extracted tables (columns in :mod:`lfo.io.schema`).

Float columns are written without dictionary encoding, with BYTE_STREAM_SPLIT and
zstd (smaller and faster than the defaults here); one row group per mission.  Every
page carries its CRC (parquet's page checksum) and every read verifies it: a corrupted
page is refused in one line naming the file, the row group and the column
(docs/data.md, Hostile files).
"""
from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Mapping, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..config import Config
from ..errors import LfoError
from ..world.intruders import OUTCOMES
from ..world.mission import MissionRecord
from ..world.robot import projected_points
from .schema import ATTACK_COLUMNS, Column, arrow_schema, label_columns, observation_columns, truth_columns

TABLES = ("observations", "truth", "attacks")


class TableError(LfoError):
    """A parquet table cannot be used; the message names the file, the column and the value."""


def columns_for(table: str, cfg: Config) -> list[Column]:
    n, m = cfg.team.n_robots, cfg.intruders.n_intruders
    return {"observations": observation_columns(n, m), "truth": truth_columns(n, m),
            "attacks": ATTACK_COLUMNS}[table]


def _keys(rec: MissionRecord) -> dict[str, np.ndarray]:
    n = len(rec.t)
    return {"mission": np.full(n, rec.mission, np.int32), "episode": rec.episode.astype(np.int32),
            "step": np.arange(n, dtype=np.int32), "t": rec.t}


def put_columns(cols: dict[str, np.ndarray], prefix: str, arr: np.ndarray, parts: str | tuple = "xy") -> None:
    """The inverse of :func:`xy_columns`: arr [row, count, len(parts)] as columns
    ``{prefix}_{part}_{i}``, all of part 0 first."""
    for a, part in enumerate(parts):
        for i in range(arr.shape[1]):
            cols[f"{prefix}_{part}_{i}"] = arr[:, i, a]


def mission_columns(rec: MissionRecord, cfg: Config) -> dict[str, dict[str, np.ndarray]]:
    """The three tables' columns for one mission."""
    obs = _keys(rec)
    put_columns(obs, "z", rec.z)
    put_columns(obs, "e_hat", rec.e_hat)
    truth = _keys(rec)
    put_columns(truth, "pose", rec.pose, ("x", "y", "theta"))
    put_columns(truth, "p", projected_points(rec.pose, cfg.robot.projection_distance))
    put_columns(truth, "intruder", rec.intruder_pos)
    for m in range(rec.intruder_mode.shape[1]):
        truth[f"intruder_mode_{m}"] = rec.intruder_mode[:, m]
    put_columns(truth, "e_act", rec.e_act)
    truth.update(controller=rec.controller, expert_choice=rec.expert_choice,
                 barrier_intervened=rec.barrier_intervened, qp_infeasible=rec.qp_infeasible)
    n_att = len(rec.attack_start)
    attacks = {"mission": np.full(n_att, rec.mission, np.int32), "attack": np.arange(n_att, dtype=np.int32),
               "intruder": rec.attack_intruder.astype(np.int32), "episode": rec.attack_episode.astype(np.int32),
               "start_step": rec.attack_start.astype(np.int32), "end_step": rec.attack_end.astype(np.int32),
               "outcome": rec.attack_outcome.astype(np.int8),
               "outcome_name": np.array([OUTCOMES[o] for o in rec.attack_outcome], dtype=object)}
    return {"observations": obs, "truth": truth, "attacks": attacks}


class TableWriter:
    """Streams row groups (one per mission) of one table to a parquet file."""

    def __init__(self, path: Path, cols: list[Column], metadata: dict[str, str]):
        self.path = path
        self.schema = arrow_schema(cols, metadata)
        floats = [c.name for c in cols if pa.types.is_floating(c.dtype)]
        others = [c.name for c in cols if not pa.types.is_floating(c.dtype)]
        with self._full():
            self.writer = pq.ParquetWriter(
                path, self.schema, compression="zstd", use_dictionary=others,
                column_encoding={name: "BYTE_STREAM_SPLIT" for name in floats}, write_statistics=True,
                write_page_checksum=True)

    @contextlib.contextmanager
    def _full(self):
        """A full disk or a size limit: one line naming the output (lfo.io.atomic)."""
        from .atomic import resource_error
        try:
            yield
        except OSError as exc:
            raise resource_error(exc, self.path) or exc

    def write(self, columns: dict[str, np.ndarray]) -> None:
        arrays = [pa.array(columns[f.name], type=f.type) for f in self.schema]
        with self._full():
            self.writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))

    def close(self) -> None:
        """Finish the file; the writer is closed after this, whatever happened (a failed
        close must not be retried by pyarrow's finaliser, which prints its error)."""
        try:
            with self._full():
                self.writer.close()
        finally:
            self.writer.is_open = False


def table_metadata(cfg: Config, params_json: str) -> dict[str, str]:
    from ..world.controllers import names
    return {"lfo.params": params_json, "lfo.controllers": json.dumps(list(names(cfg))),
            "lfo.n_robots": str(cfg.team.n_robots), "lfo.n_intruders": str(cfg.intruders.n_intruders)}


#: what pyarrow raises for a damaged file (a flipped byte in a footer's column name is a
#: UnicodeDecodeError, one in its schema can be a KeyError)
_ARROW_ERRORS = (OSError, pa.ArrowException, UnicodeDecodeError, KeyError)


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())  # pyarrow's messages may end in, or hold, newlines


def _unreadable(path: Path, exc: Exception) -> TableError:
    """The error for a table pyarrow could not read; for a page that fails its checksum,
    naming the first row group and column that does (each read alone to find it)."""
    if "checksum verification failed" not in str(exc):
        return TableError(f"{path}: cannot read parquet table: {_one_line(exc)}")
    try:
        with pq.ParquetFile(path, page_checksum_verification=True) as f:
            for group in range(f.metadata.num_row_groups):
                for column in f.schema_arrow.names:
                    try:
                        f.read_row_group(group, columns=[column])
                    except _ARROW_ERRORS:
                        return TableError(f"{path}: row group {group}, column {column}: a page fails its "
                                          f"checksum (the file is corrupted; re-run the stage that writes it)")
    except _ARROW_ERRORS:
        pass
    return TableError(f"{path}: a page fails its checksum (the file is corrupted; re-run the stage that writes it)")


def read_table(path: str | Path, columns: list[str] | None = None) -> pa.Table:
    """The table (or some of its ``columns``), every page's checksum verified."""
    path = Path(path)
    try:
        return pq.read_table(path, columns=columns, page_checksum_verification=True)
    except _ARROW_ERRORS as exc:
        raise _unreadable(path, exc) from exc


def read_schema(path: str | Path) -> pa.Schema:
    path = Path(path)
    if path.exists() and not path.is_file():
        raise TableError(f"{path}: not a file")
    try:
        return pq.read_schema(path)
    except _ARROW_ERRORS as exc:
        raise TableError(f"{path}: cannot read parquet table: {_one_line(exc)}") from exc


def check_schema(path: str | Path, schema: pa.Schema, cols: list[Column]) -> None:
    """The table has exactly the columns ``cols`` (of :mod:`lfo.io.schema`), each of its
    dtype; else a :class:`TableError` naming the first column that differs."""
    if len(set(schema.names)) != len(schema.names):
        dup = next(n for n in schema.names if schema.names.count(n) > 1)
        raise TableError(f"{path}: column {dup} appears twice")
    names = set(schema.names)
    for c in cols:
        if c.name not in names:
            raise TableError(f"{path}: column {c.name} missing ({len(cols)} expected; written for another "
                             f"team size or by another lfo version? re-run the stage that writes it)")
        got = schema.field(c.name).type
        if got != c.dtype:
            raise TableError(f"{path}: column {c.name} has dtype {got}, expected {c.dtype}")
    extra = [n for n in schema.names if n not in {c.name for c in cols}]
    if extra:
        raise TableError(f"{path}: column {extra[0]} is not one of this table's {len(cols)} columns "
                         f"(written for another team size?)")


def read_checked(path: str | Path, cols: list[Column], columns: list[str] | None = None) -> pa.Table:
    """A table whose schema is checked against ``cols`` before it is read."""
    check_schema(path, read_schema(path), cols)
    return read_table(path, columns)


def _dims(path: Path, schema: pa.Schema) -> tuple[int, int]:
    """(robots, intruders) of an extracted table, from its ``lfo.*`` metadata."""
    meta = schema.metadata or {}
    try:
        return int(meta[b"lfo.n_robots"]), int(meta[b"lfo.n_intruders"])
    except (KeyError, ValueError) as exc:
        raise TableError(f"{path}: metadata lfo.n_robots / lfo.n_intruders missing or not integers: "
                         f"not a table written by lfo extract") from exc


class MissionObservations(NamedTuple):
    mission: int
    episode: np.ndarray  # [time]
    z: np.ndarray  # [time, robot, 2]
    e_hat: np.ndarray  # [time, intruder, 2]


def xy_columns(tbl: pa.Table, prefix: str, count: int) -> np.ndarray:
    """Columns ``{prefix}_x_i, {prefix}_y_i`` (i < count) as an array [row, count, 2]."""
    return np.stack([np.stack([tbl.column(f"{prefix}_{a}_{i}").to_numpy() for a in "xy"], -1)
                     for i in range(count)], axis=1)


def _runs(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the runs of equal values in the mission column ``m``."""
    bounds = np.flatnonzero(np.diff(m)) + 1
    return np.concatenate([[0], bounds]).astype(int), np.concatenate([bounds, [len(m)]]).astype(int)


def split_missions(tbl: pa.Table) -> list[tuple[int, pa.Table]]:
    """Rows grouped by mission, in file order (the table is written mission by mission)."""
    m = tbl.column("mission").to_numpy()
    return [(int(m[s]), tbl.slice(s, e - s)) for s, e in zip(*_runs(m))]


#: the largest |coordinate| (m) an observation may hold: the arena is a few metres across, so
#: anything past this is a corrupted or foreign table (NaN stays: a dropped frame)
PLAUSIBLE_M = 1e3


def _observations(tbl: pa.Table, n_robots: int, n_intruders: int, path: Path) -> list[MissionObservations]:
    out = []
    for mission, part in split_missions(tbl):
        obs = MissionObservations(mission, part.column("episode").to_numpy(), xy_columns(part, "z", n_robots),
                                  xy_columns(part, "e_hat", n_intruders))
        _check_mission(path, obs, part.column("step").to_numpy())
        out.append(obs)
    return out


def _check_mission(path: Path, obs: MissionObservations, step: np.ndarray) -> None:
    """A mission's rows in order (step 0, 1, ..., episodes never going back) and its
    positions finite and within :data:`PLAUSIBLE_M` (or NaN: no observation that step)."""
    where = f"{path}: mission = {obs.mission}"
    wrong = np.flatnonzero(step != np.arange(len(step)))
    if wrong.size:
        raise TableError(f"{where}: row {wrong[0]} has step = {step[wrong[0]]}, expected {wrong[0]} (rows out of "
                         "order, or missing)")
    back = np.flatnonzero(np.diff(obs.episode) < 0)
    if back.size:
        raise TableError(f"{where}, step {back[0] + 1}: episode goes back from {obs.episode[back[0]]} to "
                         f"{obs.episode[back[0] + 1]}")
    if len(obs.z) and np.isnan(obs.z[0]).any():
        raise TableError(f"{where}, step 0: z is NaN: a mission's first frame must be observed (the IMM starts "
                         "from it; simulate never drops it)")
    for name, a in (("z", obs.z), ("e_hat", obs.e_hat)):
        bad = np.argwhere(~(np.abs(a) <= PLAUSIBLE_M) & ~np.isnan(a))
        if bad.size:
            k, i, c = (int(x) for x in bad[0])
            raise TableError(f"{where}, step {k}: {name}_{'xy'[c]}_{i} = {float(a[k, i, c])!r}: not a position "
                             f"(infinite, or beyond {PLAUSIBLE_M:g} m)")


class ObservationReader:
    """The observations table, read a few missions at a time (only the row groups that
    hold them, found from the mission column itself: the footer's statistics, which no
    checksum covers, are not trusted), so that a stage need not hold the whole data set."""

    def __init__(self, path: str | Path, n_robots: int, n_intruders: int):
        self.path, self.n_robots, self.n_intruders = Path(path), n_robots, n_intruders
        check_schema(self.path, read_schema(self.path), observation_columns(n_robots, n_intruders))
        try:  # (no column chunk's metadata is touched: pyarrow 26 aborts the process on some corrupted ones)
            with pq.ParquetFile(self.path, page_checksum_verification=True) as f:
                per_group = [f.read_row_group(g, columns=["mission"]).column("mission").to_numpy()
                             for g in range(f.metadata.num_row_groups)]
        except _ARROW_ERRORS as exc:
            raise _unreadable(self.path, exc) from exc
        m = np.concatenate(per_group) if per_group else np.zeros(0, np.int32)
        starts, ends = _runs(m) if len(m) else (np.zeros(0, int), np.zeros(0, int))
        #: mission ids in file order, and their numbers of steps
        self.missions = [int(x) for x in m[starts]]
        self.lengths = dict(zip(self.missions, (ends - starts).tolist()))
        if len(set(self.missions)) != len(self.missions):
            raise TableError(f"{path}: the rows of a mission are not contiguous")
        #: mission -> the row groups holding its rows
        self._groups: dict[int, list[int]] = {}
        for g, part in enumerate(per_group):
            for mission in np.unique(part).tolist():
                self._groups.setdefault(int(mission), []).append(g)

    def read(self, missions: list[int]) -> list[MissionObservations]:
        """The given missions, in file order (every page's checksum verified)."""
        wanted = [int(x) for x in missions]
        groups = sorted({g for mission in wanted for g in self._groups.get(mission, ())})
        try:
            with pq.ParquetFile(self.path, page_checksum_verification=True) as f:
                tbl = f.read_row_groups(groups)
        except _ARROW_ERRORS as exc:
            raise _unreadable(self.path, exc) from exc
        tbl = tbl.filter(pc.is_in(tbl.column("mission"), value_set=pa.array(wanted, pa.int32())))
        return _observations(tbl, self.n_robots, self.n_intruders, self.path)


class _ByMission(dict):
    """mission -> array; a mission the table lacks is an error naming the table."""

    def __init__(self, path: Path, items) -> None:
        super().__init__(items)
        self.path = path

    def __missing__(self, mission: int):
        raise TableError(f"{self.path}: mission = {mission}: no rows (the table is from another extraction?)")


def read_truth_column(path: str | Path, column: str,
                      expect: Mapping[int, int] | None = None) -> dict[int, np.ndarray]:
    """One column of the truth table, mission by mission; the whole schema is checked
    first (team size from the table's metadata).  ``expect`` (mission -> steps, e.g.
    :attr:`ObservationReader.lengths`): those missions must all be there, that long."""
    path = Path(path)
    schema = read_schema(path)
    check_schema(path, schema, truth_columns(*_dims(path, schema)))
    if column not in schema.names:
        raise TableError(f"{path}: column {column} is not a truth column")
    parts = split_missions(read_table(path, ["mission", column]))
    out = _ByMission(path, ((m, part.column(column).to_numpy()) for m, part in parts))
    if len(out) != len(parts):
        raise TableError(f"{path}: the rows of a mission are not contiguous")
    for mission, steps in (expect or {}).items():
        if len(out[mission]) != steps:
            raise TableError(f"{path}: mission = {mission} has {len(out[mission])} rows, the observations {steps}")
    return out


def write_labels(path: str | Path, labels, cfg: Config) -> None:
    """data/labels/labels.parquet: one row group per mission (atomic).  ``labels`` may be
    a generator: each mission is written as it comes."""
    from ..world.controllers import names
    from .atomic import atomic_path
    library = names(cfg)
    cols = label_columns(cfg.team.n_robots, library)
    with atomic_path(path) as tmp:
        w = TableWriter(tmp, cols, {"lfo.controllers": json.dumps(list(library))})
        try:
            for lab in labels:
                T = len(lab.episode)
                c = {"mission": np.full(T, lab.mission, np.int32), "episode": lab.episode.astype(np.int32),
                     "step": np.arange(T, dtype=np.int32)}
                for j, name in enumerate(library):
                    c[f"mu_{name}"] = lab.mu[:, j]
                    c[f"mu_lagged_{name}"] = lab.mu_lagged[:, j]
                    c[f"mu_smoothed_{name}"] = lab.mu_smoothed[:, j]
                for m, v in lab.labels.items():
                    c[f"label_{m}"] = v
                put_columns(c, "x_hat", lab.x_hat)
                w.write(c)
        finally:
            w.close()
