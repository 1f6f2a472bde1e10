"""Protobuf's wire format a whole recording at a time (numpy), for the episode files'
messages (:mod:`lfo.io.episodes`): writing without building a message object per
step, reading without parsing one.

Writing: a :class:`Template` is a message serialized once by protobuf itself with
sentinel doubles in the fields that vary; :meth:`Template.fill` writes those fields for
every row at once.  Every field of the template is written on every row, a zero too
(protobuf's own serializer leaves a zero out): a valid encoding of the same message,
which every protobuf parser reads to the same values.

Reading: :func:`parse_rows` walks the payloads of one channel field by field, all rows
at once, for messages whose fields are varints, strings and packed doubles or small
varints of known count, in field order: how protobuf (and lfo's writer) serializes
them.  A row laid out otherwise (fields repeated, out of order, unknown, a packed field
of another length) is reported, not guessed: the caller parses it with protobuf.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

VARINT, FIXED64, DELIMITED = 0, 1, 2


def varint(value: int) -> bytes:
    """``value`` (>= 0) as a protobuf varint."""
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def tag(message_class, field: str) -> int:
    """The one-byte key of a length-delimited ``field`` of ``message_class``."""
    number = message_class.DESCRIPTOR.fields_by_name[field].number
    assert number < 16, field
    return number << 3 | DELIMITED


def delimited(key: int, payload: bytes) -> bytes:
    """A length-delimited field: key, length, payload."""
    return bytes((key,)) + varint(len(payload)) + payload


def sentinel(i: int) -> float:
    """The i-th placeholder double of a template (exact, and unlike any real value)."""
    return struct.unpack("<d", struct.pack("<Q", 0x7E5A_A5C3_0000_005A + (i << 16)))[0]


class Template:
    """``message`` serialized by protobuf, with ``slots`` sentinel doubles (``sentinel(0)``,
    ``sentinel(1)``, ...), each in ``repeats`` fields, to fill row by row."""

    def __init__(self, message, slots: int, repeats: int = 1):
        self.data = message.SerializeToString()
        names, offsets = [], []
        for i in range(slots):
            pattern = struct.pack("<d", sentinel(i))
            found, at = [], self.data.find(pattern)
            while at >= 0:
                found.append(at)
                at = self.data.find(pattern, at + 1)
            if len(found) != repeats:
                raise ValueError(f"template slot {i}: sentinel found {len(found)} times, not {repeats}")
            names += [f"s{i}_{j}" for j in range(repeats)]
            offsets += found
        self.slots, self.repeats = slots, repeats
        self.dtype = np.dtype({"names": names, "formats": ["<f8"] * len(names), "offsets": offsets,
                               "itemsize": len(self.data)})

    def fill(self, values: np.ndarray) -> np.ndarray:
        """values [row, slot] -> the serialized rows, [row, len(template)] uint8."""
        values = np.asarray(values, np.float64)
        assert values.shape[1:] == (self.slots,), values.shape
        out = np.frombuffer(self.data * len(values), np.uint8).copy()  # bytes first: the gaps between slots
        rows = out.view(self.dtype)
        for i in range(self.slots):
            for j in range(self.repeats):
                rows[f"s{i}_{j}"] = values[:, i]
        return out.reshape(len(values), len(self.data))


def split_rows(rows: np.ndarray) -> list[bytes]:
    """A [row, width] uint8 array as one bytes object per row."""
    width = rows.shape[1] if rows.ndim == 2 else 0
    flat = rows.tobytes()
    return [flat[i:i + width] for i in range(0, len(flat), width)] if width else [b""] * len(rows)


class Field(NamedTuple):
    """One field of a message that :func:`parse_rows` reads: ``kind`` is ``varint``,
    ``string`` (skipped), ``doubles`` (packed, ``count`` of them) or ``bytes`` (packed
    varints each below 128, ``count`` of them)."""
    number: int
    name: str
    kind: str
    count: int = 0


def _varints(buf: np.ndarray, pos: np.ndarray, end: np.ndarray, rows: np.ndarray):
    """The varints at ``pos`` of ``rows`` (bool): (value, position after it, ok); a
    varint not ended before ``end`` (or in 10 bytes) is not ok."""
    value = np.zeros(len(pos), np.uint64)
    nxt = pos.copy()
    ended = np.zeros(len(pos), bool)
    going = rows.copy()
    last = max(len(buf) - 1, 0)
    for i in range(10):
        at = pos + i
        inside = going & (at < end)
        b = np.where(inside, buf[np.minimum(at, last)], 0).astype(np.uint64)
        value |= (b & np.uint64(0x7F)) << np.uint64(7 * i)
        done = inside & (b < 0x80)
        nxt = np.where(done, at + 1, nxt)
        ended |= done
        going = inside & ~done
        if not going.any():
            break
    return value, nxt, ~rows | ended


def parse_rows(buf: np.ndarray, start: np.ndarray, end: np.ndarray, fields: list[Field]):
    """The payloads ``buf[start[r]:end[r]]`` (uint8 buffer) as messages of ``fields``:
    (values by field name, ok [row] bool).  Varints come as uint64 (0 if absent, as in
    protobuf), doubles as float64 [row, count], bytes as uint8 [row, count]; a row whose
    ``ok`` is False is laid out otherwise and its values are not to be used."""
    n = len(start)
    if len(buf) == 0:
        buf = np.zeros(1, np.uint8)
    pos = start.astype(np.int64)
    end = end.astype(np.int64)
    ok = pos <= end
    last = max(len(buf) - 1, 0)
    out: dict[str, np.ndarray] = {}
    for f in fields:
        key = f.number << 3 | (VARINT if f.kind == "varint" else DELIMITED)
        present = ok & (pos < end) & (buf[np.minimum(pos, last)] == key)
        if f.kind == "varint":
            value, nxt, good = _varints(buf, pos + 1, end, present)
            out[f.name] = np.where(present, value, np.uint64(0))
            ok &= good
            pos = np.where(present, nxt, pos)
            continue
        length, body, good = _varints(buf, pos + 1, end, present)
        length = np.where(present & good, length, 0).astype(np.int64)
        nxt = body + length
        good &= nxt <= end
        if f.kind == "string":
            ok &= good
        else:
            width = f.count * (8 if f.kind == "doubles" else 1)
            ok &= present & good & (length == width)
            index = np.where(ok, body, 0)[:, None] + np.arange(width)
            raw = buf[np.minimum(index, last)] if n else np.zeros((0, width), np.uint8)
            if f.kind == "doubles":
                out[f.name] = np.ascontiguousarray(raw).view("<f8").reshape(n, f.count)
            else:
                ok &= (raw < 0x80).all(axis=1)
                out[f.name] = raw
        pos = np.where(present, nxt, pos)
    return out, ok & (pos == end)


def varint_fields(key: int, values: np.ndarray) -> list[bytes]:
    """A varint field (one-byte ``key``) per value (>= 0), b"" where the value is 0 (as
    protobuf writes a field without presence)."""
    v = np.asarray(values).astype(np.uint64)
    rows = np.zeros((len(v), 11), np.uint8)
    rows[:, 0] = key
    length = np.ones(len(v), np.int64)
    rest = v.copy()
    for i in range(10):
        more = rest > 0x7F
        rows[:, 1 + i] = (rest & np.uint64(0x7F)).astype(np.uint8) | np.where(more, 0x80, 0).astype(np.uint8)
        length += (rest > 0) | (i == 0)
        rest >>= np.uint64(7)
        if not rest.any():
            break
    length = np.where(v == 0, 0, length)
    flat = rows.tobytes()
    return [flat[11 * i:11 * i + n] for i, n in enumerate(length.tolist())]


def packed_doubles(key: int, values: np.ndarray) -> np.ndarray:
    """A packed repeated double field (one-byte ``key``) per row of values [row, count]:
    [row, key + length + 8 * count] uint8."""
    values = np.ascontiguousarray(values, "<f8")
    prefix = np.frombuffer(bytes((key,)) + varint(8 * values.shape[1]), np.uint8)
    return np.hstack([np.broadcast_to(prefix, (len(values), len(prefix))),
                      values.view(np.uint8).reshape(len(values), -1)])


class Var(NamedTuple):
    """A segment of variable length per row: row r is ``data[r, :length[r]]``."""
    data: np.ndarray  # [row, longest] uint8
    length: np.ndarray  # [row] int64

    @staticmethod
    def lookup(table: list[bytes], codes: np.ndarray) -> "Var":
        """Row r is ``table[codes[r]]``."""
        width = max(map(len, table), default=0)
        mat = np.zeros((len(table), width), np.uint8)
        for i, t in enumerate(table):
            mat[i, :len(t)] = np.frombuffer(t, np.uint8)
        codes = np.asarray(codes, np.int64)
        return Var(mat[codes], np.array([len(t) for t in table], np.int64)[codes])


def varints(values: np.ndarray, key: int | None = None, omit_zero: bool = True) -> Var:
    """Each value (>= 0) as a varint, after the one-byte field ``key`` if given; with
    ``omit_zero``, nothing where the value is 0 (protobuf leaves such a field out)."""
    v = np.asarray(values).astype(np.uint64)
    lead = 0 if key is None else 1
    mat = np.zeros((len(v), 10 + lead), np.uint8)
    if key is not None:
        mat[:, 0] = key
    length = np.full(len(v), lead, np.int64)
    rest = v.copy()
    for i in range(10):
        more = rest > 0x7F
        mat[:, lead + i] = (rest & np.uint64(0x7F)).astype(np.uint8) | np.where(more, 0x80, 0).astype(np.uint8)
        length += (rest > 0) | (i == 0)
        rest >>= np.uint64(7)
        if not rest.any():
            break
    if omit_zero:
        length = np.where(v == 0, 0, length)
    return Var(mat, length)


def const(data: bytes, rows: int) -> np.ndarray:
    """The same bytes on every row: [row, len(data)] uint8."""
    return np.broadcast_to(np.frombuffer(data, np.uint8), (rows, len(data)))


def seg_length(seg) -> np.ndarray | int:
    return seg.length if isinstance(seg, Var) else seg.shape[1]


def total_length(segments: list, rows: int) -> np.ndarray:
    """Bytes per row of ``segments`` (fixed [row, width] arrays and :class:`Var`)."""
    total = np.zeros(rows, np.int64)
    for seg in segments:
        total += seg_length(seg)
    return total


def assemble(segments: list, rows: int) -> tuple[list[bytes], np.ndarray]:
    """Rows made of ``segments`` one after the other: (the rows, grouped by layout, and
    which input row each is).  Rows of one layout (the same length of every
    :class:`Var`) are copied as one array."""
    variable = [s.length for s in segments if isinstance(s, Var)]
    if variable and rows:
        layout = np.zeros(rows, np.int64)  # the lengths as one mixed-radix number
        for length in variable:
            layout = layout * (int(length.max()) + 1) + length
        order = np.argsort(layout, kind="stable")
        bounds = np.flatnonzero(np.diff(layout[order])) + 1
        groups = np.split(order, bounds)
    else:
        groups = [np.arange(rows)]
    out: list[bytes] = []
    for idx in groups:
        if not len(idx):
            continue
        first = idx[0]
        widths = [int(s.length[first]) if isinstance(s, Var) else s.shape[1] for s in segments]
        mat = np.empty((len(idx), sum(widths)), np.uint8)
        col = 0
        for seg, w in zip(segments, widths):
            if w:
                mat[:, col:col + w] = (seg.data if isinstance(seg, Var) else seg)[idx, :w]
            col += w
        out += split_rows(mat)
    return out, np.concatenate(groups) if groups else np.zeros(0, np.int64)
