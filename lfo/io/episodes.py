"""Missions as MCAP files: Foxglove well-known schemas to draw the scene, lfo's own
channels (:mod:`lfo.io.messages`) for everything later stages need, the mission's
params and seed as MCAP metadata.  Log time is simulated time (step * dt).

Foxglove channels: ``/arena`` (foxglove.SceneUpdate once: regions B, r_r, r_R, r_S and
the walls), ``/scene`` (foxglove.SceneUpdate every ``scene_every`` steps: robot
bodies and headings, intruders coloured by mode with their capture discs, the
controller's name), ``/defenders`` (foxglove.PosesInFrame every step).

Written and read a whole mission at a time (:mod:`lfo.io.protowire` for the messages,
:mod:`lfo.io.mcapfile` for the file: every CRC written and checked); the layout and the
measured speed: docs/data.md (The episode files).
"""
from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
import zstandard
from google.protobuf.message import DecodeError
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding
from mcap_protobuf.schema import build_file_descriptor_set

from .. import __version__
from ..config import SIMULATION, Config
from ..world.controllers import names
from ..errors import LfoError, size_text
from ..world.intruders import BREACHED, CENSORED, OUTCOMES, THWARTED
from ..world.mission import DEMONSTRATION, EVALUATION, IMM_VALIDATION, MissionRecord
from . import messages as msg
from . import protowire as pw
from .atomic import write_bytes
from .catalog import MISSION_GLOB, mission_path
from .mcapfile import McapBuilder, McapFormatError, message_headers, read_messages

FRAME = "arena"
METADATA = "lfo"
PER_STEP = ("/lfo/controller", "/lfo/team", "/lfo/intruders", "/lfo/observation")
REQUIRED = PER_STEP + ("/lfo/attack", "/lfo/episode")
_MODE_COLOURS = [Color(r=0.95, g=0.8, b=0.1, a=1), Color(r=0.9, g=0.1, b=0.1, a=1),
                 Color(r=0.5, g=0.5, b=0.5, a=1)]  # loiter, attack, retreat


#: the purpose index of a mission's seed (``SeedSequence(seed, spawn_key=(purpose, mission))``)
PURPOSES = {DEMONSTRATION: "demonstration", EVALUATION: "evaluation", IMM_VALIDATION: "validation"}
MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END = struct.Struct("<BQI")  # opcode, length, data_section_crc


class EpisodeFileError(LfoError):
    """A recorded mission file cannot be used; the message names the file and the problem."""


class MissionFile(NamedTuple):
    record: MissionRecord
    policy: str
    meta: dict[str, Any]


def _ns(step: int, dt: float) -> int:
    return int(step) * int(round(dt * 1e9))


def _stamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _circle(radius: float, colour: Color, n: int = 96) -> LinePrimitive:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return LinePrimitive(type=LinePrimitive.LINE_LOOP, thickness=0.01, color=colour,
                         points=[Point3(x=float(radius * np.cos(t)), y=float(radius * np.sin(t)), z=0.0)
                                 for t in a])


def _arena_scene(cfg: Config) -> SceneUpdate:
    a, r = cfg.arena, cfg.regions
    walls = LinePrimitive(type=LinePrimitive.LINE_LOOP, thickness=0.02, color=Color(r=0.2, g=0.2, b=0.2, a=1),
                          points=[Point3(x=a.x_min, y=a.y_min), Point3(x=a.x_max, y=a.y_min),
                                  Point3(x=a.x_max, y=a.y_max), Point3(x=a.x_min, y=a.y_max)])
    lines = [walls, _circle(r.r_B, Color(r=0.05, g=0.15, b=0.6, a=1)),
             _circle(r.r_r, Color(r=0.2, g=0.4, b=0.85, a=1)), _circle(r.r_R, Color(r=0.5, g=0.7, b=1.0, a=1)),
             _circle(r.r_S, Color(r=0.6, g=0.6, b=0.6, a=0.6))]
    disc = CylinderPrimitive(pose=Pose(position=Vector3(z=-0.002), orientation=Quaternion(w=1)),
                             size=Vector3(x=2 * r.r_B, y=2 * r.r_B, z=0.002), color=Color(r=0.05, g=0.15, b=0.6, a=0.5))
    return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(0), frame_id=FRAME, id="regions",
                                             frame_locked=True, lines=lines, cylinders=[disc])])


def _slots(first: int, count: int) -> list[float]:
    return [pw.sentinel(i) for i in range(first, first + count)]


def _yaw_slots(first: int) -> Quaternion:
    z, w = _slots(first, 2)
    return Quaternion(z=z, w=w)


def _defender_templates(cfg: Config) -> tuple[pw.Template, pw.Template]:
    """/defenders (PosesInFrame) and the scene's defenders entity, each robot's (x, y,
    sin(theta/2), cos(theta/2)) to fill: 4 slots a robot."""
    n, diam = cfg.team.n_robots, cfg.robot.diameter
    poses, bodies, arrows = [], [], []
    for i in range(n):
        x, y = _slots(4 * i, 2)
        poses.append(Pose(position=Vector3(x=x, y=y), orientation=_yaw_slots(4 * i + 2)))
        bodies.append(CylinderPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.015), orientation=_yaw_slots(4 * i + 2)),
                                        size=Vector3(x=diam, y=diam, z=0.03), color=Color(r=0.1, g=0.6, b=0.2, a=1)))
        arrows.append(ArrowPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.035), orientation=_yaw_slots(4 * i + 2)),
                                     shaft_length=0.06, shaft_diameter=0.012, head_length=0.03,
                                     head_diameter=0.03, color=Color(r=1, g=1, b=1, a=1)))
    return (pw.Template(PosesInFrame(frame_id=FRAME, poses=poses), 4 * n, repeats=1),
            pw.Template(SceneEntity(frame_id=FRAME, id="defenders", cylinders=bodies, arrows=arrows), 4 * n,
                        repeats=2))


def _intruder_template(cfg: Config) -> pw.Template:
    """The scene's intruders entity: each intruder's (x, y, r, g, b): 5 slots."""
    eps = cfg.intruders.capture_radius
    spheres, discs = [], []
    for m in range(cfg.intruders.n_intruders):
        x, y, r, g, b = _slots(5 * m, 5)
        spheres.append(SpherePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.02), orientation=Quaternion(w=1)),
                                       size=Vector3(x=0.05, y=0.05, z=0.05), color=Color(r=r, g=g, b=b, a=1)))
        discs.append(CylinderPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.0), orientation=Quaternion(w=1)),
                                       size=Vector3(x=2 * eps, y=2 * eps, z=0.003), color=Color(r=r, g=g, b=b, a=0.25)))
    return pw.Template(SceneEntity(frame_id=FRAME, id="intruders", spheres=spheres, cylinders=discs),
                       5 * cfg.intruders.n_intruders, repeats=2)


def _controller_entity(cfg: Config, text: str) -> bytes:
    """The scene's controller entity but its timestamp (field 1, written before it)."""
    label = TextPrimitive(pose=Pose(position=Vector3(x=cfg.arena.x_min + 0.1, y=cfg.arena.y_max + 0.1),
                                    orientation=Quaternion(w=1)),
                          billboard=True, font_size=0.1, color=Color(r=0, g=0, b=0, a=1), text=text)
    return SceneEntity(frame_id=FRAME, id="controller", texts=[label]).SerializeToString()


def params_json(cfg: Config) -> str:
    """The simulation params (:data:`lfo.config.SIMULATION`) as canonical JSON."""
    return json.dumps(cfg.sections(SIMULATION), sort_keys=True)


def remove_stale_missions(folder: str | Path, n_missions: int) -> None:
    """Make ``folder`` (a folder of missions) if need be and remove its mission files
    beyond the first ``n_missions`` (left by a run with more)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    wanted = {mission_path(folder, m).name for m in range(n_missions)}
    for stale in folder.glob(MISSION_GLOB):
        if stale.name not in wanted:
            stale.unlink()


def write_mission(path: str | Path, rec: MissionRecord, cfg: Config, policy: str = "expert",
                  scene_every: int = 3, label=None, origin: dict[str, str] | None = None) -> None:
    """Write one mission atomically (see :func:`encode_mission`)."""
    write_bytes(path, encode_mission(rec, cfg, policy, scene_every, label, origin))


#: name of the optional metadata record saying where a mission was recorded (e.g. the Robotarium)
ORIGIN = "lfo_origin"


def read_origin(path: str | Path) -> dict[str, str]:
    """The :data:`ORIGIN` metadata record of an episode MCAP ({} for lfo's own runs)."""
    with open(path, "rb") as fh:
        for m in make_reader(fh).iter_metadata():
            if m.name == ORIGIN:
                return dict(m.metadata)
    return {}


#: every channel of an episode file, in channel-id order, with its message type
CHANNELS = (("/arena", SceneUpdate), ("/scene", SceneUpdate), ("/defenders", PosesInFrame),
            ("/lfo/controller", msg.Controller), ("/lfo/team", msg.Team), ("/lfo/intruders", msg.Intruders),
            ("/lfo/observation", msg.Observation), ("/lfo/attack", msg.AttackEvent), ("/lfo/episode", msg.Episode))
#: the order of a step's messages: attack ends (at the step they ended), a new episode,
#: attack initiations, the per-step channels, the scene
_RANK = {"end": 0, "/lfo/episode": 1, "start": 2, "/lfo/controller": 3, "/lfo/team": 4, "/lfo/intruders": 5,
         "/lfo/observation": 6, "/defenders": 7, "/scene": 8}


def encode_mission(rec: MissionRecord, cfg: Config, policy: str = "expert", scene_every: int = 3,
                   label=None, origin: dict[str, str] | None = None) -> bytes:
    """One mission as the bytes of an MCAP file.  ``label(k)`` may give the scene's text
    at step k (default: the controller in use); ``origin``, a second metadata record
    (:data:`ORIGIN`) saying where the mission was recorded (none for lfo's own runs).

    Every message of a channel is serialized at once (:mod:`lfo.io.protowire`), the file
    built by :class:`lfo.io.mcapfile.McapBuilder`: the same messages as protobuf objects
    and mcap's Writer gave, written in a fraction of the time."""
    dt_ns = int(round(cfg.robot.dt * 1e9))
    n = len(rec.t)
    library = names(cfg)
    b = McapBuilder(f"lfo {__version__}")
    b.add_metadata(METADATA, {
        "params": params_json(cfg), "mission": str(rec.mission), "seed": json.dumps(list(rec.seed)),
        "policy": policy, "n_steps": str(n), "lfo_version": __version__,
        "schema_version": msg.SCHEMA_VERSION, "controllers": json.dumps(list(library))})
    if origin is not None:
        b.add_metadata(ORIGIN, {str(k): str(v) for k, v in origin.items()})
    schemas: dict[str, int] = {}
    channel: dict[str, int] = {}
    for topic, kind in CHANNELS:
        name = kind.DESCRIPTOR.full_name
        if name not in schemas:
            schemas[name] = b.add_schema(name, "protobuf", build_file_descriptor_set(kind).SerializeToString())
        channel[topic] = b.add_channel(topic, schemas[name], MessageEncoding.Protobuf)

    groups: list[tuple[str, int, np.ndarray, list]] = []  # (topic, rank, steps, payload segments)

    def one_each(topic: str, rank: int, at: np.ndarray, payloads: list[bytes]) -> None:
        groups.append((topic, rank, np.asarray(at, np.int64), [pw.Var.lookup(payloads, np.arange(len(payloads)))]))

    one_each("/arena", -1, np.zeros(1), [_arena_scene(cfg).SerializeToString()])
    steps = np.arange(n, dtype=np.int64)
    step = pw.varints(steps, key=0x08)  # field 1 (step) of every lfo message: none at step 0

    k = len(library)
    mids = [msg.Controller(index=j, name=library[j], expert_choice=e, policy=policy).SerializeToString()
            for j in range(k) for e in range(k)]
    groups.append(("/lfo/controller", _RANK["/lfo/controller"], steps, [
        step, pw.Var.lookup(mids, rec.controller.astype(np.int64) * k + rec.expert_choice.astype(np.int64)),
        pw.packed_doubles(pw.tag(msg.Controller, "e_act"), rec.e_act.reshape(n, -1))]))

    flags = [msg.Team(barrier_intervened=bool(i & 1), qp_infeasible=bool(i & 2)).SerializeToString() for i in range(4)]
    groups.append(("/lfo/team", _RANK["/lfo/team"], steps, [
        step, pw.packed_doubles(pw.tag(msg.Team, "pose"), rec.pose.reshape(n, -1)),
        pw.Var.lookup(flags, rec.barrier_intervened.astype(np.int64) + 2 * rec.qp_infeasible.astype(np.int64))]))

    modes, code = np.unique(rec.intruder_mode.astype(np.int64).reshape(n, -1), axis=0, return_inverse=True)
    groups.append(("/lfo/intruders", _RANK["/lfo/intruders"], steps, [
        step, pw.packed_doubles(pw.tag(msg.Intruders, "position"), rec.intruder_pos.reshape(n, -1)),
        pw.Var.lookup([msg.Intruders(mode=m.tolist()).SerializeToString() for m in modes], code.reshape(-1))]))

    groups.append(("/lfo/observation", _RANK["/lfo/observation"], steps, [
        step, pw.packed_doubles(pw.tag(msg.Observation, "z"), rec.z.reshape(n, -1)),
        pw.packed_doubles(pw.tag(msg.Observation, "e_hat"), rec.e_hat.reshape(n, -1))]))

    ns = steps.astype(np.uint64) * np.uint64(dt_ns)
    seconds = pw.varints(ns // np.uint64(1_000_000_000), key=0x08)
    nanos = pw.varints(ns % np.uint64(1_000_000_000), key=0x10)
    stamp_length = seconds.length + nanos.length
    stamp = [pw.const(b"\x0a", n), stamp_length.astype(np.uint8)[:, None], seconds, nanos]  # field 1, < 128 bytes
    half = rec.pose[:, :, 2] / 2
    robots = np.stack([rec.pose[:, :, 0], rec.pose[:, :, 1], np.sin(half), np.cos(half)], axis=2).reshape(n, -1)
    poses, bodies = _defender_templates(cfg)
    groups.append(("/defenders", _RANK["/defenders"], steps, stamp + [poses.fill(robots)]))

    shown = steps[::scene_every]
    colour = np.array([[c.r, c.g, c.b] for c in _MODE_COLOURS])[rec.intruder_mode[shown].astype(np.int64)]
    intruders = np.concatenate([rec.intruder_pos[shown], colour], axis=2).reshape(len(shown), -1)
    texts = [label(int(j)) if label is not None else f"{policy}: {library[int(rec.controller[j])]}" for j in shown]
    table = sorted(set(texts))
    which = {t: i for i, t in enumerate(table)}
    stamp_at = [seg[shown] if not isinstance(seg, pw.Var) else pw.Var(seg.data[shown], seg.length[shown])
                for seg in stamp]
    entity = bytes((pw.tag(SceneUpdate, "entities"),))
    scene = []
    for body in (bodies.fill(robots[shown]), _intruder_template(cfg).fill(intruders),
                 pw.Var.lookup([_controller_entity(cfg, t) for t in table], [which[t] for t in texts])):
        size = pw.total_length(stamp_at, len(shown)) + pw.seg_length(body)
        scene += [pw.const(entity, len(shown)), pw.varints(size, omit_zero=False)] + stamp_at + [body]
    groups.append(("/scene", _RANK["/scene"], shown, scene))

    starts = np.flatnonzero(np.diff(rec.episode)) + 1
    first = np.concatenate([[0], starts]).astype(np.int64) if n else np.zeros(0, np.int64)
    one_each("/lfo/episode", _RANK["/lfo/episode"], first,
             [msg.Episode(step=int(j), episode=int(rec.episode[j])).SerializeToString() for j in first])
    for kind, at in (("start", rec.attack_start), ("end", np.where(rec.attack_end >= 0, rec.attack_end, n))):
        one_each("/lfo/attack", _RANK[kind], at, [
            msg.AttackEvent(step=int(at[a]), attack=a, intruder=int(rec.attack_intruder[a]),
                            episode=int(rec.attack_episode[a]),
                            kind="initiated" if kind == "start" else OUTCOMES[int(rec.attack_outcome[a])])
            .SerializeToString() for a in range(len(at))])

    records, chans, when, rank, seq = [], [], [], [], []
    for topic, r, at, segments in groups:
        rows = len(at)
        log = at.astype(np.uint64) * np.uint64(dt_ns)
        head = message_headers(channel[topic], pw.total_length(segments, rows), log)
        done, idx = pw.assemble([head] + segments, rows)
        records += done
        chans.append(np.full(rows, channel[topic], np.int64))
        when.append(at[idx])
        rank.append(np.full(rows, r, np.int64))
        seq.append(idx)
    chans, when, rank, seq = (np.concatenate(x) for x in (chans, when, rank, seq))
    order = np.lexsort((seq, rank, when))  # a step's messages in rank order, attacks in attack order
    return b.finish([records[i] for i in order.tolist()], chans[order], when[order].astype(np.uint64) * np.uint64(dt_ns))


def _fail(path: Path, problem: str) -> EpisodeFileError:
    return EpisodeFileError(f"{path}: {problem}")


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                return f"{prefix}{key}"
            diff = _first_difference(a[key], b[key], f"{prefix}{key}.")
            if diff:
                return diff
        return ""
    return "" if a == b else prefix.rstrip(".")


def check_integrity(path: Path, data: bytes) -> int:
    """Refuse a file unless every byte is as written: both magics, the footer, the
    summary CRC (summary and footer fields), the data-end record and the data-section
    CRC (header, chunks, message indexes, metadata).  The seeking reader checks only
    chunk CRCs, and only non-zero ones: a file written by :func:`encode_mission` always
    has all three CRCs, so a stored 0 is compared like any other value.  Returns where
    the data-end record starts (the end of the data section)."""
    view = memoryview(data)
    end = len(data) - len(MAGIC) - _FOOTER.size
    if end < len(MAGIC) + _DATA_END.size or view[:8] != MAGIC or view[-8:] != MAGIC:
        raise _fail(path, "truncated or corrupted MCAP (no MCAP magic at its start and end)")
    opcode, length, start, _, summary_crc = _FOOTER.unpack_from(data, end)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - 9:
        raise _fail(path, "truncated or corrupted MCAP (no footer record before the closing magic)")
    if start == 0:
        raise _fail(path, "no summary section: the file is truncated or was not finished")
    if not len(MAGIC) + _DATA_END.size <= start <= end:
        raise _fail(path, f"truncated or corrupted MCAP (footer summary_start = {start} outside the file)")
    crc = zlib.crc32(view[start:end + _FOOTER.size - 4])
    if crc != summary_crc:
        raise _fail(path, f"truncated or corrupted MCAP (summary CRC 0x{summary_crc:08x}, computed 0x{crc:08x})")
    data_end = start - _DATA_END.size
    opcode, length, data_crc = _DATA_END.unpack_from(data, data_end)
    if opcode != Opcode.DATA_END or length != _DATA_END.size - 9:
        raise _fail(path, "truncated or corrupted MCAP (no data-end record before the summary)")
    crc = zlib.crc32(view[:data_end])  # the leading magic included, as mcap's writer and readers do
    if crc != data_crc:
        why = " (the file has none: written by an older lfo? re-run simulate)" if data_crc == 0 else ""
        raise _fail(path, f"truncated or corrupted MCAP (data section CRC 0x{data_crc:08x}{why}, "
                          f"computed 0x{crc:08x})")
    return data_end


def _fields(cfg_dims: tuple[int, int]) -> dict[str, list[pw.Field]]:
    """How :func:`lfo.io.protowire.parse_rows` reads each per-step lfo message (their
    fields in :mod:`lfo.io.messages`), for n robots and m intruders."""
    n, m = cfg_dims
    count = {"e_act": 2 * m, "pose": 3 * n, "position": 2 * m, "mode": m, "z": 2 * n, "e_hat": 2 * m}
    out = {}
    for topic in PER_STEP:
        fields = []
        for number, (name, kind, repeated) in enumerate(msg.FIELDS[msg.TOPICS[topic].DESCRIPTOR.name], start=1):
            if kind == msg.FieldType.TYPE_STRING:
                fields.append(pw.Field(number, name, "string"))
            elif kind == msg.FieldType.TYPE_DOUBLE:
                fields.append(pw.Field(number, name, "doubles", count[name]))
            elif repeated:
                fields.append(pw.Field(number, name, "bytes", count[name]))
            else:
                fields.append(pw.Field(number, name, "varint"))
        out[topic] = fields
    return out


def read_mission(path: str | Path, cfg: Config | None = None, data: bytes | None = None) -> MissionFile:
    """Read a mission written by :func:`write_mission` (from ``data``, the file's bytes,
    when given: ``path`` then only names it).  With ``cfg``, the file must have been
    written under the same params.  Raises :class:`EpisodeFileError` naming the file
    and the problem (truncated or corrupted file, missing channel, other params,
    inconsistent steps).

    Every CRC is checked (:func:`check_integrity`; each chunk's in
    :func:`lfo.io.mcapfile.read_messages`); only lfo's channels are decoded, each in bulk
    (:func:`lfo.io.protowire.parse_rows`), a message laid out otherwise by protobuf."""
    path = Path(path)
    if data is None:
        if not path.is_file():
            raise _fail(path, "not a file" if path.exists() else "missing")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise _fail(path, f"cannot read ({exc.strerror})") from exc
    data_end = check_integrity(path, data)
    try:
        content = read_messages(data, data_end)
        by_topic: dict[str, list[int]] = {}
        for cid, c in content.channels.items():
            by_topic.setdefault(c.topic, []).append(cid)
        for topic in REQUIRED:
            if topic not in by_topic:
                raise _fail(path, f"missing channel {topic}")
            expected = msg.TOPICS[topic].DESCRIPTOR.full_name
            for cid in by_topic[topic]:
                c = content.channels[cid]
                if (c.message_encoding, c.schema_encoding, c.schema_name) != ("protobuf", "protobuf", expected):
                    raise _fail(path, f"channel {topic}: {c.message_encoding or 'no'} messages of schema "
                                      f"{c.schema_name or 'none'!r}, expected protobuf {expected}")
        meta = {}
        for name, values in content.metadata:
            if name == METADATA:
                meta = dict(values)
        if not meta:
            raise _fail(path, f"missing the '{METADATA}' metadata record")
        if meta.get("schema_version") != msg.SCHEMA_VERSION:
            raise _fail(path, f"schema version {meta.get('schema_version')!r}, expected {msg.SCHEMA_VERSION!r}")
        params = json.loads(meta["params"])
        if cfg is not None and params != cfg.sections(SIMULATION):
            key = _first_difference(params, cfg.sections(SIMULATION))
            raise _fail(path, f"written under other params (first difference: {key}); re-run simulate")
        n = int(meta["n_steps"])
        n_rob, n_int = params["team"]["n_robots"], params["intruders"]["n_intruders"]
        _check_claims(path, n, n_rob, n_int, content, by_topic)
        arrays = _Arrays(n, n_rob, n_int)
        fields = _fields((n_rob, n_int))
        for topic in REQUIRED:
            for cid in by_topic[topic]:
                starts, ends = content.payloads[cid]
                if topic in fields:
                    arrays.add_bulk(topic, content.buffer, starts, ends, fields[topic], path)
                else:
                    arrays.add_each(topic, content.buffer, starts, ends, path)
    except EpisodeFileError:
        raise
    except (McapFormatError, McapError, struct.error, ValueError, EOFError, KeyError, OverflowError,
            TypeError, zstandard.ZstdError, DecodeError) as exc:
        raise _fail(path, f"truncated or corrupted MCAP ({type(exc).__name__}: {exc})") from exc
    seed = _seed(path, meta)
    return MissionFile(arrays.record(path, int(meta["mission"]), seed, params["robot"]["dt"]),
                       meta["policy"], meta)


def _check_claims(path: Path, n: int, n_rob: int, n_int: int, content, by_topic: dict[str, list[int]]) -> None:
    """The step count and team size the metadata claims, against the messages the file
    holds, before arrays of that size are made: one ``/lfo/team`` message a step, and
    room in the records for every step's poses and intruder positions."""
    team = sum(len(content.payloads[cid][0]) for cid in by_topic["/lfo/team"])
    if n != team:
        raise _fail(path, f"metadata n_steps = {n}, but channel /lfo/team has {team} messages (one a step)")
    if not (type(n_rob) is int and type(n_int) is int and n_rob > 0 and n_int >= 0):
        raise _fail(path, f"metadata params team.n_robots = {n_rob!r}, intruders.n_intruders = {n_int!r}: "
                          f"not a team size")
    need = n * 8 * (3 * n_rob + 2 * n_int)
    if need > len(content.buffer):
        raise _fail(path, f"metadata claims {n} steps of {n_rob} robots and {n_int} intruders "
                          f"({size_text(need)} of poses and positions), but the file's records hold "
                          f"{size_text(len(content.buffer))}")


def _seed(path: Path, meta: dict[str, str]) -> tuple[int, int, int]:
    try:
        seed = json.loads(meta.get("seed", ""))
        mission = int(meta["mission"])
    except (ValueError, KeyError) as exc:
        raise _fail(path, f"metadata seed = {meta.get('seed')!r}, mission = {meta.get('mission')!r}: "
                          f"not a seed and a mission number") from exc
    if not (isinstance(seed, list) and len(seed) == 3 and all(type(v) is int for v in seed)):
        raise _fail(path, f"metadata seed = {meta['seed']!r}: expected [entropy, purpose, mission]")
    if seed[2] != mission:
        raise _fail(path, f"metadata mission = {mission} but seed = {seed}: the file is inconsistent")
    return tuple(seed)


def check_identity(path: str | Path, mf: MissionFile, cfg: Config, mission: int,
                   purpose: int = DEMONSTRATION, policy: str = "expert") -> None:
    """Refuse a file recorded for another place: another policy (an evaluation
    recording), another purpose's seeds, another mission than its name says, another
    root seed.  ``mf.record.seed`` is ``(entropy, purpose, mission)``."""
    entropy, got_purpose, got_mission = mf.record.seed
    if mf.policy != policy:
        raise _fail(Path(path), f"policy = {mf.policy!r}, expected {policy!r} "
                                f"(an evaluation recording is no {PURPOSES[purpose]})")
    if got_purpose != purpose:
        raise _fail(Path(path), f"seed purpose = {got_purpose} ({PURPOSES.get(got_purpose, 'unknown')}), "
                                f"expected {purpose} ({PURPOSES[purpose]})")
    if got_mission != mission:
        raise _fail(Path(path), f"mission = {got_mission}, but the file name says mission {mission}")
    if entropy != cfg.seed:
        raise _fail(Path(path), f"seed entropy = {entropy}, but params seed = {cfg.seed}")


class _Arrays:
    def __init__(self, n: int, n_rob: int, n_int: int):
        self.n = n
        self.seen = {t: np.zeros(n, bool) for t in PER_STEP}
        self.controller = np.zeros(n, np.int8)
        self.expert = np.zeros(n, np.int8)
        self.pose = np.zeros((n, n_rob, 3))
        self.intervened = np.zeros(n, bool)
        self.infeasible = np.zeros(n, bool)
        self.e = np.zeros((n, n_int, 2))
        self.mode = np.zeros((n, n_int), np.int8)
        self.z = np.zeros((n, n_rob, 2))
        self.e_hat = np.zeros((n, n_int, 2))
        self.e_act = np.zeros((n, n_int, 2))
        self.episodes: list[tuple[int, int]] = []
        self.attacks: dict[int, dict[str, int]] = {}

    def add_each(self, topic: str, buffer: np.ndarray, starts: np.ndarray, ends: np.ndarray, path: Path) -> None:
        """Messages of ``topic`` parsed one by one by protobuf."""
        kind = msg.TOPICS[topic]
        for s, e in zip(starts.tolist(), ends.tolist()):
            self.add(topic, kind.FromString(buffer[s:e].tobytes()), path)

    def add_bulk(self, topic: str, buffer: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                 fields: list[pw.Field], path: Path) -> None:
        """Messages of a per-step ``topic``, parsed all at once; those laid out otherwise
        than protobuf lays them out (or with values out of the bulk path's range) one by one."""
        v, ok = pw.parse_rows(buffer, starts, ends, fields)
        small = {"/lfo/controller": ("index", "expert_choice"), "/lfo/team": ("barrier_intervened", "qp_infeasible")}
        limit = {"index": 127, "expert_choice": 127, "barrier_intervened": 1, "qp_infeasible": 1}
        for name in small.get(topic, ()):
            ok &= v[name] <= np.uint64(limit[name])
        ok &= v["step"] < np.uint64(1 << 32)
        self.add_each(topic, buffer, starts[~ok], ends[~ok], path)
        k = v["step"][ok].astype(np.int64)
        seen = self.seen[topic]
        late = k >= self.n
        if late.any():
            raise _fail(path, f"channel {topic}: unexpected step {int(k[late][0])} (file has {self.n} steps)")
        counts = np.bincount(k, minlength=self.n)
        twice = (counts > 1) | ((counts > 0) & seen)
        if twice.any():
            raise _fail(path, f"channel {topic}: unexpected step {int(np.flatnonzero(twice)[0])} "
                              f"(file has {self.n} steps)")
        seen[k] = True
        rows = {name: x[ok] for name, x in v.items()}
        if topic == "/lfo/controller":
            self.controller[k], self.expert[k] = rows["index"], rows["expert_choice"]
            self.e_act[k] = rows["e_act"].reshape((-1,) + self.e_act.shape[1:])
        elif topic == "/lfo/team":
            self.pose[k] = rows["pose"].reshape((-1,) + self.pose.shape[1:])
            self.intervened[k], self.infeasible[k] = rows["barrier_intervened"] != 0, rows["qp_infeasible"] != 0
        elif topic == "/lfo/intruders":
            self.e[k] = rows["position"].reshape((-1,) + self.e.shape[1:])
            self.mode[k] = rows["mode"]
        elif topic == "/lfo/observation":
            self.z[k] = rows["z"].reshape((-1,) + self.z.shape[1:])
            self.e_hat[k] = rows["e_hat"].reshape((-1,) + self.e_hat.shape[1:])

    def add(self, topic: str, m, path: Path) -> None:
        k = m.step
        if topic in self.seen:
            if k >= self.n or self.seen[topic][k]:
                raise _fail(path, f"channel {topic}: unexpected step {k} (file has {self.n} steps)")
            self.seen[topic][k] = True
        if topic == "/lfo/controller":
            self.controller[k], self.expert[k] = m.index, m.expert_choice
            self.e_act[k] = np.asarray(m.e_act).reshape(self.e_act.shape[1:])
        elif topic == "/lfo/team":
            self.pose[k] = np.asarray(m.pose).reshape(self.pose.shape[1:])
            self.intervened[k], self.infeasible[k] = m.barrier_intervened, m.qp_infeasible
        elif topic == "/lfo/intruders":
            self.e[k] = np.asarray(m.position).reshape(self.e.shape[1:])
            self.mode[k] = np.asarray(m.mode)
        elif topic == "/lfo/observation":
            self.z[k] = np.asarray(m.z).reshape(self.z.shape[1:])
            self.e_hat[k] = np.asarray(m.e_hat).reshape(self.e_hat.shape[1:])
        elif topic == "/lfo/episode":
            self.episodes.append((k, m.episode))
        elif topic == "/lfo/attack":
            a = self.attacks.setdefault(m.attack, {"intruder": m.intruder, "episode": m.episode})
            if m.kind == "initiated":
                a["start"] = k
            else:
                a["end"], a["outcome"] = k, OUTCOMES.index(m.kind)

    def record(self, path: Path, mission: int, seed: tuple, dt: float) -> MissionRecord:
        for topic, seen in self.seen.items():
            if not seen.all():
                raise _fail(path, f"channel {topic}: {int((~seen).sum())} of {self.n} steps missing")
        episode = np.zeros(self.n, np.int32)
        for k, e in sorted(self.episodes):
            episode[k:] = e
        idx = sorted(self.attacks)
        if idx != list(range(len(idx))) or any("start" not in self.attacks[a] or "outcome" not in self.attacks[a]
                                                for a in idx):
            raise _fail(path, "channel /lfo/attack: incomplete attack log")
        att = [self.attacks[a] for a in idx]
        return MissionRecord(
            mission=mission, seed=seed, t=np.arange(self.n) * dt, episode=episode, pose=self.pose,
            controller=self.controller, expert_choice=self.expert, intruder_pos=self.e,
            intruder_mode=self.mode, z=self.z, e_hat=self.e_hat, e_act=self.e_act, barrier_intervened=self.intervened,
            qp_infeasible=self.infeasible,
            attack_start=np.array([a["start"] for a in att], np.int64),
            attack_intruder=np.array([a["intruder"] for a in att], np.int64),
            attack_end=np.array([-1 if a["outcome"] == CENSORED else a["end"] for a in att], np.int64),
            attack_outcome=np.array([a["outcome"] for a in att], np.int8),
            attack_episode=np.array([a["episode"] for a in att], np.int64))
