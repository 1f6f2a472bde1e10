"""Temps a killed writer leaves behind (SIGKILL runs no clean-up) are swept by the next
write into their folder, never while a live writer holds them, and DVC never counts them
as part of an output."""
import os
import signal
import subprocess
import sys
import time

import pytest

from lfo.io import atomic

from .conftest import ROOT

_WRITER = """
import sys, time
from pathlib import Path
from lfo.io import atomic
target, kind = Path(sys.argv[1]), sys.argv[2]
if kind == "file":
    with atomic.atomic_path(target) as tmp:
        tmp.write_text("half")
        print(tmp, flush=True)
        time.sleep(60)
else:
    class Slow(dict):  # a folder whose second file never comes: the writer is killed first
        def items(self):
            yield "a", "x"
            print("folder", flush=True)
            time.sleep(60)
    atomic.write_folder(target, Slow())
"""


def _writer(tmp_path, target, kind):
    script = tmp_path / "writer.py"
    script.write_text(_WRITER)
    proc = subprocess.Popen([sys.executable, str(script), str(target), kind], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    proc.stdout.readline()  # the temp exists and is held
    return proc


def _temps(folder):
    return sorted(p.name for p in folder.iterdir() if atomic.is_temp(p.name))


def test_a_killed_writers_temp_is_swept_by_the_next_write_and_a_live_ones_kept(tmp_path):
    out = tmp_path / "out"
    live = _writer(tmp_path, out / "live.parquet", "file")
    dead = _writer(tmp_path, out / "dead.parquet", "file")
    try:
        dead.send_signal(signal.SIGKILL)
        dead.wait(timeout=10)
        assert len(_temps(out)) == 2, "the writers' temps did not appear: the test proves nothing"
        atomic.write_text(out / "other.json", "{}")  # the next stage's first write here sweeps
        left = _temps(out)
        assert len(left) == 1 and left[0].startswith(".live.lfo-tmp."), left
        assert live.poll() is None
    finally:
        live.kill()
        live.wait(timeout=10)
    assert sorted(atomic.sweep(out)) == [out / left[0]], "a dead writer's temp must be swept on request"
    assert sorted(p.name for p in out.iterdir()) == ["other.json"]


def test_a_killed_writers_temp_folder_is_swept(tmp_path):
    dead = _writer(tmp_path, tmp_path / "report", "folder")
    dead.send_signal(signal.SIGKILL)
    dead.wait(timeout=10)
    assert [p.name for p in tmp_path.iterdir() if atomic.is_temp(p.name)], "no temp folder appeared"
    atomic.write_folder(tmp_path / "report", {"a": "x"})
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "writer.py") == ["report"]


def test_a_process_forked_by_the_writer_does_not_keep_its_temps_alive(tmp_path):
    """A pool worker forked while the stage holds a temp must not hold the temp's lock: after
    the stage's death the worker (until it too ends) would make a stray look live."""
    with atomic.atomic_path(tmp_path / "x.parquet") as tmp:
        tmp.write_text("half")
        pid = os.fork()
        if pid == 0:  # the forked child: the stage's temp must look free of it
            os._exit(0 if not atomic._held_temps else 1)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
    assert not atomic._held_temps


def test_dvc_ignores_the_temp_pattern(tmp_path):
    """DVC's own ignore matcher (what it applies when it hashes and caches a folder output),
    with the project's .dvcignore, skips every temp name this module makes (file and folder)."""
    pytest.importorskip("dvc")
    from dvc.repo import Repo
    repo_dir = tmp_path / "repo"
    Repo.init(str(repo_dir), no_scm=True).close()
    (repo_dir / ".dvcignore").write_text((ROOT / ".dvcignore").read_text())
    out = repo_dir / "data" / "labels"
    out.mkdir(parents=True)
    made = atomic._temp_beside(out / "labels.parquet")
    atomic._release(made)
    folder = out / ".report.lfo-tmp.0123abcd"  # write_folder's name for a temp folder
    folder.mkdir()
    (out / "labels.parquet").write_bytes(b"x")
    repo = Repo(str(repo_dir))
    try:
        ignore = repo.dvcignore
        assert ignore.is_ignored_file(str(made)), f"DVC would cache {made.name}"
        assert ignore.is_ignored_dir(str(folder)), f"DVC would cache {folder.name}"
        assert not ignore.is_ignored_file(str(out / "labels.parquet"))
    finally:
        repo.close()


def test_the_sweep_leaves_files_and_folders_it_did_not_make_alone(tmp_path):
    """Only this module's temp names are swept: a user's ``.bashrc.tmp.orig``, a
    ``.my.tmp.project`` folder, a look-alike with another random part, a symlink with a temp's
    name, all stay."""
    (tmp_path / ".bashrc.tmp.orig").write_text("mine")
    (tmp_path / ".my.tmp.project").mkdir()
    (tmp_path / ".my.tmp.project" / "notes").write_text("mine")
    (tmp_path / ".x.lfo-tmp.NOTHEX12.json").write_text("mine")  # not 8 hex digits
    (tmp_path / ".y.lfo-tmp.0123abcd.json").symlink_to(tmp_path / ".bashrc.tmp.orig")
    atomic.write_text(tmp_path / "metrics.json", "{}")  # the first write into the folder sweeps it
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [".bashrc.tmp.orig", ".my.tmp.project", ".x.lfo-tmp.NOTHEX12.json", ".y.lfo-tmp.0123abcd.json",
         "metrics.json"])
    assert (tmp_path / ".my.tmp.project" / "notes").read_text() == "mine"


def test_a_temp_swept_between_its_creation_and_its_lock_is_made_again(tmp_path, monkeypatch):
    """A sweep that opens a new temp before its writer has locked it takes it for a dead
    writer's and removes it; the writer sees its file gone and makes another (the race the
    descriptor's own lock and the inode check close)."""
    real_lock, taken = atomic._lock, []

    def sweep_first(fd):
        if not taken:  # the first temp: another process's sweep gets in before the lock
            name = next(p for p in tmp_path.iterdir() if atomic.is_temp(p.name))
            taken.append(name)
            assert atomic.sweep(tmp_path) == [name]
        return real_lock(fd)

    monkeypatch.setattr(atomic, "_lock", sweep_first)
    tmp = atomic._temp_beside(tmp_path / "out.json")
    try:
        assert taken and tmp != taken[0] and tmp.exists(), "the writer went on with the swept temp"
        assert atomic.sweep(tmp_path) == [], "the temp the writer holds looks dead to a sweep"
    finally:
        atomic._release(tmp)
        tmp.unlink()
    atomic.write_text(tmp_path / "out.json", "{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_on_a_file_system_without_locks_writers_go_on_and_nothing_is_swept(tmp_path, monkeypatch):
    """NFS without a lock daemon answers flock with ENOLCK (an exclusive lock on a read-only
    descriptor with EBADF): the writer writes unlocked, and a sweep, which cannot tell a
    live writer from a dead one there, removes nothing."""
    import errno
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    stray = tmp_path / ".old.lfo-tmp.0123abcd.json"
    stray.write_text("a dead writer's, or a live one's: no way to tell")
    monkeypatch.setattr(fcntl, "flock", no_locks)
    atomic.write_text(tmp_path / "out.json", "{}")
    assert (tmp_path / "out.json").read_text() == "{}" and stray.exists()
    assert atomic.sweep(tmp_path) == []
