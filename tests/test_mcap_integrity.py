"""Corrupted or misplaced mission files: a flipped byte is refused by name or changes
nothing, and a file is extracted only where it belongs (its mission, seed, policy)."""
import contextlib
import hashlib
import io
import random
import struct

import pytest
import yaml

from lfo import config
from lfo.pipeline.cli import main as cli
from lfo.world.expert import Expert
from lfo.io.episodes import encode_mission
from lfo.world.mission import EVALUATION, run_mission
from lfo.io.catalog import mission_path
from lfo.world.demonstrations import simulate

TABLES = ("observations", "truth", "attacks")


def _extract(params, episodes, out):
    """``lfo extract`` as a user runs it: (exit code, stderr)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli(["extract", "--params", str(params), "--episodes", str(episodes), "--out", str(out),
                  "--metrics", str(out / "metrics.json"), "--workers", "1"])
    return rc, err.getvalue()


def _digests(out):
    return {t: hashlib.sha256((out / f"{t}.parquet").read_bytes()).hexdigest() for t in TABLES}


@pytest.fixture(scope="module")
def recorded(tiny_cfg, tmp_path_factory):
    """Two one-episode missions, their params file and their extraction."""
    cfg = config.replace(tiny_cfg, **{"mission.n_missions": 2, "mission.episodes_per_mission": 1})
    root = tmp_path_factory.mktemp("integrity")
    params = root / "params.yaml"
    params.write_text(yaml.safe_dump(cfg.to_dict()))
    simulate(cfg, root / "episodes", workers=1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LFO_TRACKING", "0")  # the autouse fixture is not yet in force here
        rc, err = _extract(params, root / "episodes", root / "ref")
    assert rc == 0, err
    return cfg, root, params, _digests(root / "ref")


def _with_file(root, tmp_path, name, data):
    """An episodes folder like the recorded one, with ``name`` replaced by ``data``."""
    eps = tmp_path / "episodes"
    eps.mkdir(parents=True, exist_ok=True)
    for src in sorted((root / "episodes").glob("mission_*.mcap")):
        (eps / src.name).write_bytes(data if src.name == name else src.read_bytes())
    return eps


def _outcome(recorded, tmp_path, data, tag, victim="mission_0000.mcap"):
    """'refused' (exit 2, the file named, no table written) or 'identical' (exit 0, same
    tables); anything else fails the test with the offset's tag."""
    cfg, root, params, ref = recorded
    eps = _with_file(root, tmp_path, victim, data)
    out = tmp_path / "obs"
    rc, err = _extract(params, eps, out)
    if rc == 2:
        assert str(eps / victim) in err and "Traceback" not in err, (tag, err)
        assert not any(out.glob("*.parquet")), tag
        return "refused"
    assert rc == 0, (tag, rc, err)
    assert _digests(out) == ref, f"{tag}: extraction exited 0 with changed data"
    return "identical"


def test_random_byte_flips_are_refused_or_change_nothing(recorded, tmp_path):
    cfg, root, params, ref = recorded
    original = (root / "episodes" / "mission_0000.mcap").read_bytes()
    rng = random.Random(15)
    tally = {"refused": 0, "identical": 0}
    for i, offset in enumerate(rng.sample(range(len(original)), 40)):
        data = bytearray(original)
        data[offset] ^= 1 << rng.randrange(8)
        tally[_outcome(recorded, tmp_path / str(i), bytes(data), f"offset {offset}")] += 1
    assert tally["refused"] > 0


def _records(data):
    """(offset, opcode, length) of every top-level MCAP record, magic excluded."""
    out, pos = [], 8
    while pos < len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, opcode, length))
        pos += 9 + length
    return out


def test_a_flip_in_any_record_is_refused(recorded, tmp_path):
    """One flip in each top-level record (header, metadata, chunks, message indexes,
    data end, summary, footer): every byte of the file is covered by a CRC or checked."""
    cfg, root, params, ref = recorded
    original = (root / "episodes" / "mission_0000.mcap").read_bytes()
    records = _records(original)
    assert {0x07, 0x0C, 0x0F, 0x02} <= {op for _, op, _ in records}  # message index, metadata, data end, footer
    targets = [("leading magic", 3), ("trailing magic", len(original) - 2)]
    targets += [(f"record 0x{op:02x} at {pos}", pos + 9 + length // 2) for pos, op, length in records]
    for i, (tag, offset) in enumerate(targets):
        data = bytearray(original)
        data[offset] ^= 0x10
        assert _outcome(recorded, tmp_path / str(i), bytes(data), tag) == "refused", tag


def test_a_file_is_extracted_only_where_it_belongs(recorded, tmp_path):
    cfg, root, params, ref = recorded
    mission0 = (root / "episodes" / "mission_0000.mcap").read_bytes()
    rec = run_mission(cfg, 1, Expert(cfg), EVALUATION)
    cases = {
        "mission 0 as mission 1": (mission0, "mission"),
        "an evaluation recording": (encode_mission(rec, cfg, "phi_imm", cfg.recording.scene_every), "policy"),
        "an expert run with evaluation seeds": (encode_mission(rec, cfg, "expert", cfg.recording.scene_every),
                                                "purpose"),
    }
    for i, (tag, (data, field)) in enumerate(cases.items()):
        eps = _with_file(root, tmp_path / str(i), "mission_0001.mcap", data)
        rc, err = _extract(params, eps, tmp_path / str(i) / "obs")
        assert rc == 2, (tag, err)
        assert f"{eps / 'mission_0001.mcap'}:" in err and field in err, (tag, err)


def test_all_three_crcs_are_written_and_mcaps_reader_agrees(recorded):
    """Our data-section CRC is the one mcap's own stream reader computes (leading magic
    included), and it catches a flip in a message index that the seeking reader skips."""
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import CRCValidationError, StreamReader
    cfg, root, params, ref = recorded
    original = (root / "episodes" / "mission_0000.mcap").read_bytes()
    records = list(StreamReader(io.BytesIO(original), validate_crcs=True, emit_chunks=True).records)
    assert next(r for r in records if isinstance(r, DataEnd)).data_section_crc != 0
    assert next(r for r in records if isinstance(r, Footer)).summary_crc != 0
    assert all(r.uncompressed_crc != 0 for r in records if type(r).__name__ == "Chunk")
    pos, _, length = next(r for r in _records(original) if r[1] == 0x07)  # a message index
    data = bytearray(original)
    data[pos + 9 + length // 2] ^= 0x10
    with pytest.raises(CRCValidationError):
        list(StreamReader(io.BytesIO(bytes(data)), validate_crcs=True).records)
