"""Hard faults end a stage cleanly: an exhausted disk or file-size limit is one line naming
the file and the errno, with nothing partial left; a tracking store that cannot take the
run (unreachable, silent, locked, not a database, out of room) is refused before the stage
computes anything; two stages can share a new sqlite store."""
import os
import socket
import sqlite3
import subprocess
import sys
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import pytest
import yaml

from lfo.errors import LfoError
from lfo.pipeline import tracking

from .conftest import ROOT


@pytest.fixture(scope="module")
def missions(tiny_cfg, tmp_path_factory):
    from lfo.world.demonstrations import simulate
    root = tmp_path_factory.mktemp("faults")
    (root / "params.yaml").write_text(yaml.safe_dump(tiny_cfg.to_dict()))
    simulate(tiny_cfg, root / "episodes", workers=1)
    return root


def _limited(argv, limit_bytes, env=None, cwd=None):
    """``argv`` in a child whose file-size limit (RLIMIT_FSIZE, how a full disk fails a write)
    is ``limit_bytes``."""
    import resource
    return subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=cwd,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})},
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes)))


def _one_line_error(out, *words):
    err = out.stderr.replace("\r", "\n")
    lines = [ln for ln in err.splitlines() if ln.startswith("lfo ")]
    assert out.returncode == 2, err
    assert "Traceback" not in err and "ERROR" not in err, err
    assert len(lines) == 1 and all(w in lines[0] for w in words), lines
    return lines[0]


@pytest.mark.parametrize("limit", [4 << 10, 64 << 10], ids=["on-close", "on-write"])
def test_a_file_size_limit_on_an_output_is_one_line_naming_it(missions, tmp_path, limit):
    """At 4 KiB parquet's footer (written on close) is what fails, at 64 KiB a row group."""
    out = tmp_path / "obs"
    res = _limited([sys.executable, str(ROOT / "stages" / "extract.py"), "--params", str(missions / "params.yaml"),
                    "--episodes", str(missions / "episodes"), "--out", str(out), "--metrics",
                    str(tmp_path / "m.json"), "--workers", "1"], limit, env={"LFO_TRACKING": "0"})
    line = _one_line_error(res, "EFBIG", "errno 27", str(out / ""))
    assert ".parquet" in line and ".lfo-tmp." not in line, "the output, not its temp file, is named"
    assert sorted(os.listdir(out)) == [], "a partial or temp file was left"
    assert not (tmp_path / "m.json").exists()


def test_a_file_size_limit_on_a_report_is_one_line_naming_it(tmp_path):
    code = ("from lfo.io.atomic import write_text\nfrom lfo.pipeline.command import execute\n"
            f"execute('x', lambda a: write_text({str(tmp_path / 'r.json')!r}, 'x' * 100000), None)\n")
    res = _limited([sys.executable, "-c", code], 4096)
    err = res.stderr.strip()
    assert "Traceback" not in err and err.count("\n") == 0, err
    assert str(tmp_path / "r.json") in err and "EFBIG" in err
    assert os.listdir(tmp_path) == []


def test_a_store_beyond_the_file_size_limit_is_refused_before_work(tmp_path):
    db = tmp_path / "mlflow.db"
    sqlite3.connect(db).execute("create table t (x)").connection.close()
    code = (f"from lfo.pipeline import tracking\ntracking.probe('sqlite:///{db}')\nprint('passed')\n")
    res = _limited([sys.executable, "-c", code], db.stat().st_size + 1000)
    assert "passed" not in res.stdout
    assert "EFBIG" in res.stderr and str(db) in res.stderr


def _extract(missions, out, **env):
    argv = [sys.executable, str(ROOT / "stages" / "extract.py"), "--params", str(missions / "params.yaml"),
            "--episodes", str(missions / "episodes"), "--out", str(out), "--metrics", str(out.parent / "m.json"),
            "--workers", "2"]
    return argv, {**os.environ, "PYTHONPATH": str(ROOT), "LFO_TRACKING": "0", **env}


def _marked(mark):
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            environ = open(f"/proc/{pid}/environ", "rb").read().split(b"\0")
            state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if f"LFO_TEST_MARK={mark}".encode() in environ and state != "Z":
            found.append(int(pid))
    return found


def test_a_stage_killed_at_random_moments_leaves_no_process_and_its_rerun_no_stray(missions, tmp_path):
    """SIGKILL of extract (2 workers) at seeded random moments: within 5 s no process it
    started is alive; the next run into the same folder leaves no temp file and writes the
    clean run's bytes."""
    import hashlib
    import random
    import time
    import uuid

    def tables(out):
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())}

    argv, env = _extract(missions, tmp_path / "clean")
    t0 = time.monotonic()
    subprocess.run(argv, env=env, check=True, capture_output=True)
    clean, span = tables(tmp_path / "clean"), time.monotonic() - t0
    rng = random.Random(7)
    killed_mid_work = 0
    for trial in range(2):
        mark, out = uuid.uuid4().hex, tmp_path / f"out{trial}"
        argv, env = _extract(missions, out, LFO_TEST_MARK=mark)
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 3 * span  # the kill lands once the pool's workers run (a loaded
        while len(_marked(mark)) < 3 and proc.poll() is None and time.monotonic() < deadline:  # machine
            time.sleep(0.01)                                                   # is slow to get there)
        time.sleep(rng.uniform(0.0, 0.3) * span)
        killed_mid_work += bool(len(_marked(mark)) > 1)
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5
        while _marked(mark) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _marked(mark), f"trial {trial}: processes outlived the killed stage"
        argv, env = _extract(missions, out)
        subprocess.run(argv, env=env, check=True, capture_output=True)
        assert tables(out) == clean, f"trial {trial}: a stray file or different tables after the re-run"
    assert killed_mid_work, "no kill landed while the workers were alive: the test proves nothing"


def _refused(uri, *words, timeout=0.5):
    ran = []
    with pytest.raises(LfoError) as err:
        with tracking.stage_run("extract", {}):
            ran.append(1)
    msg = str(err.value)
    assert not ran, "the stage computed before the store was refused"
    assert uri in msg and "LFO_TRACKING=0" in msg and "\n" not in msg, msg
    assert all(w in msg for w in words), msg
    return msg


@pytest.fixture
def tracked(monkeypatch, tmp_path):
    monkeypatch.setenv("LFO_TRACKING", "1")
    monkeypatch.setenv("LFO_TRACKING_TIMEOUT", "0.5")
    monkeypatch.chdir(tmp_path)
    return monkeypatch


def test_a_server_nobody_listens_on_is_refused(tracked):
    with socket.socket() as s:  # a port just freed: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    uri = f"http://127.0.0.1:{port}"
    tracked.setenv("MLFLOW_TRACKING_URI", uri)
    _refused(uri, "cannot reach")


def test_a_server_that_never_answers_is_refused_after_the_timeout(tracked):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(8)  # connections are accepted by the kernel, never answered
        uri = f"http://127.0.0.1:{s.getsockname()[1]}"
        tracked.setenv("MLFLOW_TRACKING_URI", uri)
        _refused(uri, "no answer", "within 0.5 s")


def test_a_server_that_trickles_its_answer_is_cut_off_at_the_deadline(tracked):
    """One deadline over the whole probe, not a timeout per read: a server sending a byte at
    a time (each read answered well inside the timeout) is refused, not waited for."""
    import time
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(8)
        stop = threading.Event()

        def trickle():
            conn, _ = s.accept()
            with conn:
                for ch in b"HTTP/1.1 200 OK\r\nContent-Length: 100\r\n\r\n" + b"x" * 100:
                    if stop.is_set():
                        return
                    conn.sendall(bytes([ch]))
                    time.sleep(0.05)

        threading.Thread(target=trickle, daemon=True).start()
        uri = f"http://127.0.0.1:{s.getsockname()[1]}"
        tracked.setenv("MLFLOW_TRACKING_URI", uri)
        try:
            _refused(uri, "no answer", "within 0.5 s")
        finally:
            stop.set()


class _Health(BaseHTTPRequestHandler):
    status = 200

    api = 404

    def do_GET(self):
        self.send_response(self.status if self.path == "/health" else self.api if self.path.startswith("/api/")
                           else 404)
        self.end_headers()
        self.wfile.write(b"OK")

    def log_message(self, *args):
        pass


@pytest.mark.parametrize("status, api, passes", [(200, 404, True), (401, 401, True), (404, 404, False),
                                                 (502, 502, False), (200, 503, False)])
def test_a_server_is_taken_by_its_health_and_api_answers(status, api, passes):
    """/health must answer 200 (401/403: authentication), and the experiments API too (its 404
    for an experiment not made yet is an answer): a server whose API fails (503) is refused
    before work, not after it."""
    handler = type("H", (_Health,), {"status": status, "api": api})
    server = HTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    uri = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        if passes:
            tracking.probe(uri, timeout=2)
        else:
            with pytest.raises(LfoError, match=f"HTTP {status if status != 200 else api}"):
                tracking.probe(uri, timeout=2)
    finally:
        server.shutdown()
        server.server_close()


def _refused_while_locked(tracked, db):
    """The store ``db`` held under an exclusive lock by another connection is refused as
    locked; released, it takes runs again."""
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    uri = f"sqlite:///{db}"
    try:
        tracked.setenv("MLFLOW_TRACKING_URI", uri)
        _refused(uri, "locked by another process")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    tracking.probe(uri, timeout=0.5)


def test_a_store_another_process_keeps_locked_is_refused(tracked, tmp_path):
    db = tmp_path / "mlflow.db"
    sqlite3.connect(db).execute("create table t (x)").connection.close()
    _refused_while_locked(tracked, db)


def test_an_empty_store_file_another_process_keeps_locked_is_refused(tracked, tmp_path):
    """A 0-byte file is an empty SQLite database: it is lock-tested too."""
    db = tmp_path / "mlflow.db"
    db.write_bytes(b"")
    _refused_while_locked(tracked, db)


def test_a_store_that_is_no_database_is_refused(tracked, tmp_path):
    (tmp_path / "notes.db").write_text("not a database, but somebody's notes\n")
    uri = f"sqlite:///{tmp_path / 'notes.db'}"
    tracked.setenv("MLFLOW_TRACKING_URI", uri)
    _refused(uri, "not a SQLite database")
    assert (tmp_path / "notes.db").read_text().startswith("not a database"), "the file was touched"


def test_a_bad_probe_timeout_is_refused(tracked):
    tracked.setenv("LFO_TRACKING_TIMEOUT", "soon")
    with pytest.raises(LfoError, match="LFO_TRACKING_TIMEOUT = 'soon'"):
        tracking.probe("sqlite:////nonexistent/x.db")


def test_the_store_lock_lets_one_process_open_a_store_at_a_time(tmp_path):
    """Two stages opening one new sqlite store take turns (MLflow creating and migrating it
    in two processes at once raced: "table runs already exists"; the real two-stage run is
    a case of benchmarks/faults.py).  flock locks per open file, so two threads show it."""
    uri = f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}"
    inside, release, second = threading.Event(), threading.Event(), threading.Event()

    def first():
        with tracking.store_lock(uri):
            inside.set()
            release.wait(10)

    def other():
        with tracking.store_lock(uri):
            second.set()

    a = threading.Thread(target=first)
    a.start()
    assert inside.wait(10)
    b = threading.Thread(target=other)
    b.start()
    assert not second.wait(0.3), "a second opener got in while the first held the store"
    release.set()
    assert second.wait(10), "the second opener never got the store"
    a.join(), b.join()
    with tracking.store_lock("http://example.invalid"):  # other stores: no lock, no folder made
        pass
