"""simulate -> MCAP -> extract -> parquet: round trips, bad input, determinism."""
import hashlib

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as RawWriter

from lfo import config
from lfo.pipeline.cli import main as cli
from lfo.world.expert import Expert
from lfo.io.extraction import extract
from lfo.io.episodes import EpisodeFileError, read_mission, write_mission
from lfo.io.tables import TABLES, columns_for
from lfo.world.mission import run_mission
from lfo.io.catalog import mission_path
from lfo.world.demonstrations import simulate


@pytest.fixture(scope="module")
def small(tiny_cfg):
    return tiny_cfg


@pytest.fixture(scope="module")
def pipeline(small, tmp_path_factory):
    root = tmp_path_factory.mktemp("pipe")
    simulate(small, root / "episodes", workers=1)
    extract(small, root / "episodes", root / "obs", workers=1)
    return root


def _records_equal(a, b):
    for name, x, y in zip(a._fields, a, b):
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype, name
            assert x.tobytes() == y.tobytes(), name  # bit for bit (NaN included)
        else:
            assert x == y, name


def test_mcap_round_trip_is_bit_exact(small, tmp_path):
    dropouts = config.replace(small, **{"noise.dropout_rate": 0.2})
    rec = run_mission(dropouts, 0, Expert(dropouts))
    assert np.isnan(rec.z).any()
    path = tmp_path / "m.mcap"
    write_mission(path, rec, dropouts)
    back = read_mission(path, dropouts)
    assert back.policy == "expert"
    _records_equal(rec, back.record)


def test_parquet_round_trip_and_documented_columns(small, pipeline):
    recs = [run_mission(small, m, Expert(small)) for m in range(small.mission.n_missions)]
    for table in TABLES:
        path = pipeline / "obs" / f"{table}.parquet"
        pt = pq.read_table(path)
        assert pt.schema.names == [c.name for c in columns_for(table, small)]
        assert [str(f.type) for f in pt.schema] == [str(c.dtype) for c in columns_for(table, small)]
        df = pd.read_parquet(path)
        assert list(df.columns) == pt.schema.names
    obs = pd.read_parquet(pipeline / "obs" / "observations.parquet")
    truth = pd.read_parquet(pipeline / "obs" / "truth.parquet")
    att = pd.read_parquet(pipeline / "obs" / "attacks.parquet")
    assert len(obs) == sum(len(r.t) for r in recs) == len(truth)
    for rec in recs:
        o = obs[obs.mission == rec.mission]
        t = truth[truth.mission == rec.mission]
        for i in range(small.team.n_robots):
            assert o[f"z_x_{i}"].to_numpy().tobytes() == np.ascontiguousarray(rec.z[:, i, 0]).tobytes()
            assert t[f"pose_theta_{i}"].to_numpy().tobytes() == np.ascontiguousarray(rec.pose[:, i, 2]).tobytes()
        for m in range(small.intruders.n_intruders):
            assert o[f"e_hat_y_{m}"].to_numpy().tobytes() == np.ascontiguousarray(rec.e_hat[:, m, 1]).tobytes()
            np.testing.assert_array_equal(t[f"intruder_mode_{m}"], rec.intruder_mode[:, m])
        np.testing.assert_array_equal(t.controller, rec.controller)
        np.testing.assert_array_equal(o.episode, rec.episode)
        a = att[att.mission == rec.mission]
        np.testing.assert_array_equal(a.outcome, rec.attack_outcome)
        np.testing.assert_array_equal(a.end_step, rec.attack_end)
    # the imitator's table holds no label or truth column
    assert not {"controller", "expert_choice"} & set(obs.columns)
    assert not any(c.startswith(("pose_", "intruder_")) for c in obs.columns)


def test_truncated_mcap_fails_cleanly_and_leaves_no_parquet(small, pipeline, tmp_path):
    eps = tmp_path / "episodes"
    eps.mkdir()
    for m in range(small.mission.n_missions):
        (eps / mission_path(eps, m).name).write_bytes(mission_path(pipeline / "episodes", m).read_bytes())
    victim = mission_path(eps, 1)
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])
    with pytest.raises(EpisodeFileError) as err:
        extract(small, eps, tmp_path / "obs", workers=1)
    assert str(victim) in str(err.value) and "truncated or corrupted" in str(err.value)
    assert not (tmp_path / "obs").exists() or list((tmp_path / "obs").iterdir()) == []


def test_corrupted_bytes_are_named(small, pipeline, tmp_path):
    data = bytearray(mission_path(pipeline / "episodes", 0).read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = bytes(4096)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(EpisodeFileError, match=str(bad)):
        read_mission(bad, small)


def test_missing_channel_is_named(small, pipeline, tmp_path):
    src = mission_path(pipeline / "episodes", 0)
    dst = tmp_path / "no_obs.mcap"
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        reader = make_reader(fi)
        w = RawWriter(fo, enable_data_crcs=True)  # extract requires every CRC
        w.start()
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        ids = {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic == "/lfo/observation":
                continue
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            w.add_message(ids[channel.id], message.log_time, message.data, message.publish_time)
        w.finish()
    with pytest.raises(EpisodeFileError, match=r"no_obs.mcap: missing channel /lfo/observation"):
        read_mission(dst, small)


def test_other_params_are_refused(small, pipeline):
    other = config.replace(small, **{"noise.sigma_z": 0.05})
    with pytest.raises(EpisodeFileError, match=r"mission_0000.mcap: written under other params .*noise.sigma_z"):
        read_mission(mission_path(pipeline / "episodes", 0), other)


def test_cli_reports_bad_input_by_name(small, pipeline, tmp_path, capsys):
    bad = tmp_path / "episodes"
    bad.mkdir()
    for m in range(small.mission.n_missions):
        (bad / mission_path(bad, m).name).write_bytes(b"not an mcap file at all")
    params = tmp_path / "params.yaml"
    import yaml
    params.write_text(yaml.safe_dump(small.to_dict()))
    rc = cli(["extract", "--params", str(params), "--episodes", str(bad), "--out", str(tmp_path / "obs"),
              "--metrics", str(tmp_path / "m.json"), "--workers", "1"])
    assert rc == 2
    assert "mission_0000.mcap" in capsys.readouterr().err
    assert not (tmp_path / "obs").exists() or not any((tmp_path / "obs").iterdir())


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_one_or_two_workers_give_identical_bytes(small, pipeline, tmp_path):
    simulate(small, tmp_path / "episodes", workers=2)
    extract(small, tmp_path / "episodes", tmp_path / "obs", workers=2)
    assert _digest(tmp_path / "episodes") == _digest(pipeline / "episodes")
    assert _digest(tmp_path / "obs") == _digest(pipeline / "obs")


def test_remove_stale_missions_keeps_the_wanted_ones(tmp_path):
    """Mission files beyond the first n are removed; the first n and other files stay."""
    from lfo.io.episodes import remove_stale_missions
    from lfo.io.catalog import mission_path
    for m in range(5):
        mission_path(tmp_path, m).write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("keep")
    remove_stale_missions(tmp_path, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [mission_path(tmp_path, m).name for m in range(3)] + ["notes.txt"])


def test_every_page_carries_a_checksum_and_every_read_verifies_it(small, pipeline, tmp_path):
    """A byte flipped inside a page's data: pyarrow without verification reads other
    values without a word; lfo's readers refuse the file, naming the row group and column."""
    from lfo.io.tables import ObservationReader, TableError, read_table
    path = pipeline / "obs" / "observations.parquet"
    meta = pq.ParquetFile(path).metadata
    group, column = 1, "z_x_2"
    chunk = meta.row_group(group).column(pq.ParquetFile(path).schema_arrow.names.index(column))
    assert chunk.dictionary_page_offset is None  # a float column: data pages only
    data = bytearray(path.read_bytes())
    data[chunk.data_page_offset + chunk.total_compressed_size - 3] ^= 0x04  # in the page's data, past its header
    bad = tmp_path / "observations.parquet"
    bad.write_bytes(bytes(data))
    try:
        unverified = pq.read_table(bad, columns=[column])
        assert not unverified.equals(pq.read_table(path, columns=[column]))  # the flip matters
    except OSError:
        pass  # (or zstd itself noticed)
    message = rf"^{bad}: row group {group}, column {column}: a page fails its checksum \(the file is corrupted"
    with pytest.raises(TableError, match=message):
        read_table(bad)
    reader = ObservationReader(bad, small.team.n_robots, small.intruders.n_intruders)  # reads only `mission`
    with pytest.raises(TableError, match=message) as err:
        reader.read(reader.missions)
    assert "\n" not in str(err.value)


def test_a_damaged_footer_is_one_line_naming_the_file(small, pipeline, tmp_path):
    """The footer (no checksum in parquet): a length claiming 4 GB, a column name that is
    no longer UTF-8 (pyarrow raised UnicodeDecodeError), a thrift field broken (pyarrow's
    message ends in a newline): each a TableError of one line naming the file."""
    import struct
    from lfo.io.tables import ObservationReader, TableError
    data = (pipeline / "obs" / "observations.parquet").read_bytes()
    footer = len(data) - 8 - struct.unpack_from("<I", data, len(data) - 8)[0]
    claims = bytearray(data)
    struct.pack_into("<I", claims, len(data) - 8, 0xFFFFFFF0)
    name = bytearray(data)
    name[data.index(b"z_x_0", footer) + 1] ^= 0x80  # '_' -> 0xdf: not UTF-8
    thrift = bytearray(data)
    thrift[footer] ^= 0xFF
    for tag, bad, message in (("claims", claims, r"smaller than the size reported by footer's \(4294967280"),
                              ("name", name, r"cannot read parquet table: .*utf-8"),
                              ("thrift", thrift, r"cannot read parquet table: Couldn't deserialize thrift")):
        path = tmp_path / f"{tag}.parquet"
        path.write_bytes(bytes(bad))
        with pytest.raises(TableError, match=message) as err:
            ObservationReader(path, small.team.n_robots, small.intruders.n_intruders)
        assert str(err.value).startswith(f"{path}: ") and "\n" not in str(err.value), (tag, str(err.value))
