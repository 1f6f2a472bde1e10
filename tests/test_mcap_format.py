"""The episode files' writer and reader (lfo/io/episodes.py, mcapfile.py, protowire.py)
against 983cde5's, which built protobuf objects and used mcap's Writer and reader
(tests/mcap_reference.py): the same messages, the same decoded record; every CRC
written and checked; the same bytes for the same record; the documented channels."""
import io
import re
import struct
import zlib

import numpy as np
import pytest
import zstandard
from google.protobuf import message_factory
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.descriptor_pool import DescriptorPool
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from lfo import config
from lfo.io import messages as msg
from lfo.io import protowire as pw
from lfo.io.episodes import CHANNELS, EpisodeFileError, encode_mission, read_mission
from lfo.world.expert import Expert
from lfo.world.mission import EVALUATION, run_mission

from . import mcap_reference as ref
from .test_mcap_integrity import _records


@pytest.fixture(scope="module")
def mission(tiny_cfg):
    cfg = config.replace(tiny_cfg, **{"noise.dropout_rate": 0.2})
    rec = run_mission(cfg, 0, Expert(cfg))
    assert np.isnan(rec.z).any() and len(rec.attack_start)
    return cfg, rec


def _records_equal(a, b):
    for name, x, y in zip(a._fields, a, b):
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, name
            assert x.tobytes() == y.tobytes(), name  # bit for bit (NaN included)
        else:
            assert x == y, name


_CLASSES = {}  # schema name -> message class, from the first file that carries it


def _messages(data: bytes):
    """(topic, log time, publish time, message) of every message, in file order, each
    decoded by protobuf with the schema a file carries (mcap's own reader)."""
    out = []
    for schema, channel, m in make_reader(io.BytesIO(data)).iter_messages(log_time_order=False):
        if schema.name not in _CLASSES:
            pool = DescriptorPool()
            for fd in FileDescriptorSet.FromString(schema.data).file:
                pool.Add(fd)
            _CLASSES[schema.name] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        out.append((channel.topic, m.log_time, m.publish_time, _CLASSES[schema.name].FromString(m.data)))
    return out


@pytest.mark.parametrize("label", [None, "evaluation"])
def test_the_same_messages_and_record_as_the_reference(mission, label):
    cfg, rec = mission
    lib = ("a", "b", "c", "d", "e")
    text = (lambda k: f"F: {lib[rec.expert_choice[k]]} x") if label else None
    new = encode_mission(rec, cfg, "expert", 2, text)
    old = ref.encode_mission(rec, cfg, "expert", 2, text)
    got, want = _messages(new), _messages(old)
    assert [m[:3] for m in got] == [m[:3] for m in want]  # topics and times, in the same order
    for g, w in zip(got, want):
        assert g[3] == w[3], g[0]  # field by field (a 0.0 written out reads as the 0.0 left out)
    _records_equal(read_mission("new.mcap", cfg, new).record, rec)
    _records_equal(read_mission("new.mcap", cfg, new).record, ref.read_mission("old.mcap", cfg, old).record)
    _records_equal(read_mission("old.mcap", cfg, old).record, rec)  # the new reader reads the old files


def test_same_record_same_bytes(mission):
    cfg, rec = mission
    a = encode_mission(rec, cfg, "expert", 3)
    assert encode_mission(rec, cfg, "expert", 3) == a
    other = run_mission(cfg, 1, Expert(cfg), EVALUATION)
    assert encode_mission(other, cfg, "expert", 3) != a


def test_topics_and_schemas(mission):
    cfg, rec = mission
    data = encode_mission(rec, cfg)
    summary = make_reader(io.BytesIO(data)).get_summary()
    channels = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert {t: s.name for t, s in channels.items()} == {
        "/arena": "foxglove.SceneUpdate", "/scene": "foxglove.SceneUpdate", "/defenders": "foxglove.PosesInFrame",
        "/lfo/controller": "lfo.v1.Controller", "/lfo/team": "lfo.v1.Team", "/lfo/intruders": "lfo.v1.Intruders",
        "/lfo/observation": "lfo.v1.Observation", "/lfo/attack": "lfo.v1.AttackEvent", "/lfo/episode": "lfo.v1.Episode"}
    assert [t for t, _ in CHANNELS] == list(channels)
    assert all(c.message_encoding == "protobuf" and channels[c.topic].encoding == "protobuf"
               for c in summary.channels.values())
    for topic, kind in CHANNELS:  # the official descriptors, as mcap_protobuf registers them
        fds = FileDescriptorSet.FromString(channels[topic].data)
        assert kind.DESCRIPTOR.file.name in [f.name for f in fds.file]
    assert summary.statistics.message_count == sum(summary.statistics.channel_message_counts.values())
    assert summary.statistics.channel_message_counts[next(c.id for c in summary.channels.values()
                                                          if c.topic == "/lfo/team")] == len(rec.t)


def test_every_crc_is_written_and_mcaps_stream_reader_agrees(mission):
    cfg, rec = mission
    data = encode_mission(rec, cfg)
    records = list(StreamReader(io.BytesIO(data), validate_crcs=True, emit_chunks=True).records)
    chunks = [r for r in records if type(r).__name__ == "Chunk"]
    assert chunks and all(c.uncompressed_crc != 0 and c.compression == "zstd" for c in chunks)
    assert next(r for r in records if type(r).__name__ == "DataEnd").data_section_crc != 0
    assert next(r for r in records if type(r).__name__ == "Footer").summary_crc != 0


def test_a_chunk_crc_that_disagrees_is_refused(mission, tmp_path):
    """The chunk's own CRC is checked, even when the data-section CRC (recomputed here)
    agrees: a byte flipped inside a chunk by a writer that then 'fixed' the file."""
    cfg, rec = mission
    data = bytearray(encode_mission(rec, cfg))
    pos = next(p for p, op, _ in _records(data) if op == 0x06)
    data[pos + 9 + 24] ^= 0x01  # the chunk's uncompressed_crc field
    end = next(p for p, op, _ in _records(data) if op == 0x0F)
    struct.pack_into("<I", data, end + 9, zlib.crc32(bytes(data[:end])))
    bad = tmp_path / "bad.mcap"
    with pytest.raises(EpisodeFileError, match=r"bad.mcap: truncated or corrupted MCAP .*CRC") as err:
        read_mission(bad, cfg, bytes(data))
    assert "\n" not in str(err.value)
    flipped = bytearray(encode_mission(rec, cfg))
    flipped[pos + 100] ^= 0x01  # inside the compressed records: the data-section CRC catches it
    with pytest.raises(EpisodeFileError, match=r"bad.mcap: truncated or corrupted MCAP"):
        read_mission(bad, cfg, bytes(flipped))


def test_bulk_parsing_agrees_with_protobuf_and_hands_back_the_odd_rows():
    rng = np.random.default_rng(3)
    rows = []
    for k in range(300):
        m = msg.Team(step=k * 97, pose=rng.normal(size=6).tolist(), barrier_intervened=bool(k % 3 == 0),
                     qp_infeasible=bool(k % 5 == 0))
        rows.append(m.SerializeToString())
    rows[7] = rows[7] + msg.Team(step=1).SerializeToString()  # a repeated field: protobuf's last one wins
    rows[8] = rows[8][:-3]  # cut short
    rows[9] = b"\x12\x30" + b"\x00" * 48 + b"\x08\x05"  # fields out of order
    buf = np.frombuffer(b"".join(rows), np.uint8)
    ends = np.cumsum([len(r) for r in rows])
    fields = [pw.Field(1, "step", "varint"), pw.Field(2, "pose", "doubles", 6),
              pw.Field(3, "barrier_intervened", "varint"), pw.Field(4, "qp_infeasible", "varint")]
    v, ok = pw.parse_rows(buf, ends - [len(r) for r in rows], ends, fields)
    assert not ok[7] and not ok[8] and not ok[9] and ok.sum() == 297
    for k in np.flatnonzero(ok):
        m = msg.Team.FromString(rows[k])
        assert int(v["step"][k]) == m.step and v["pose"][k].tolist() == list(m.pose)
        assert bool(v["barrier_intervened"][k]) == m.barrier_intervened
        assert bool(v["qp_infeasible"][k]) == m.qp_infeasible


def test_varints_and_templates_are_protobufs():
    values = np.array([0, 1, 127, 128, 300, 16383, 16384, 2 ** 21, 2 ** 32 - 1], np.uint64)
    var = pw.varints(values, key=0x08)
    for x, row, n in zip(values.tolist(), var.data, var.length):
        assert row[:n].tobytes() == msg.Episode(step=x).SerializeToString()  # field 1; nothing for 0
    t = pw.Template(msg.Observation(step=3, z=[pw.sentinel(0), 1.0], e_hat=[pw.sentinel(1)]), 2)
    filled = t.fill(np.array([[0.0, -2.5], [np.pi, 1e-300]]))
    assert msg.Observation.FromString(filled[0].tobytes()) == msg.Observation(step=3, z=[0.0, 1.0], e_hat=[-2.5])
    assert msg.Observation.FromString(filled[1].tobytes()) == msg.Observation(step=3, z=[np.pi, 1.0], e_hat=[1e-300])


# ---------------------------------------------------------------- hostile files
def _mcap_file(*records: bytes) -> bytes:
    """An MCAP file of ``records`` (the data section after the header), every CRC right
    (as a hostile writer would make them) and an empty summary."""
    from lfo.io.mcapfile import MAGIC, _record
    from mcap.records import DataEnd, Header
    data = MAGIC + _record(Header(profile="", library="hostile")) + b"".join(records)
    data += _record(DataEnd(data_section_crc=zlib.crc32(data)))
    head = struct.pack("<BQQQ", 0x02, 20, len(data), len(data))  # footer: summary_start = its own offset
    return data + head + struct.pack("<I", zlib.crc32(head)) + MAGIC


def _chunk(records: bytes, packed: bytes, size: int | None = None, crc: int | None = None) -> bytes:
    """A chunk record claiming ``size`` uncompressed bytes (default: len(records)) and holding ``packed``."""
    size = len(records) if size is None else size
    content = struct.pack("<QQQI", 0, 0, size, zlib.crc32(records) if crc is None else crc) \
        + struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", len(packed))
    return struct.pack("<BQ", 0x06, len(content) + len(packed)) + content + packed


def _refused_within(tmp_path, data: bytes, match: str, limit: int = 8 << 20) -> str:
    """read_mission refuses ``data`` in one line naming the file and matching ``match``,
    its Python allocations (tracemalloc: bytes, numpy) peaking under ``limit``."""
    import tracemalloc
    bad = tmp_path / "hostile.mcap"
    tracemalloc.start()
    try:
        with pytest.raises(EpisodeFileError) as err:
            read_mission(bad, None, data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    text = str(err.value)
    assert text.startswith(f"{bad}: ") and "\n" not in text, text
    assert re.search(match, text), text
    assert peak < limit, (peak, text)
    return text


def test_records_and_chunks_claiming_terabytes_are_refused_unallocated(tmp_path):
    message = struct.pack("<BQHIQQ", 0x05, 2 ** 62, 1, 0, 0, 0)  # a message record claiming 2**62 bytes
    _refused_within(tmp_path, _mcap_file(message + b"\0" * 64),
                    r"record 0x05 at byte 32 claims 4\.6 EB, 4\.6 EB past the end of the data section \(file is")
    inner = message + b"\0" * 64  # the same inside a chunk (whose CRC is right)
    _refused_within(tmp_path, _mcap_file(_chunk(inner, zstandard.ZstdCompressor().compress(inner))),
                    r"record 0x05 at byte 0 of a chunk claims 4\.6 EB, .* past the end of its chunk")
    tiny = zstandard.ZstdCompressor().compress(b"x" * 100)
    text = _refused_within(tmp_path, _mcap_file(_chunk(b"x" * 100, tiny, size=2 * 10 ** 12)),
                           r"chunk at byte 32 claims 2\.0 TB uncompressed, over the 67\.1 MB a chunk may hold")
    assert re.search(r"\(file is \d+ bytes\)", text)


def test_a_zstd_frame_that_decompresses_past_its_chunk_is_refused_unallocated(tmp_path):
    bomb = b"\0" * (64 << 20)  # 64 MiB of zeros: a 2 kB zstd frame
    declared = bomb[:4096]
    with_size = zstandard.ZstdCompressor().compress(bomb)  # the frame says 64 MiB; the chunk 4 kB
    _refused_within(tmp_path, _mcap_file(_chunk(declared, with_size)),
                    r"chunk at byte 32: its zstd frame claims 67\.1 MB uncompressed, the chunk 4\.1 kB")
    no_size = zstandard.ZstdCompressor(write_content_size=False).compress(bomb)  # the frame does not say
    _refused_within(tmp_path, _mcap_file(_chunk(declared, no_size)),
                    r"chunk at byte 32: its zstd frame decompresses past the 4\.1 kB the chunk claims")
    # a chunk claiming 60 MB (under the limit) of a frame holding 100 bytes: never 60 MB allocated
    short = zstandard.ZstdCompressor(write_content_size=False).compress(b"x" * 100)
    _refused_within(tmp_path, _mcap_file(_chunk(b"x" * 100, short, size=60 << 20)),
                    r"chunk at byte 32: 100 bytes uncompressed, it says 62914560")


def test_metadata_claiming_more_steps_than_the_file_holds_is_refused_unallocated(mission, tmp_path, monkeypatch):
    """A file lfo's own writer made, but for its metadata's step count (every CRC right)."""
    from lfo.io.mcapfile import McapBuilder
    cfg, rec = mission
    add = McapBuilder.add_metadata
    monkeypatch.setattr(McapBuilder, "add_metadata",
                        lambda self, name, d: add(self, name, {**d, "n_steps": str(10 ** 12)}))
    data = encode_mission(rec, cfg)
    _refused_within(tmp_path, data, rf"metadata n_steps = {10 ** 12}, but channel /lfo/team has {len(rec.t)} "
                                    r"messages \(one a step\)")


def test_a_step_is_taken_once_across_all_channels_of_its_topic(mission):
    """A hostile file may carry a topic on two channels; a step's message repeated on the
    second (in a later chunk, every CRC right) must be refused, not silently win.  The
    reader's accumulator is given the real messages of mission 0 twice."""
    from lfo.io.episodes import _Arrays, _fields, check_integrity
    from lfo.io.mcapfile import read_messages
    cfg, rec = mission
    data = encode_mission(rec, cfg)
    content = read_messages(data, check_integrity(None, data))
    fields = _fields((cfg.team.n_robots, cfg.intruders.n_intruders))
    for topic in fields:
        (cid,) = [c for c, ch in content.channels.items() if ch.topic == topic]
        starts, ends = content.payloads[cid]
        arrays = _Arrays(len(rec.t), cfg.team.n_robots, cfg.intruders.n_intruders)
        arrays.add_bulk(topic, content.buffer, starts[:-1], ends[:-1], fields[topic], None)  # all but the last step
        with pytest.raises(EpisodeFileError, match=rf"channel {topic}: unexpected step 3 "):
            arrays.add_bulk(topic, content.buffer, starts[3:4], ends[3:4], fields[topic], None)
        arrays.add_bulk(topic, content.buffer, starts[-1:], ends[-1:], fields[topic], None)  # the last: new, taken
