"""The episode files' encoder and reader as they were at 983cde5 (lfo/io/episodes.py then,
verbatim but for its imports): protobuf message objects and mcap's Writer and reader,
the independent reference that tests/test_mcap_format.py holds lfo/io/episodes.py to.
Only the wire-level parts are kept here (the scene builder, the encoder and its writer, the
integrity check and the reader); the helpers lfo/io/episodes.py still has unchanged (the
file's metadata and errors, the arena scene, the record's assembly) are imported from it."""
from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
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
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import register_schema

from lfo import __version__
from lfo.config import SIMULATION, Config
from lfo.world.controllers import names
from lfo.world.intruders import OUTCOMES
from lfo.world.mission import MissionRecord
from lfo.io import messages as msg
from lfo.io.episodes import (ORIGIN, EpisodeFileError, MissionFile, _Arrays, _arena_scene, _fail,
                             _first_difference, _ns, _seed, _stamp, params_json)

FRAME = "arena"
METADATA = "lfo"
PER_STEP = ("/lfo/controller", "/lfo/team", "/lfo/intruders", "/lfo/observation")
REQUIRED = PER_STEP + ("/lfo/attack", "/lfo/episode")
_MODE_COLOURS = [Color(r=0.95, g=0.8, b=0.1, a=1), Color(r=0.9, g=0.1, b=0.1, a=1),
                 Color(r=0.5, g=0.5, b=0.5, a=1)]  # loiter, attack, retreat


MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END = struct.Struct("<BQI")  # opcode, length, data_section_crc










def _yaw(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=float(np.sin(theta / 2)), w=float(np.cos(theta / 2)))






def _scene(cfg: Config, rec: MissionRecord, k: int, ns: int, label: str) -> SceneUpdate:
    diam, eps = cfg.robot.diameter, cfg.intruders.capture_radius
    bodies, arrows = [], []
    for x, y, th in rec.pose[k]:
        q = _yaw(th)
        bodies.append(CylinderPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.015), orientation=q),
                                        size=Vector3(x=diam, y=diam, z=0.03), color=Color(r=0.1, g=0.6, b=0.2, a=1)))
        arrows.append(ArrowPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.035), orientation=q),
                                     shaft_length=0.06, shaft_diameter=0.012, head_length=0.03,
                                     head_diameter=0.03, color=Color(r=1, g=1, b=1, a=1)))
    spheres, discs = [], []
    for (x, y), mode in zip(rec.intruder_pos[k], rec.intruder_mode[k]):
        c = _MODE_COLOURS[int(mode)]
        spheres.append(SpherePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.02), orientation=Quaternion(w=1)),
                                       size=Vector3(x=0.05, y=0.05, z=0.05), color=c))
        discs.append(CylinderPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.0), orientation=Quaternion(w=1)),
                                       size=Vector3(x=2 * eps, y=2 * eps, z=0.003),
                                       color=Color(r=c.r, g=c.g, b=c.b, a=0.25)))
    text = TextPrimitive(pose=Pose(position=Vector3(x=cfg.arena.x_min + 0.1, y=cfg.arena.y_max + 0.1),
                                   orientation=Quaternion(w=1)),
                         billboard=True, font_size=0.1, color=Color(r=0, g=0, b=0, a=1), text=label)
    st = _stamp(ns)
    return SceneUpdate(entities=[
        SceneEntity(timestamp=st, frame_id=FRAME, id="defenders", cylinders=bodies, arrows=arrows),
        SceneEntity(timestamp=st, frame_id=FRAME, id="intruders", spheres=spheres, cylinders=discs),
        SceneEntity(timestamp=st, frame_id=FRAME, id="controller", texts=[text])])












def encode_mission(rec: MissionRecord, cfg: Config, policy: str = "expert", scene_every: int = 3,
                   label=None, origin: dict[str, str] | None = None) -> bytes:
    """One mission as the bytes of an MCAP file.  ``label(k)`` may give the scene's text
    at step k (default: the controller in use); ``origin``, a second metadata record
    (:data:`ORIGIN`) saying where the mission was recorded (none for lfo's own runs)."""
    dt = cfg.robot.dt
    n_steps = len(rec.t)
    library = names(cfg)
    fh = io.BytesIO()
    w = _Writer(fh)
    w.add_metadata(METADATA, {
        "params": params_json(cfg), "mission": str(rec.mission), "seed": json.dumps(list(rec.seed)),
        "policy": policy, "n_steps": str(n_steps), "lfo_version": __version__,
        "schema_version": msg.SCHEMA_VERSION, "controllers": json.dumps(list(library))})
    if origin is not None:
        w.add_metadata(ORIGIN, {str(k): str(v) for k, v in origin.items()})
    w.write_message("/arena", _arena_scene(cfg), 0, 0)
    starts = {int(s) for s in np.flatnonzero(np.diff(rec.episode)) + 1}
    attack_at: dict[int, list[int]] = {}
    end_at: dict[int, list[int]] = {}
    for a, (s, e) in enumerate(zip(rec.attack_start, rec.attack_end)):
        attack_at.setdefault(int(s), []).append(a)
        end_at.setdefault(int(e) if e >= 0 else n_steps, []).append(a)
    for k in range(n_steps + 1):
        ns = _ns(k, dt)
        for a in end_at.get(k, ()):
            w.write_message("/lfo/attack", msg.AttackEvent(
                step=k, attack=a, intruder=int(rec.attack_intruder[a]), episode=int(rec.attack_episode[a]),
                kind=OUTCOMES[int(rec.attack_outcome[a])]), ns, ns)
        if k == n_steps:
            break
        if k == 0 or k in starts:
            w.write_message("/lfo/episode", msg.Episode(step=k, episode=int(rec.episode[k])), ns, ns)
        for a in attack_at.get(k, ()):
            w.write_message("/lfo/attack", msg.AttackEvent(
                step=k, attack=a, intruder=int(rec.attack_intruder[a]), episode=int(rec.attack_episode[a]),
                kind="initiated"), ns, ns)
        j = int(rec.controller[k])
        w.write_message("/lfo/controller", msg.Controller(
            step=k, index=j, name=library[j], expert_choice=int(rec.expert_choice[k]), policy=policy,
            e_act=rec.e_act[k].reshape(-1)), ns, ns)
        w.write_message("/lfo/team", msg.Team(
            step=k, pose=rec.pose[k].reshape(-1), barrier_intervened=bool(rec.barrier_intervened[k]),
            qp_infeasible=bool(rec.qp_infeasible[k])), ns, ns)
        w.write_message("/lfo/intruders", msg.Intruders(
            step=k, position=rec.intruder_pos[k].reshape(-1), mode=rec.intruder_mode[k].tolist()), ns, ns)
        w.write_message("/lfo/observation", msg.Observation(
            step=k, z=rec.z[k].reshape(-1), e_hat=rec.e_hat[k].reshape(-1)), ns, ns)
        w.write_message("/defenders", PosesInFrame(
            timestamp=_stamp(ns), frame_id=FRAME,
            poses=[Pose(position=Vector3(x=x, y=y), orientation=_yaw(th)) for x, y, th in rec.pose[k]]), ns, ns)
        if k % scene_every == 0:
            text = label(k) if label is not None else f"{policy}: {library[j]}"
            w.write_message("/scene", _scene(cfg, rec, k, ns, text), ns, ns)
    w.finish()
    return fh.getvalue()


class _Writer:
    """Protobuf messages to MCAP with every CRC the format has: chunks, summary and the
    data section (which mcap_protobuf's Writer leaves out: without it a flipped byte
    in a message index or a metadata record went unseen)."""

    def __init__(self, fh) -> None:
        self._w = McapWriter(fh, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        self._w.start(profile="", library=f"lfo {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, data)

    def write_message(self, topic: str, message, log_time: int, publish_time: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            kind = type(message).DESCRIPTOR.full_name
            if kind not in self._schemas:
                self._schemas[kind] = register_schema(self._w, type(message))
            channel = self._channels[topic] = self._w.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=self._schemas[kind])
        self._w.add_message(channel_id=channel, log_time=log_time, data=message.SerializeToString(),
                            publish_time=publish_time)

    def finish(self) -> None:
        self._w.finish()






def check_integrity(path: Path, data: bytes) -> None:
    """Refuse a file unless every byte is as written: both magics, the footer, the
    summary CRC (summary and footer fields), the data-end record and the data-section
    CRC (header, chunks, message indexes, metadata).  The seeking reader checks only
    chunk CRCs, and only non-zero ones: a file written by :func:`encode_mission` always
    has all three CRCs, so a stored 0 is compared like any other value."""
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


def read_mission(path: str | Path, cfg: Config | None = None, data: bytes | None = None) -> MissionFile:
    """Read a mission written by :func:`write_mission` (from ``data``, the file's bytes,
    when given: ``path`` then only names it).  With ``cfg``, the file must have been
    written under the same params.  Raises :class:`EpisodeFileError` naming the file
    and the problem (truncated or corrupted file, missing channel, other params,
    inconsistent steps)."""
    path = Path(path)
    if data is None:
        if not path.is_file():
            raise _fail(path, "not a file" if path.exists() else "missing")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise _fail(path, f"cannot read ({exc.strerror})") from exc
    check_integrity(path, data)
    try:
        with io.BytesIO(data) as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()], validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                raise _fail(path, "no summary section: the file is truncated or was not finished")
            topics = {c.topic for c in summary.channels.values()}
            for topic in REQUIRED:
                if topic not in topics:
                    raise _fail(path, f"missing channel {topic}")
            meta = {}
            for m in reader.iter_metadata():
                if m.name == METADATA:
                    meta = dict(m.metadata)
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
            arrays = _Arrays(n, n_rob, n_int)
            for _, channel, _, decoded in reader.iter_decoded_messages(topics=list(REQUIRED)):
                arrays.add(channel.topic, decoded, path)
    except EpisodeFileError:
        raise
    except (McapError, struct.error, ValueError, EOFError, KeyError, zstandard.ZstdError, DecodeError) as exc:
        raise _fail(path, f"truncated or corrupted MCAP ({type(exc).__name__}: {exc})") from exc
    seed = _seed(path, meta)
    return MissionFile(arrays.record(path, int(meta["mission"]), seed, params["robot"]["dt"]),
                       meta["policy"], meta)






