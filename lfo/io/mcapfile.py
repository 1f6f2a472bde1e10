"""MCAP files (https://mcap.dev/spec) written and read a whole recording at a time, for
the episode files (:mod:`lfo.io.episodes`).

:class:`McapBuilder` takes the messages already framed (:func:`message_header`) and
writes a chunked, indexed file with every CRC the format has: each chunk's
(uncompressed) CRC, the data section's and the summary's.  The records other than
messages, chunks and message indexes are mcap's own (:mod:`mcap.records`), so their
layout is the library's.  The bytes depend on nothing but the input: no clock, no
thread.

:func:`read_messages` walks a file's data section (whose CRC the caller has checked)
and every chunk in it (each CRC checked), and returns the channels, the metadata and,
per channel, where each message's payload is in one buffer of the decompressed chunks:
the payloads are then read in bulk (:mod:`lfo.io.protowire`), never one object each.

Nothing a file claims is allocated before it is checked against what the file holds
(docs/data.md, Hostile files): a record's length against the bytes left in its section,
a chunk's uncompressed size against :data:`MAX_CHUNK`, and its zstd frame's own content
size against the chunk's; a chunk is decompressed in one call only when the frame says
the size the chunk does and that is at most :data:`ONE_CALL_RATIO` times its compressed
bytes (every chunk lfo writes), else in pieces, never past the size the chunk claims.
"""
from __future__ import annotations

import struct
import zlib
from typing import NamedTuple

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema,
                          Statistics, SummaryOffset)

from ..errors import size_text

MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 4 << 20  #: bytes of records (uncompressed) per chunk, about
ZSTD_LEVEL = 1  #: 1: 2.7 us/step and 12 MB for mission 0, level 3 4.7 us/step and 12 MB (issue 25)
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
_RECORD = struct.Struct("<BQ")
_CHANNEL_ID = struct.Struct("<H")
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed CRC
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
#: largest chunk a reader decompresses (a corrupted or hostile size must not exhaust the
#: memory): 16 times the writer's (a chunk it writes is CHUNK_SIZE plus at most one record)
MAX_CHUNK = 64 << 20
#: a chunk claiming at most this many times its compressed bytes is decompressed in one
#: call (which allocates the claimed size at once); lfo's own chunks are about 2.7 times
ONE_CALL_RATIO = 32
_PIECE = 1 << 20  #: bytes decompressed at a time otherwise


class McapFormatError(ValueError):
    """The data section is not as an MCAP writer leaves it; the message says where."""


def message_header(channel: int, payload_length: int, log_time: int) -> bytes:
    """The fields of a message record before its payload (publish time = log time, sequence 0)."""
    return _MESSAGE.pack(Opcode.MESSAGE, 22 + payload_length, channel, 0, log_time, log_time)


def message_headers(channel: int, payload_lengths: np.ndarray, log_times: np.ndarray) -> np.ndarray:
    """:func:`message_header` for many messages of one channel: [message, 31] uint8."""
    dt = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                   ("log", "<u8"), ("publish", "<u8")])
    h = np.zeros(len(payload_lengths), dt)
    h["op"], h["length"], h["channel"] = Opcode.MESSAGE, 22 + np.asarray(payload_lengths, np.uint64), channel
    h["log"] = h["publish"] = log_times
    return h.view(np.uint8).reshape(len(h), dt.itemsize)


def _record(record) -> bytes:
    b = RecordBuilder()
    record.write(b)
    return b.end()


class McapBuilder:
    """One MCAP file: metadata, schemas and channels first, then the messages."""

    def __init__(self, library: str, chunk_size: int = CHUNK_SIZE, level: int = ZSTD_LEVEL):
        self._chunk_size, self._level = chunk_size, level
        self._parts = [MAGIC, _record(Header(profile="", library=library))]
        self._size = sum(map(len, self._parts))
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata: list[MetadataIndex] = []

    def _append(self, data: bytes) -> int:
        at = self._size
        self._parts.append(data)
        self._size += len(data)
        return at

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        record = _record(Metadata(name=name, metadata=data))
        self._metadata.append(MetadataIndex(offset=self._append(record), length=len(record), name=name))

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._append(_record(schema))
        return schema.id

    def add_channel(self, topic: str, schema_id: int, message_encoding: str) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata={})
        self._channels.append(channel)
        self._append(_record(channel))
        return channel.id

    def finish(self, records: list[bytes], channels: np.ndarray, log_times: np.ndarray) -> bytes:
        """The file, with ``records`` (each a whole message record, in the order given) on
        ``channels`` [record] at ``log_times`` [record] (those in the records' headers)."""
        channels = np.asarray(channels, np.uint16)
        log_times = np.asarray(log_times, np.uint64)
        lengths = np.fromiter(map(len, records), np.int64, len(records))
        ends = np.cumsum(lengths)
        compressor = zstandard.ZstdCompressor(level=self._level)
        chunk_indexes, i = [], 0
        while i < len(records):
            base = int(ends[i - 1]) if i else 0
            j = min(int(np.searchsorted(ends, base + self._chunk_size, side="left")) + 1, len(records))
            chunk_indexes.append(self._chunk(records[i:j], channels[i:j], log_times[i:j],
                                             ends[i:j] - lengths[i:j] - base, compressor))
            i = j
        data_crc = zlib.crc32(b"".join(self._parts))
        self._append(_record(DataEnd(data_section_crc=data_crc)))
        counts = {c.id: int(n) for c, n in ((c, np.count_nonzero(channels == c.id)) for c in self._channels) if n}
        groups = [(Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                  (Opcode.STATISTICS, [Statistics(
                      message_count=len(records), schema_count=len(self._schemas),
                      channel_count=len(self._channels), attachment_count=0, metadata_count=len(self._metadata),
                      chunk_count=len(chunk_indexes),
                      message_start_time=int(log_times.min()) if len(records) else 0,
                      message_end_time=int(log_times.max()) if len(records) else 0,
                      channel_message_counts=counts)]),
                  (Opcode.CHUNK_INDEX, chunk_indexes), (Opcode.METADATA_INDEX, self._metadata)]
        summary_start = self._size
        summary, offsets = [], []
        for opcode, group in groups:
            data = b"".join(_record(r) for r in group)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(b"".join(summary)),
                                         group_length=len(data)))
            summary.append(data)
        summary_offset_start = summary_start + sum(map(len, summary))
        summary.extend(_record(o) for o in offsets)
        body = b"".join(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start),
                         zlib.crc32(body))
        self._append(body)
        self._append(_record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                    summary_crc=crc)))
        self._append(MAGIC)
        return b"".join(self._parts)

    def _chunk(self, records, channels, log_times, offsets, compressor) -> ChunkIndex:
        data = b"".join(records)
        packed = compressor.compress(data)
        compression = b"zstd"
        head = _CHUNK_HEAD.pack(int(log_times.min()), int(log_times.max()), len(data), zlib.crc32(data))
        content = head + _U32.pack(len(compression)) + compression + _U64.pack(len(packed))
        start = self._append(_RECORD.pack(Opcode.CHUNK, len(content) + len(packed)) + content + packed)
        chunk_length = self._size - start
        index_offsets, index_start = {}, self._size
        for c in self._channels:  # one message index per channel with messages here, in channel order
            mine = channels == c.id
            if not mine.any():
                continue
            entries = np.stack([log_times[mine], offsets[mine].astype(np.uint64)], axis=1).astype("<u8").tobytes()
            index_offsets[c.id] = self._append(_RECORD.pack(Opcode.MESSAGE_INDEX, 6 + len(entries))
                                               + _CHANNEL_ID.pack(c.id) + _U32.pack(len(entries)) + entries)
        return ChunkIndex(message_start_time=int(log_times.min()), message_end_time=int(log_times.max()),
                          chunk_start_offset=start, chunk_length=chunk_length, message_index_offsets=index_offsets,
                          message_index_length=self._size - index_start, compression="zstd",
                          compressed_size=len(packed), uncompressed_size=len(data))


class ChannelInfo(NamedTuple):
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str


class McapMessages(NamedTuple):
    channels: dict[int, ChannelInfo]
    metadata: list[tuple[str, dict[str, str]]]
    buffer: np.ndarray  #: uint8: the records of every chunk, decompressed, one after the other
    payloads: dict[int, tuple[np.ndarray, np.ndarray]]  #: channel -> (starts, ends) of its payloads in buffer


def _read(record_class, data: bytes, start: int, end: int):
    return record_class.read(ReadDataStream(_Slice(data, start, end)))


class _Slice:
    """The minimal file object ReadDataStream reads from, over data[start:end]."""

    def __init__(self, data: bytes, start: int, end: int):
        self.view, self.pos, self.end = memoryview(data), start, end

    def read(self, n: int) -> bytes:
        if self.pos + n > self.end:
            raise McapFormatError(f"record at byte {self.pos} is shorter than its fields")
        out = bytes(self.view[self.pos:self.pos + n])
        self.pos += n
        return out


def _inflate(decompressor: zstandard.ZstdDecompressor, packed, size: int, where: str) -> bytes:
    """The zstd frame ``packed`` decompressed, refused (:class:`McapFormatError`, naming
    ``where``) if it does not hold exactly ``size`` bytes; at most ``size`` bytes (plus a
    piece) are ever allocated, and ``size`` at once only if it is at most
    :data:`ONE_CALL_RATIO` times the compressed bytes."""
    try:
        claimed = zstandard.get_frame_parameters(packed).content_size
        if claimed != zstandard.CONTENTSIZE_UNKNOWN and claimed != size:
            raise McapFormatError(f"{where}: its zstd frame claims {size_text(claimed)} uncompressed, the chunk "
                                  f"{size_text(size)} (file is corrupted or hostile)")
        if claimed == size and size <= ONE_CALL_RATIO * len(packed):
            return decompressor.decompress(packed)  # libzstd refuses a frame of another length
        reader = decompressor.stream_reader(packed, read_across_frames=False)
        parts, got = [], 0
        while got <= size:
            piece = reader.read(min(_PIECE, size + 1 - got))
            if not piece:
                break
            parts.append(piece)
            got += len(piece)
    except zstandard.ZstdError as exc:
        raise McapFormatError(f"{where}: cannot decompress its zstd frame ({exc})") from exc
    if got > size:
        raise McapFormatError(f"{where}: its zstd frame decompresses past the {size_text(size)} the chunk claims")
    return b"".join(parts)


def read_messages(data: bytes, data_end: int) -> McapMessages:
    """Every record of ``data[8:data_end]`` (the data section: its CRC is the caller's
    to check), chunks decompressed (each CRC checked).  Raises :class:`McapFormatError`."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[tuple[str, dict[str, str]]] = []
    blocks: list[bytes] = []
    found: list[tuple[list, list, list]] = []  # per block: channel ids, payload starts, record ends
    decompressor = zstandard.ZstdDecompressor()

    def define(kind: dict, record, what: str) -> None:
        if record.id in kind and kind[record.id] != record:
            raise McapFormatError(f"{what} id {record.id} defined twice, differently")
        kind[record.id] = record

    def walk(block: bytes, start: int, end: int, top: bool) -> None:
        chans, starts, ends = [], [], []
        pos = start
        while pos < end:
            if pos + 9 > end:
                raise McapFormatError(f"a record header at byte {pos} runs past {'the data section' if top else 'its chunk'}")
            op, length = _RECORD.unpack_from(block, pos)
            body, nxt = pos + 9, pos + 9 + length
            if nxt > end:
                where = "the data section" if top else f"its chunk ({size_text(end)} uncompressed)"
                raise McapFormatError(f"record 0x{op:02x} at byte {pos}{'' if top else ' of a chunk'} claims "
                                      f"{size_text(length)}, {size_text(nxt - end)} past the end of {where} "
                                      f"(file is {size_text(len(data))})")
            if op == Opcode.MESSAGE:
                if length < 22:
                    raise McapFormatError(f"message record at byte {pos} has {length} bytes, fewer than its fields")
                chans.append(_CHANNEL_ID.unpack_from(block, body)[0])
                starts.append(body + 22)
                ends.append(nxt)
            elif op == Opcode.SCHEMA:
                define(schemas, _read(Schema, block, body, nxt), "schema")
            elif op == Opcode.CHANNEL:
                define(channels, _read(Channel, block, body, nxt), "channel")
            elif top and op == Opcode.CHUNK:
                chunk(block, body, nxt)
            elif top and op == Opcode.METADATA:
                m = _read(Metadata, block, body, nxt)
                metadata.append((m.name, m.metadata))
            elif top and op == Opcode.HEADER and pos != 8:
                raise McapFormatError(f"a second header record at byte {pos}")
            elif not top and op not in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
                raise McapFormatError(f"record 0x{op:02x} inside a chunk")
            pos = nxt
        if chans:
            blocks.append(block)
            found.append((chans, starts, ends))

    def chunk(block: bytes, body: int, end: int) -> None:
        if body + _CHUNK_HEAD.size + 4 > end:
            raise McapFormatError(f"chunk at byte {body - 9} is shorter than its fields")
        _, _, size, crc = _CHUNK_HEAD.unpack_from(block, body)
        at = body + _CHUNK_HEAD.size
        (n,) = _U32.unpack_from(block, at)
        if at + 4 + n + 8 > end:
            raise McapFormatError(f"chunk at byte {body - 9} is shorter than its fields")
        compression = bytes(block[at + 4:at + 4 + n])
        (packed_size,) = _U64.unpack_from(block, at + 4 + n)
        first = at + 4 + n + 8
        if first + packed_size != end:
            raise McapFormatError(f"chunk at byte {body - 9}: its records ({packed_size} bytes) do not end the record")
        if size > MAX_CHUNK:
            raise McapFormatError(f"chunk at byte {body - 9} claims {size_text(size)} uncompressed, over the "
                                  f"{size_text(MAX_CHUNK)} a chunk may hold (file is {size_text(len(data))})")
        packed = block[first:end]
        if compression == b"zstd":
            records = _inflate(decompressor, packed, size, f"chunk at byte {body - 9}")
        elif compression == b"":
            records = bytes(packed)
        else:
            raise McapFormatError(f"chunk at byte {body - 9}: compression {compression!r}, not zstd or none")
        if len(records) != size:
            raise McapFormatError(f"chunk at byte {body - 9}: {len(records)} bytes uncompressed, it says {size}")
        got = zlib.crc32(records)
        if got != crc:
            raise McapFormatError(f"chunk at byte {body - 9}: CRC 0x{crc:08x}, computed 0x{got:08x}")
        walk(records, 0, len(records), False)

    walk(data, 8, data_end, True)
    offsets = np.cumsum([0] + [len(b) for b in blocks])
    buffer = np.frombuffer(b"".join(blocks), np.uint8)
    ids = np.concatenate([np.asarray(c, np.int64) for c, _, _ in found]) if found else np.zeros(0, np.int64)
    starts = np.concatenate([np.asarray(s, np.int64) + o for (_, s, _), o in zip(found, offsets)]) \
        if found else np.zeros(0, np.int64)
    ends = np.concatenate([np.asarray(e, np.int64) + o for (_, _, e), o in zip(found, offsets)]) \
        if found else np.zeros(0, np.int64)
    unknown = set(np.unique(ids).tolist()) - set(channels)
    if unknown:
        raise McapFormatError(f"messages on channel {min(unknown)}, which no channel record defines")
    info = {}
    for cid, c in channels.items():
        s = schemas.get(c.schema_id)
        if c.schema_id and s is None:
            raise McapFormatError(f"channel {c.topic} refers to schema {c.schema_id}, which no schema record defines")
        info[cid] = ChannelInfo(c.topic, c.message_encoding, s.name if s else "", s.encoding if s else "")
    payloads = {}
    for cid in channels:
        mine = ids == cid
        payloads[cid] = (starts[mine], ends[mine])
    return McapMessages(info, metadata, buffer, payloads)
