"""Parquet tables written by ``extract``: one place for their columns, dtypes and units.

``observations`` holds only what the imitator may see; ``truth`` is for GT training
and for scoring; ``attacks`` has one row per attack.  Per-robot columns are suffixed
with the robot index ``_0 .. _{N-1}``, per-intruder columns with ``_0 .. _{M-1}``.
"""
from __future__ import annotations

from typing import NamedTuple

import pyarrow as pa


class Column(NamedTuple):
    name: str
    dtype: pa.DataType
    unit: str
    doc: str


def _key_columns() -> list[Column]:
    return [Column("mission", pa.int32(), "", "mission index"),
            Column("episode", pa.int32(), "", "episode index within the mission (0 includes the prelude)"),
            Column("step", pa.int32(), "", "simulation step k within the mission"),
            Column("t", pa.float64(), "s", "simulated time k * dt")]


def observation_columns(n_robots: int, n_intruders: int) -> list[Column]:
    cols = _key_columns()
    for axis in "xy":
        cols += [Column(f"z_{axis}_{i}", pa.float64(), "m",
                        f"observed SI point of robot i, {axis} (NaN: dropped frame)") for i in range(n_robots)]
    for axis in "xy":
        cols += [Column(f"e_hat_{axis}_{m}", pa.float64(), "m",
                        f"the imitator's observation of intruder m, {axis}") for m in range(n_intruders)]
    return cols


def truth_columns(n_robots: int, n_intruders: int) -> list[Column]:
    cols = _key_columns()
    for part, unit in (("x", "m"), ("y", "m"), ("theta", "rad")):
        cols += [Column(f"pose_{part}_{i}", pa.float64(), unit, f"true pose of robot i, {part}")
                 for i in range(n_robots)]
    for axis in "xy":
        cols += [Column(f"p_{axis}_{i}", pa.float64(), "m", f"true SI point of robot i, {axis}")
                 for i in range(n_robots)]
    for axis in "xy":
        cols += [Column(f"intruder_{axis}_{m}", pa.float64(), "m", f"true intruder m, {axis}")
                 for m in range(n_intruders)]
    cols += [Column(f"intruder_mode_{m}", pa.int8(), "", "0 loiter, 1 attack, 2 retreat")
             for m in range(n_intruders)]
    for axis in "xy":
        cols += [Column(f"e_act_{axis}_{m}", pa.float64(), "m",
                        f"the expert's own noisy view of intruder m, {axis} (what F and the goal rules acted on)")
                 for m in range(n_intruders)]
    cols += [Column("controller", pa.int8(), "", "controller in use (index into controllers.library)"),
             Column("expert_choice", pa.int8(), "", "F(x, e_act) in the same state"),
             Column("barrier_intervened", pa.bool_(), "", "the barrier certificate changed the command"),
             Column("qp_infeasible", pa.bool_(), "", "infeasible barrier QP: the team was stopped")]
    return cols


ATTACK_COLUMNS = [
    Column("mission", pa.int32(), "", "mission index"),
    Column("attack", pa.int32(), "", "attack index within the mission"),
    Column("intruder", pa.int32(), "", "intruder index"),
    Column("episode", pa.int32(), "", "episode the attack was initiated in"),
    Column("start_step", pa.int32(), "", "step of the switch to ATTACK"),
    Column("end_step", pa.int32(), "", "step of the outcome; -1 if censored"),
    Column("outcome", pa.int8(), "", "0 thwarted, 1 breached, 2 censored"),
    Column("outcome_name", pa.string(), "", "thwarted / breached / censored"),
]


def arrow_schema(cols: list[Column], metadata: dict[str, str] | None = None) -> pa.Schema:
    return pa.schema([pa.field(c.name, c.dtype) for c in cols], metadata=metadata)


def markdown_table(cols: list[Column]) -> str:
    rows = ["| column | dtype | unit | meaning |", "|---|---|---|---|"]
    rows += [f"| `{c.name}` | {c.dtype} | {c.unit} | {c.doc} |" for c in cols]
    return "\n".join(rows)


def label_columns(n_robots: int, controllers: tuple) -> list[Column]:
    """The label table's columns; ``controllers``: the library's names in index order."""
    cols = [Column("mission", pa.int32(), "", "mission index"),
            Column("episode", pa.int32(), "", "episode index"),
            Column("step", pa.int32(), "", "simulation step k")]
    cols += [Column(f"mu_{name}", pa.float64(), "", f"IMM online probability (after z(k)) that controller(k) = {name}")
             for name in controllers]
    cols += [Column(f"mu_lagged_{name}", pa.float64(), "", f"one-step-lag probability (after z(k+1)) that "
                    f"controller(k) = {name}") for name in controllers]
    cols += [Column(f"mu_smoothed_{name}", pa.float64(), "", f"smoothed probability that controller(k) = {name}")
             for name in controllers]
    cols += [Column(f"label_{m}", pa.int8(), "", f"inferred controller, {m} method")
             for m in ("online", "lagged", "smoothed", "viterbi")]
    for axis in "xy":
        cols += [Column(f"x_hat_{axis}_{i}", pa.float64(), "m", f"IMM estimate of robot i's SI point, {axis}")
                 for i in range(n_robots)]
    return cols
