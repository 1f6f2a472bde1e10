"""The fault campaign: hard faults thrown at real stages on a tiny workspace, and what each
left behind.  Prints one table:

    case | trials | refused cleanly | recovered | silent changes | processes left | stray files

* *refused cleanly*: the stage ended non-zero with one ``lfo <stage>: ...`` line (for a bad
  input or an exhausted resource: naming the file, and the errno where there is one) and no
  traceback; for a kill, which no program can refuse, the column is "-";
* *recovered*: the next plain run of the stage (the fault removed) gave outputs
  byte-identical to a clean run's;
* *silent changes*: a run that ended 0 with outputs that differ from the clean run's;
* *processes left*: processes the faulted stage started (marked by an environment variable)
  still alive 5 s after it ended;
* *stray files*: temp files (``.*.lfo-tmp.*``) in the output folders after the recovery run.

    python benchmarks/faults.py                 # every case (about 4 minutes on 2 cores)
    python benchmarks/faults.py --quick         # fewer trials (about 2 minutes)
    python benchmarks/faults.py --cases sigkill,flips --flips 200

Exit status 1 when any row has a silent change, a process left, a stray file, or a fault
that was not refused cleanly.  docs/reliability.md has the last run's table.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import os
import random
import shutil
import signal
import socket
import sqlite3
import struct
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from fuzz_mcap import extract as extract_in_process  # noqa: E402  (the byte-flip fuzzer's in-process extract)

MARK = "LFO_FAULT_MARK"
TABLES = ("observations", "truth", "attacks")


@dataclass
class Row:
    case: str
    trials: int = 0
    refused: int | None = 0  # None: not applicable (a kill)
    recovered: int = 0
    silent: int = 0
    left: int = 0
    strays: int = 0
    notes: list[str] = field(default_factory=list)

    def bad(self) -> bool:
        return bool(self.silent or self.left or self.strays or
                    (self.refused is not None and self.refused < self.trials) or self.recovered < self.trials)


# ----------------------------------------------------------------------------- plumbing

def _env(mark: str | None = None, **extra: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "LFO_TRACKING": "0", **extra}
    if mark:
        env[MARK] = mark
    return env


def marked(mark: str) -> list[int]:
    """pids of live processes whose environment carries ``MARK=mark`` (zombies excluded)."""
    needle = f"{MARK}={mark}".encode()
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            if needle not in Path(f"/proc/{entry}/environ").read_bytes().split(b"\0"):
                continue
            if Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue
        except OSError:
            continue
        pids.append(int(entry))
    return pids


def left_after(mark: str, grace: float = 5.0) -> int:
    deadline = time.monotonic() + grace
    while marked(mark) and time.monotonic() < deadline:
        time.sleep(0.1)
    pids = marked(mark)
    for pid in pids:  # do not let them spoil the next trial
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    return len(pids)


def temps(*folders: Path) -> list[Path]:
    return [p for f in folders if f.exists() for p in f.rglob(".*.lfo-tmp.*")]


def digest(folder: Path, names=None) -> dict[str, str]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")) if folder.exists() else []
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files if names is None or p.name in names}


def one_line(err: str, *words: str) -> bool:
    """The stage's error is one ``lfo ...`` line holding ``words``, and nothing is a traceback."""
    text = err.replace("\r", "\n")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("lfo ")]
    return ("Traceback" not in text and len(lines) == 1 and all(w in lines[0] for w in words))


def stage_argv(stage: str, ws: "Workspace", out: Path, workers: int = 2) -> list[str]:
    script = [sys.executable, str(ROOT / "stages" / f"{stage}.py"), "--params", str(ws.params)]
    if stage == "simulate":
        return script + ["--out", str(out), "--metrics", str(out.parent / f"{out.name}.json"),
                         "--workers", str(workers)]
    if stage == "extract":
        return script + ["--episodes", str(ws.episodes), "--out", str(out), "--metrics",
                         str(out.parent / f"{out.name}.json"), "--workers", str(workers)]
    raise ValueError(stage)


class Workspace:
    """A tiny workspace: 3 missions of 2 episodes, their MCAP files and a clean extract."""

    def __init__(self, root: Path):
        from lfo import config
        from lfo.world.demonstrations import simulate
        self.root = root
        cfg = config.replace(config.load(ROOT / "params.yaml"),
                             **{"mission.episodes_per_mission": 2, "mission.n_missions": 3})
        self.params = root / "params.yaml"
        self.params.write_text(yaml.safe_dump(cfg.to_dict()))
        self.episodes = root / "episodes"
        with contextlib.redirect_stderr(io.StringIO()):
            simulate(cfg, self.episodes, workers=1)
        self.ref_episodes = digest(self.episodes)
        out = root / "ref-obs"
        t0 = time.monotonic()
        res = subprocess.run(stage_argv("extract", self, out), env=_env(), capture_output=True, text=True)
        if res.returncode:
            sys.exit(f"the clean extract failed: {res.stderr[-2000:]}")
        self.extract_seconds = time.monotonic() - t0
        self.ref_obs = digest(out, {f"{t}.parquet" for t in TABLES})

    def recovered_extract(self, out: Path, env=None) -> tuple[bool, int]:
        """Re-run extract into ``out`` as a user would after the fault: (identical, strays left)."""
        res = subprocess.run(stage_argv("extract", self, out), env=env or _env(), capture_output=True, text=True)
        same = res.returncode == 0 and digest(out, {f"{t}.parquet" for t in TABLES}) == self.ref_obs
        return same, len(temps(out))


# ----------------------------------------------------------------------------- kills and stops

def case_kill(ws: Workspace, stage: str, signum: int, trials: int, rng: random.Random, group: bool = False) -> Row:
    name = {signal.SIGKILL: "SIGKILL", signal.SIGTERM: "SIGTERM", signal.SIGINT: "SIGINT"}[signum]
    row = Row(f"{name}{' to the group (Ctrl-C)' if group else ''} of {stage} at random moments",
              refused=None if signum == signal.SIGKILL else 0)
    span = ws.extract_seconds * (3.0 if stage == "simulate" else 1.0)
    for i in range(trials):
        mark = uuid.uuid4().hex
        out = ws.root / f"{stage}-{name}-{i}"
        if stage == "simulate":
            shutil.copytree(ws.episodes, out)  # a re-run over the files of an earlier run
        proc = subprocess.Popen(stage_argv(stage, ws, out), env=_env(mark), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=group)
        time.sleep(rng.uniform(0.3, span))
        if group:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signum)
        else:
            proc.send_signal(signum)
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            row.notes.append(f"trial {i}: hung after the signal")
            proc.kill()
            _, err = proc.communicate()
        row.trials += 1
        row.left += left_after(mark)
        whole = (digest(out) == ws.ref_episodes if stage == "simulate"
                 else digest(out, {f"{t}.parquet" for t in TABLES}) == ws.ref_obs)
        if signum != signal.SIGKILL:
            stopped = proc.returncode == 128 + signum and one_line(err, "no partial output left")
            # the stop came after the stage had committed its outputs (its exit, or Python's
            # teardown, which a default handler ends): nothing to refuse, the outputs whole
            finished = proc.returncode in (0, -signum) and "Traceback" not in err and whole
            row.refused += stopped or finished
            if not (stopped or finished):
                row.notes.append(f"trial {i}: exit {proc.returncode}: {err.strip().splitlines()[-1:]}")
        if proc.returncode == 0:  # it had finished: its outputs must be the clean ones
            row.silent += not whole
        if stage == "simulate":
            res = subprocess.run(stage_argv("simulate", ws, out), env=_env(), capture_output=True, text=True)
            same, strays = res.returncode == 0 and digest(out) == ws.ref_episodes, len(temps(out))
        else:
            same, strays = ws.recovered_extract(out)
        row.recovered += same
        row.strays += strays
    return row


def case_dask_kill(ws: Workspace, trials: int, rng: random.Random) -> Row:
    """SIGKILL of extract running on a Dask cluster: the cluster is the user's (its workers
    live on), but the dead stage's tasks must leave it: the scheduler forgets a client whose
    connection closed.  *processes left* counts the stage's own processes; the notes say how
    long the scheduler still held tasks."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        row = Row("SIGKILL of extract on a Dask cluster")
        row.notes.append("dask.distributed not installed: case skipped")
        return row
    row = Row("SIGKILL of extract on a Dask cluster (2 worker processes)", refused=None)
    with contextlib.redirect_stderr(io.StringIO()):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        env = _env(LFO_DASK_SCHEDULER=cluster.scheduler_address)
        t0 = time.monotonic()
        res = subprocess.run(stage_argv("extract", ws, ws.root / "dask-clean"), env=env, capture_output=True, text=True)
        clean = time.monotonic() - t0
        if res.returncode or digest(ws.root / "dask-clean", {f"{t}.parquet" for t in TABLES}) != ws.ref_obs:
            row.notes.append(f"the clean Dask run differs or failed: {res.stderr.strip().splitlines()[-1:]}")
        held, at_kill = [], []
        for i in range(trials):
            mark = uuid.uuid4().hex
            out = ws.root / f"dask-kill-{i}"
            proc = subprocess.Popen(stage_argv("extract", ws, out), env={**env, MARK: mark},
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 2 * clean  # until the stage's tasks are on the cluster
            while not client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) and \
                    proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            busy = client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
            time.sleep(rng.uniform(0.0, 0.5))
            proc.kill()
            proc.communicate()
            row.trials += 1
            row.left += left_after(mark)
            t1 = time.monotonic()
            at_kill.append(busy)
            while client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) and \
                    time.monotonic() - t1 < 60:
                time.sleep(0.1)
            left = client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
            held.append(time.monotonic() - t1)
            if left:
                row.notes.append(f"trial {i}: the scheduler still held {left} tasks after 60 s")
                row.left += left
            same, strays = ws.recovered_extract(out, env=env)
            row.recovered += same
            row.strays += strays
        row.notes.append(f"the stage's tasks on the scheduler just before each kill: {at_kill}; all gone within "
                         f"{max(held, default=0):.1f} s")
    finally:
        with contextlib.redirect_stderr(io.StringIO()):
            client.close()
            cluster.close()
    return row


# ----------------------------------------------------------------------------- exhausted resources

def _fsize(limit: int):
    import resource
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


def case_fsize(ws: Workspace, limits: list[int]) -> Row:
    row = Row("file-size limit (RLIMIT_FSIZE) on extract's outputs")
    for i, limit in enumerate(limits):
        out = ws.root / f"fsize-{i}"
        res = subprocess.run(stage_argv("extract", ws, out), env=_env(), capture_output=True, text=True,
                             preexec_fn=_fsize(limit))
        row.trials += 1
        if res.returncode == 0:
            row.silent += digest(out, {f"{t}.parquet" for t in TABLES}) != ws.ref_obs
            row.refused += 1  # the limit was above what it writes: nothing to refuse
        else:
            ok = one_line(res.stderr, "EFBIG", str(out)) and not [p for p in out.iterdir()]
            row.refused += ok
            if not ok:
                row.notes.append(f"limit {limit}: {res.stderr.strip().splitlines()[-1:]}")
        same, strays = ws.recovered_extract(out)
        row.recovered += same
        row.strays += strays
    return row


def case_full_disk(ws: Workspace, sizes_kib: list[int]) -> Row:
    row = Row("full disk (ENOSPC: a small tmpfs) under extract's outputs")
    mnt = Path(tempfile.mkdtemp(prefix="lfo-full-"))
    for i, kib in enumerate(sizes_kib):
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={kib}k", "tmpfs", str(mnt)], capture_output=True,
                             text=True)
        if res.returncode:
            row.notes.append(f"cannot mount a tmpfs here ({res.stderr.strip()}): case skipped")
            break
        try:
            out = mnt / "obs"
            res = subprocess.run(stage_argv("extract", ws, out), env=_env(), capture_output=True, text=True)
            row.trials += 1
            if res.returncode == 0:
                row.silent += digest(out, {f"{t}.parquet" for t in TABLES}) != ws.ref_obs
                row.refused += 1
            else:
                ok = one_line(res.stderr, "ENOSPC", str(mnt)) and (not out.exists() or not list(out.iterdir()))
                row.refused += ok
                if not ok:
                    row.notes.append(f"{kib} KiB: {res.stderr.strip().splitlines()[-1:]}")
            # recovery: the disk grows (remount bigger), the stage runs again
            subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
            same, strays = ws.recovered_extract(out)
            row.recovered += same
            row.strays += strays
        finally:
            subprocess.run(["umount", str(mnt)], capture_output=True)
    mnt.rmdir()
    return row


def case_store_limit(ws: Workspace) -> Row:
    """The tracking store beyond the file-size limit: refused before any work."""
    row = Row("tracking store beyond the file-size limit")
    db = ws.root / "limited.db"
    con = sqlite3.connect(db)
    con.execute("create table t (x blob)")
    con.execute("insert into t values (?)", (b"\0" * 200_000,))
    con.commit(), con.close()
    out = ws.root / "store-limit"
    t0 = time.monotonic()
    res = subprocess.run(stage_argv("extract", ws, out), env=_env(LFO_TRACKING="1", MLFLOW_TRACKING_URI=f"sqlite:///{db}"),
                         capture_output=True, text=True, preexec_fn=_fsize(db.stat().st_size + 4096))
    row.trials = 1
    row.refused = int(one_line(res.stderr, "EFBIG", str(db)) and not out.exists())
    row.notes.append(f"refused after {time.monotonic() - t0:.1f} s, before any output")
    same, strays = ws.recovered_extract(out)
    row.recovered, row.strays = int(same), strays
    return row


# ----------------------------------------------------------------------------- tracking

def case_tracking(ws: Workspace) -> list[Row]:
    rows = []

    def attempt(case: str, uri: str, *words: str, timeout: str = "3") -> None:
        row = Row(case)
        out = ws.root / f"track-{len(rows)}"
        mark = uuid.uuid4().hex
        t0 = time.monotonic()
        try:
            res = subprocess.run(stage_argv("extract", ws, out), env=_env(mark, LFO_TRACKING="1", MLFLOW_TRACKING_URI=uri,
                                                                          LFO_TRACKING_TIMEOUT=timeout),
                                 capture_output=True, text=True, timeout=120)
            took = time.monotonic() - t0
            row.refused = int(res.returncode == 2 and one_line(res.stderr, uri, *words) and not out.exists())
            if not row.refused:
                row.notes.append(f"exit {res.returncode}: {res.stderr.strip().splitlines()[-1:]}")
            row.notes.append(f"{took:.1f} s to the error, before any output")
        except subprocess.TimeoutExpired:
            row.notes.append("hung for 120 s")
        row.trials = 1
        row.left = left_after(mark)
        same, strays = ws.recovered_extract(out)
        row.recovered, row.strays = int(same), strays
        rows.append(row)

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    attempt("tracking server unreachable (nothing listens)", f"http://127.0.0.1:{free}", "cannot reach")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(16)
        attempt("tracking server that never answers", f"http://127.0.0.1:{s.getsockname()[1]}", "no answer")
    db = ws.root / "locked.db"
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("create table t (x)")
    holder.execute("BEGIN EXCLUSIVE")
    attempt("tracking store locked by another process", f"sqlite:///{db}", "locked")
    holder.execute("ROLLBACK")
    holder.close()
    (ws.root / "notes.db").write_text("somebody's notes\n")
    attempt("tracking store that is not a database", f"sqlite:///{ws.root / 'notes.db'}", "not a SQLite database")
    return rows


_SHARED = """
import sys, time
from lfo.pipeline import tracking
time.sleep(max(0.0, float(sys.argv[1]) - time.time()))
with tracking.stage_run(sys.argv[2], {"job": sys.argv[2]}) as t:
    t.log_metrics({"rows": 1})
"""


def case_shared_store(ws: Workspace, trials: int) -> Row:
    """Two stages creating one new sqlite store at the same moment (a queued sweep's two jobs)."""
    row = Row("two stages creating one new sqlite store at once")
    for i in range(trials):
        repo = ws.root / f"shared-{i}"
        repo.mkdir()
        (repo / "dvc.yaml").write_text("stages: {}\n")
        env = _env(LFO_TRACKING="1", LFO_PIPELINE_ID="faults")
        env.pop("MLFLOW_TRACKING_URI", None)
        start = time.time() + 6
        procs = [subprocess.Popen([sys.executable, "-c", _SHARED, str(start), name], cwd=repo, env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for name in ("simulate", "extract")]
        errs = [p.communicate(timeout=180)[1] for p in procs]
        row.trials += 1
        ok = all(p.returncode == 0 for p in procs)
        if ok:
            con = sqlite3.connect(repo / "mlflow.db")
            status = sorted(r[0] for r in con.execute("select status from runs"))
            con.close()
            ok = status == ["FINISHED", "FINISHED"]
        row.recovered += ok
        row.refused += ok
        if not ok:
            row.notes.append(f"trial {i}: {[e.strip().splitlines()[-1:] for e in errs]}")
    return row


# ----------------------------------------------------------------------------- damaged episode files

def _damaged(ws: Workspace, case: str, variants) -> Row:
    """Each variant of mission 0's file through extract: refused (exit 2, one line naming the
    file), or identical (exit 0, the clean tables); anything else is a silent change."""
    from lfo.io.catalog import mission_path
    os.environ["LFO_TRACKING"] = "0"
    row = Row(case)
    episodes = ws.root / f"damaged-{case.split()[0]}"
    shutil.copytree(ws.episodes, episodes, dirs_exist_ok=True)
    victim = mission_path(episodes, 0)
    original = victim.read_bytes()
    identical = 0
    for i, (what, data) in enumerate(variants(original)):
        victim.write_bytes(data)
        out = ws.root / "damaged-out"
        shutil.rmtree(out, ignore_errors=True)
        rc, err = extract_in_process(ws.params, episodes, out)
        row.trials += 1
        if rc == 2 and one_line(err, str(victim)):
            row.refused += 1
        elif rc == 0 and digest(out, {f"{t}.parquet" for t in TABLES}) == ws.ref_obs:
            row.refused += 1  # read as it was: nothing to refuse
            identical += 1
        else:
            row.silent += rc == 0
            row.notes.append(f"{what}: exit {rc}: {err.strip().splitlines()[-1:]}")
        row.strays += len(temps(out))
    victim.write_bytes(original)
    shutil.rmtree(ws.root / "damaged-out", ignore_errors=True)
    rc, _ = extract_in_process(ws.params, episodes, ws.root / "damaged-out")
    same = rc == 0 and digest(ws.root / "damaged-out", {f"{t}.parquet" for t in TABLES}) == ws.ref_obs
    row.recovered = row.trials if same else 0
    row.notes.append(f"{identical} read unchanged (the damage fell where lfo does not read)")
    return row


def case_flips(ws: Workspace, count: int, seed: int) -> Row:
    def variants(original: bytes):
        rng = random.Random(seed)
        for offset in rng.sample(range(len(original)), count):
            data = bytearray(original)
            data[offset] ^= 1 << rng.randrange(8)
            yield f"bit flip at {offset}", bytes(data)
    return _damaged(ws, f"bit flips in an episode file (seed {seed})", variants)


def record_boundaries(data: bytes) -> list[int]:
    """Every record boundary of an MCAP file, walked from its layout (magic, then records of
    opcode u8, length u64 LE, body) without lfo's reader: an independent reference."""
    magic = b"\x89MCAP0\r\n"
    assert data[:8] == magic and data[-8:] == magic, "not an MCAP file"
    bounds, pos = [8], 8
    while pos < len(data) - 8:
        _, length = struct.unpack_from("<BQ", data, pos)
        pos += 9 + length
        bounds.append(pos)
    return bounds


def case_truncation(ws: Workspace) -> Row:
    def variants(original: bytes):
        bounds = [0, *record_boundaries(original)]
        for b in bounds:
            yield f"truncated at {b}", original[:b]
    return _damaged(ws, "truncation at every record boundary of an episode file", variants)


# ----------------------------------------------------------------------------- hostile files

def _run_measured(argv: list[str], env: dict) -> tuple[int, str, int]:
    """(exit status, stderr, the command's peak RSS in bytes): its VmHWM, read from /proc while
    it runs (exec starts a new high-water mark; wait4's ru_maxrss would count the memory it
    had before its exec, this campaign's)."""
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak = 0
    chunks: list[str] = []
    import threading
    reader = threading.Thread(target=lambda: chunks.append(proc.stderr.read()), daemon=True)
    reader.start()
    while proc.poll() is None:
        with contextlib.suppress(OSError, ValueError, IndexError):
            for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    peak = max(peak, int(line.split()[1]) * 1024)
        time.sleep(0.005)
    reader.join(10)
    return proc.returncode, "".join(chunks), peak


def case_hostile(ws: Workspace) -> Row:
    """Hostile and huge files through the real commands (extract, label, robotarium import,
    and the policy reader that evaluate and the export use): each must be refused in one
    line naming the file, the command's peak memory within 64 MiB of its run on good files
    (no claimed size allocated), and a pickle's payload (it creates a marker file when
    loaded) never run."""
    import zipfile

    import pyarrow.parquet as pq
    import zstandard

    from lfo.io.catalog import mission_path
    from tests.hostile import npy_claiming, object_npy, pickled
    from tests.test_mcap_format import _chunk, _mcap_file
    row = Row("hostile and huge files through the commands")
    marker = ws.root / "payload_ran"
    env = _env()
    trials = []  # (what, argv, the file the refusal must name, the baseline argv)

    # MCAP: records, chunks and zstd frames claiming far more than they hold
    message = struct.pack("<BQHIQQ", 0x05, 2 ** 62, 1, 0, 0, 0)
    bomb = b"\0" * (64 << 20)
    mcaps = {
        "a record claiming 4.6 EB": _mcap_file(message + b"\0" * 64),
        "a chunk claiming 2 TB": _mcap_file(_chunk(b"x" * 100, zstandard.ZstdCompressor().compress(b"x" * 100),
                                                   size=2 * 10 ** 12)),
        "a zstd frame of 64 MiB in a 4 kB chunk": _mcap_file(_chunk(bomb[:4096], zstandard.ZstdCompressor().compress(bomb))),
        "a zstd frame without its size, past its chunk": _mcap_file(_chunk(
            bomb[:4096], zstandard.ZstdCompressor(write_content_size=False).compress(bomb))),
    }
    clean_extract = stage_argv("extract", ws, ws.root / "hostile-clean", workers=1)
    for i, (what, data) in enumerate(mcaps.items()):
        episodes = ws.root / f"hostile-episodes-{i}"
        shutil.copytree(ws.episodes, episodes)
        mission_path(episodes, 0).write_bytes(data)
        argv = [*clean_extract]
        argv[argv.index(str(ws.episodes))] = str(episodes)
        argv[argv.index(str(ws.root / "hostile-clean"))] = str(ws.root / f"hostile-obs-{i}")
        trials.append((f"MCAP: {what}", argv, str(mission_path(episodes, 0)), clean_extract))

    # parquet: a corrupted page, a wrong schema, through label
    obs = ws.root / "ref-obs"
    label = [sys.executable, str(ROOT / "stages" / "label.py"), "--params", str(ws.params), "--workers", "1",
             "--truth", str(obs / "truth.parquet"), "--out", str(ws.root / "hostile-labels" / "labels.parquet"),
             "--metrics", str(ws.root / "hostile-labels" / "m.json"), "--figure", str(ws.root / "hostile-labels" / "f.png"),
             "--timeline", str(ws.root / "hostile-labels" / "t.png")]
    meta = pq.ParquetFile(obs / "observations.parquet").metadata
    names = pq.ParquetFile(obs / "observations.parquet").schema_arrow.names
    chunk = meta.row_group(0).column(names.index("z_x_0"))
    data = bytearray((obs / "observations.parquet").read_bytes())
    data[chunk.data_page_offset + chunk.total_compressed_size - 3] ^= 0x04
    (ws.root / "corrupt.parquet").write_bytes(bytes(data))
    table = pq.read_table(obs / "observations.parquet")
    pq.write_table(table.rename_columns([("z_y_0" if n == "z_x_0" else n) if n != "z_y_0" else "zy0" for n in names]),
                   ws.root / "schema.parquet")
    clean_label = [*label, "--observations", str(obs / "observations.parquet")]
    for what, f in (("a corrupted page", "corrupt.parquet"), ("a wrong schema", "schema.parquet")):
        trials.append((f"parquet: {what}", [*label, "--observations", str(ws.root / f)], str(ws.root / f), clean_label))

    # the policy reader (evaluate's and the Robotarium export's) and the recording reader
    snippet = ("import sys\nfrom lfo.pipeline.command import execute\nfrom lfo.io.policy_file import read_policy\n"
               "from lfo.world.controllers import CONTROLLERS\n"
               "sys.exit(execute('evaluate', lambda a: read_policy(sys.argv[1], controllers=CONTROLLERS), None))\n")
    (ws.root / "bare.npz").write_bytes(pickled(marker))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("meta.npy", object_npy(marker))
    (ws.root / "meta.npz").write_bytes(buf.getvalue())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("W0.npy", npy_claiming((2 ** 40, 2 ** 4), "<f4"))
    (ws.root / "huge.npz").write_bytes(buf.getvalue())
    base_policy = [sys.executable, "-c", snippet.replace("read_policy(sys.argv[1], controllers=CONTROLLERS)", "None")]
    for what, f in (("a bare pickle", "bare.npz"), ("an object (pickled) entry", "meta.npz"),
                    ("an entry claiming 70 TB", "huge.npz")):
        trials.append((f"policy file: {what}", [sys.executable, "-c", snippet, str(ws.root / f)], str(ws.root / f),
                       [*base_policy, str(ws.root / f)]))
    run = _recording(ws)
    for name, payload in (("poses", object_npy(marker)), ("z", npy_claiming((2 ** 40, 5, 2)))):
        bad = ws.root / f"run-{name}"
        shutil.copytree(run, bad)
        (bad / f"{name}.npy").write_bytes(payload)
        argv = [sys.executable, "-m", "lfo.pipeline.cli", "robotarium", "import", str(bad), str(ws.root / f"{name}.mcap")]
        clean = [sys.executable, "-m", "lfo.pipeline.cli", "robotarium", "import", str(run), str(ws.root / "ok.mcap")]
        what = "an object (pickled) array" if name == "poses" else "an array claiming 88 TB"
        trials.append((f"Robotarium recording: {what}", argv, str(bad / f"{name}.npy"), clean))

    baselines: dict[tuple, int] = {}
    for what, argv, named, clean in trials:
        key = tuple(clean)
        if key not in baselines:
            rc, err, baselines[key] = _run_measured(clean, env)
            if rc:
                row.notes.append(f"the clean run for {what} failed: {err.strip().splitlines()[-1:]}")
        rc, err, peak = _run_measured(argv, env)
        row.trials += 1
        ok = rc == 2 and one_line(err, named) and not marker.exists() and peak < baselines[key] + (64 << 20)
        row.refused += ok
        row.recovered += ok  # nothing to recover: the good files were never touched
        row.silent += rc == 0
        row.strays += len(temps(ws.root / "hostile-labels", *[ws.root / f"hostile-obs-{i}" for i in range(len(mcaps))]))
        if not ok:
            row.notes.append(f"{what}: exit {rc}, peak {peak >> 20} MiB (clean {baselines[key] >> 20}), "
                             f"marker {marker.exists()}: {err.strip().splitlines()[-1:]}")
        else:
            row.notes.append(f"{what}: {peak >> 20} MiB peak (clean {baselines[key] >> 20})")
    return row


def _recording(ws: Workspace) -> Path:
    """A real 20-step Robotarium recording (the model robot), as `lfo robotarium run` saves one."""
    import json

    from lfo import config
    from lfo.testbed import export as testbed
    from lfo.testbed import runtime as tx
    cfg = config.replace(config.load(ws.params), **{"mission.n_missions": 1})
    ecfg, spec = testbed.plan(cfg, "expert", 1, 0, None)
    rec = tx.run_experiment(tx.ModelRobotarium, ecfg, spec._replace(max_steps=20))
    meta = {"format": testbed.FORMAT, "spec": spec._replace(max_steps=20)._asdict(), "params": ecfg.to_dict(),
            "steps": 20}
    run = ws.root / "run"
    tx.save_recording(str(run), rec, json.loads(json.dumps(meta)))
    return run


# ----------------------------------------------------------------------------- main

CASES = ("sigkill", "dask", "stops", "fsize", "disk", "tracking", "shared", "hostile", "flips", "truncation")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--quick", action="store_true", help="fewer trials")
    ap.add_argument("--kills", type=int, default=None, help="SIGKILL trials per stage (default 20, quick 6)")
    ap.add_argument("--flips", type=int, default=1000, help="bit flips (default 1000, quick 200)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cases = set(args.cases.split(","))
    unknown = cases - set(CASES)
    if unknown:
        ap.error(f"unknown cases {sorted(unknown)}")
    kills = args.kills if args.kills is not None else (6 if args.quick else 20)
    flips = 200 if args.quick and args.flips == 1000 else args.flips
    rng = random.Random(args.seed)
    rows: list[Row] = []
    t_all = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="lfo-faults-") as tmp:
        ws = Workspace(Path(tmp))
        print(f"workspace: 3 missions x 2 episodes; a clean extract takes {ws.extract_seconds:.1f} s", flush=True)
        steps = []
        if "sigkill" in cases:
            steps += [lambda: case_kill(ws, "extract", signal.SIGKILL, kills, rng),
                      lambda: case_kill(ws, "simulate", signal.SIGKILL, max(3, kills // 3), rng)]
        if "dask" in cases:
            steps += [lambda: case_dask_kill(ws, max(3, kills // 4), rng)]
        if "stops" in cases:
            steps += [lambda: case_kill(ws, "extract", signal.SIGTERM, max(3, kills // 2), rng),
                      lambda: case_kill(ws, "extract", signal.SIGINT, max(3, kills // 2), rng, group=True)]
        if "fsize" in cases:
            steps += [lambda: case_fsize(ws, [4 << 10, 64 << 10, 256 << 10, 1 << 20, 3 << 20]),
                      lambda: case_store_limit(ws)]
        if "disk" in cases:
            steps += [lambda: case_full_disk(ws, [64, 512, 1536])]
        if "tracking" in cases:
            steps += [lambda: case_tracking(ws)]
        if "shared" in cases:
            steps += [lambda: case_shared_store(ws, 1 if args.quick else 3)]
        if "hostile" in cases:
            steps += [lambda: case_hostile(ws)]
        if "flips" in cases:
            steps += [lambda: case_flips(ws, flips, args.seed)]
        if "truncation" in cases:
            steps += [lambda: case_truncation(ws)]
        for step in steps:
            t0 = time.monotonic()
            got = step()
            for row in got if isinstance(got, list) else [got]:
                row.notes.append(f"{time.monotonic() - t0:.0f} s")
                rows.append(row)
                print(f"  done: {row.case}", flush=True)
    print()
    print("| case | trials | refused cleanly | recovered | silent changes | processes left | stray files |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        refused = "-" if r.refused is None else r.refused
        print(f"| {r.case} | {r.trials} | {refused} | {r.recovered} | {r.silent} | {r.left} | {r.strays} |")
    print()
    for r in rows:
        print(f"- {r.case}: " + "; ".join(r.notes[:12]))
    bad = [r.case for r in rows if r.bad()]
    print(f"\n{len(rows)} cases, {time.monotonic() - t_all:.0f} s; "
          + (f"FAILED: {', '.join(bad)}" if bad else "every fault refused cleanly or recovered, nothing silent or left"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
