"""Atomic outputs (lfo/io/atomic.py): a rewrite that fails keeps the old file byte for
byte, a half-written target is never visible at the target's path, nothing stray is left."""
import os

import pytest

from lfo.io import atomic

OLD = bytes(range(256)) * 64  # 16 KiB, every byte value


class Boom(RuntimeError):
    pass


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_a_failed_rewrite_keeps_the_old_file_and_leaves_nothing(tmp_path):
    target = tmp_path / "table.parquet"
    target.write_bytes(OLD)
    inode = target.stat().st_ino
    with pytest.raises(Boom):
        with atomic.atomic_path(target) as tmp:
            assert tmp != target and (not tmp.exists() or tmp.stat().st_size == 0)
            with open(tmp, "wb") as f:
                f.write(b"half a new table")
                f.flush()
                # while the new file is being written the target is the old one, whole
                assert target.read_bytes() == OLD and target.stat().st_ino == inode
            raise Boom("the writer failed half way")
    assert target.read_bytes() == OLD and target.stat().st_ino == inode
    assert _listing(tmp_path) == ["table.parquet"]  # no temp file left behind


def test_a_rewrite_appears_whole_at_the_commit_only(tmp_path):
    target = tmp_path / "report.json"
    target.write_bytes(OLD)
    new = b"{" + b"x" * 100000 + b"}"
    with atomic.atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            for k in range(0, len(new), 4096):
                f.write(new[k:k + 4096])
                f.flush()
                assert target.read_bytes() == OLD  # never the half-written one
    assert target.read_bytes() == new
    assert _listing(tmp_path) == ["report.json"]
    mode = target.stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # a plain open()'s permissions, not mkstemp's 0600


@pytest.mark.parametrize("writer", ["write_text", "write_bytes"])
def test_write_helpers_keep_the_old_file_when_the_data_cannot_be_written(tmp_path, writer):
    target = tmp_path / "out.txt"
    target.write_bytes(OLD)
    bad = "caf\udce9" if writer == "write_text" else ["not", "bytes"]  # unencodable text / not bytes
    with pytest.raises((UnicodeEncodeError, TypeError)):
        getattr(atomic, writer)(target, bad)
    assert target.read_bytes() == OLD and _listing(tmp_path) == ["out.txt"]
    getattr(atomic, writer)(target, "new" if writer == "write_text" else b"new")
    assert target.read_bytes() == b"new" and _listing(tmp_path) == ["out.txt"]


def test_a_group_appears_together_or_not_at_all(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_bytes(OLD)
    with pytest.raises(Boom):
        with atomic.AtomicGroup() as group:
            group.path(a).write_text("new a")
            group.path(b).write_text("new b")
            assert a.read_bytes() == OLD and not b.exists()
            raise Boom()
    assert a.read_bytes() == OLD and not b.exists() and _listing(tmp_path) == ["a.txt"]
    atomic.write_texts([(a, "new a"), (b, "new b")])
    assert a.read_text() == "new a" and b.read_text() == "new b" and _listing(tmp_path) == ["a.txt", "b.txt"]


def test_a_folder_is_replaced_whole_or_kept(tmp_path):
    target = tmp_path / "run"
    atomic.write_folder(target, {"main.py": "old", "sub/data.bin": OLD})
    assert (target / "sub" / "data.bin").read_bytes() == OLD

    class Exploding(dict):
        def items(self):
            yield "main.py", "new"
            raise Boom()
    with pytest.raises(Boom):
        atomic.write_folder(target, Exploding())
    assert (target / "main.py").read_text() == "old" and (target / "sub" / "data.bin").read_bytes() == OLD
    assert _listing(tmp_path) == ["run"]
    atomic.write_folder(target, {"main.py": "new"})
    assert _listing(target) == ["main.py"] and (target / "main.py").read_text() == "new"
