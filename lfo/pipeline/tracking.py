"""MLflow tracking for every stage execution (experiment ``lfo``).

* Tracking URI: ``MLFLOW_TRACKING_URI`` if set, else ``sqlite:///<root>/mlflow.db``
  with ``<root>`` the repository root (``DVC_ROOT`` when DVC runs the stage, so that
  queued experiments in temporary copies land in the same store), artifacts under
  ``<root>/mlartifacts``.
* Run names ``<stage>@<experiment>``: the DVC experiment's name, else the commit.
* Params flattened (``train.hidden``), lists comma-separated (``team,intruders``).
* ``train_*`` log the whole policy as a pyfunc model named after it (``phi_gt``, ...;
  :mod:`lfo.learning.serving`), registered in the Model Registry: one version per run, tagged
  like the run.
* Tags: ``stage``, ``experiment``, ``git_commit``, ``dvc_exp`` and ``dvc_baseline`` when DVC sets them,
  and ``pipeline``: one id shared by all stages of one pipeline execution
  (``LFO_PIPELINE_ID`` if set, else a hash of the git commit, params.yaml and the DVC
  experiment name), so that the UI finds them together (search ``tags.pipeline = '...'``).
* ``lfo compare`` adds one run per sweep experiment (tag ``stage = sweep``, ``study``,
  ``dvc_exp``) with all its params and the study's metrics.
* ``LFO_TRACKING=0`` turns tracking off (the stage still writes its outputs; DVC stays the
  record).
* Before a stage computes anything, :func:`probe` checks the store within
  ``LFO_TRACKING_TIMEOUT`` seconds (default 3): a server that does not answer, a sqlite store
  that another process keeps locked, is not a database, or sits on a full disk or beyond the
  file-size limit, an unwritable folder: one :class:`~lfo.errors.LfoError` naming the URI.
* Stores are opened (created, migrated, the experiment made) under an exclusive lock (a lock
  file beside a sqlite store), so that two stages (a queued sweep's jobs) can share a new sqlite store.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import subprocess
from pathlib import Path
from typing import Any, Iterator, Mapping

from ..io import catalog
from ..io.files import file_lock, read_bytes, read_head

EXPERIMENT = "lfo"

#: what every tracking error ends with
OFF_HINT = "(LFO_TRACKING=0 runs a stage without tracking; DVC still records it)"
#: seconds a store has to answer the probe (``LFO_TRACKING_TIMEOUT``)
PROBE_TIMEOUT = 3.0
#: seconds the stage waits, at its end, for the agent to finish what it was sent
END_TIMEOUT = 300.0
#: the least free space and file-size headroom a sqlite store needs to take a run (bytes)
STORE_HEADROOM = 1 << 20


def repo_root() -> Path:
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / catalog.DVC_YAML).exists() or (d / catalog.DVC_DIR).is_dir():
            return d
    return here


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / catalog.MLFLOW_DB}"


def _timeout() -> float:
    raw = os.environ.get("LFO_TRACKING_TIMEOUT", "")
    try:
        value = float(raw) if raw else PROBE_TIMEOUT
    except ValueError:
        value = -1.0
    if not value > 0:
        from ..errors import LfoError
        raise LfoError(f"LFO_TRACKING_TIMEOUT = {raw!r}: not a positive number of seconds")
    return value


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (None for other stores)."""
    if not uri.startswith("sqlite:///"):
        return None
    path = uri[len("sqlite:///"):].split("?", 1)[0]
    return None if path in ("", ":memory:") else Path(path)


def probe(uri: str | None = None, timeout: float | None = None) -> None:
    """Check, without MLflow and within ``timeout`` seconds, that the store at ``uri`` can
    take a run; raise one :class:`~lfo.errors.LfoError` naming the URI when it cannot.

    * ``sqlite:///<file>``: its folder exists (or can be made) and is writable; an existing
      file is a SQLite database that gives a write lock within ``timeout`` (another process
      holding it longer: *locked*); its disk has at least :data:`STORE_HEADROOM` free and
      the file-size limit (``ulimit -f``) leaves that much above the file's size.
    * ``http(s)://``: the server answers ``/health`` (200; 401/403 behind authentication) and
      the experiments API, both within ``timeout`` in all, with MLflow's TLS settings.
    * ``file:`` or a plain path: its folder is writable.
    Other schemes (databricks, ...) are left to MLflow."""
    from ..errors import LfoError
    uri = tracking_uri() if uri is None else uri
    timeout = _timeout() if timeout is None else timeout
    hint = OFF_HINT

    def refuse(problem: str) -> None:
        raise LfoError(f"MLflow tracking at {uri}: {problem} {hint}")

    db = sqlite_path(uri)
    if db is not None:
        _probe_sqlite(db, timeout, refuse)
    elif uri.startswith(("http://", "https://")):
        _probe_http(uri, timeout, refuse)
    elif uri.startswith("file:") or "://" not in uri:
        from urllib.parse import urlparse
        from urllib.request import url2pathname
        folder = Path(url2pathname(urlparse(uri).path)) if uri.startswith("file:") else Path(uri)
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        if not os.access(folder, os.W_OK):
            refuse(f"{folder}: not writable")


def _no_room(db: Path, folder: Path) -> str | None:
    """Why the sqlite store ``db`` (on ``folder``'s disk) has no room to take a run, with the
    errno that explains it, or None: its disk has less than :data:`STORE_HEADROOM` free
    (ENOSPC), or the file-size limit leaves less than that above its size (EFBIG)."""
    import errno
    import resource
    size = db.stat().st_size if db.is_file() else 0
    st = os.statvfs(folder)
    if st.f_bavail * st.f_frsize < STORE_HEADROOM:
        return (f"{os.strerror(errno.ENOSPC)} (ENOSPC, errno {errno.ENOSPC}): {st.f_bavail * st.f_frsize} bytes "
                "free on its disk")
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft != resource.RLIM_INFINITY and soft < size + STORE_HEADROOM:
        return (f"{os.strerror(errno.EFBIG)} (EFBIG, errno {errno.EFBIG}): the file-size limit ({soft} bytes, "
                f"ulimit -f) leaves less than {STORE_HEADROOM} bytes above the store's {size}")
    return None


def _probe_sqlite(db: Path, timeout: float, refuse) -> None:
    import sqlite3
    folder = db.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        refuse(f"{folder}: not a writable folder for the store {db.name}")
    size = db.stat().st_size if db.exists() else 0
    if db.exists() and not db.is_file():
        refuse(f"{db}: not a file")
    short = _no_room(db, folder)
    if short:
        refuse(f"{db}: {short}")
    if not db.exists():
        return  # MLflow creates it
    if size and read_head(db, 16) != b"SQLite format 3\x00":  # (an empty file is an empty database)
        refuse(f"{db}: not a SQLite database")
    try:
        con = sqlite3.connect(f"file:{db}?mode=rw", uri=True, timeout=timeout, isolation_level=None)
    except sqlite3.Error as exc:
        refuse(f"{db}: cannot open it ({exc})")
    try:
        con.execute("BEGIN IMMEDIATE")  # the write lock a run's first write needs
        con.execute("ROLLBACK")
    except sqlite3.OperationalError as exc:
        if "locked" in str(exc) or "busy" in str(exc):
            refuse(f"{db}: locked by another process for more than {timeout:g} s")
        refuse(f"{db}: {exc}")
    except sqlite3.DatabaseError as exc:
        refuse(f"{db}: {exc}")
    finally:
        con.close()


def _tls_context(url: str):
    """The TLS settings MLflow's own client would use for ``url``: no verification with
    ``MLFLOW_TRACKING_INSECURE_TLS=true``, else the CA bundle of
    ``MLFLOW_TRACKING_SERVER_CERT_PATH`` (or ``REQUESTS_CA_BUNDLE``, ``CURL_CA_BUNDLE``), and a
    client certificate from ``MLFLOW_TRACKING_CLIENT_CERT_PATH``."""
    import ssl
    if not url.startswith("https://"):
        return None
    if os.environ.get("MLFLOW_TRACKING_INSECURE_TLS", "").strip().lower() in ("true", "1"):  # as MLflow reads it
        ctx = ssl.create_default_context()
        ctx.check_hostname = False
        ctx.verify_mode = ssl.CERT_NONE
    else:
        bundle = next((os.environ[v] for v in ("MLFLOW_TRACKING_SERVER_CERT_PATH", "REQUESTS_CA_BUNDLE",
                                               "CURL_CA_BUNDLE") if os.environ.get(v)), None)
        ctx = ssl.create_default_context(cafile=bundle) if bundle and os.path.isfile(bundle) else \
            ssl.create_default_context(capath=bundle) if bundle else ssl.create_default_context()
    if os.environ.get("MLFLOW_TRACKING_CLIENT_CERT_PATH"):
        ctx.load_cert_chain(os.environ["MLFLOW_TRACKING_CLIENT_CERT_PATH"])
    return ctx


def _probe_http(uri: str, timeout: float, refuse) -> None:
    """``/health`` and the experiments API both answered within ``timeout`` seconds in all
    (one deadline over both: a server that trickles its answer is cut off, not waited for)."""
    import threading
    import urllib.error
    import urllib.request
    base = uri.rstrip("/")
    checks = (f"{base}/health", f"{base}/api/2.0/mlflow/experiments/get-by-name?experiment_name={EXPERIMENT}")
    result: dict[str, Any] = {}
    asking = [checks[0]]  # the request under way (named if the deadline passes)

    def ask() -> None:
        try:
            ctx = _tls_context(base)
            for url in checks:
                asking[0] = url
                try:
                    with urllib.request.urlopen(url, timeout=timeout, context=ctx) as resp:
                        resp.read(1 << 16)
                except urllib.error.HTTPError as exc:
                    # a server behind authentication: MLflow sends the credentials; the API's
                    # 404 for an experiment not made yet is an answer too
                    if exc.code in (401, 403) or (exc.code == 404 and "/api/" in url):
                        continue
                    result["refused"] = (f"{url} answered HTTP {exc.code} ({exc.reason}): not an MLflow tracking "
                                         "server, or a proxy that cannot reach one")
                    return
        except Exception as exc:  # noqa: BLE001 - said below, in one line
            result["error"] = exc
        result.setdefault("ok", True)

    worker = threading.Thread(target=ask, name="lfo-tracking-probe", daemon=True)
    worker.start()
    worker.join(timeout)
    if worker.is_alive() or not result:
        refuse(f"no answer from {asking[0]} within {timeout:g} s")
    if "refused" in result:
        refuse(result["refused"])
    if "error" in result:
        exc = result["error"]
        reason = getattr(exc, "reason", exc)
        if "timed out" in str(reason):
            refuse(f"no answer from {asking[0]} within {timeout:g} s")
        refuse(f"cannot reach {asking[0]} ({reason})")


@contextlib.contextmanager
def store_lock(uri: str) -> Iterator[None]:
    """Hold an exclusive lock on a sqlite store (its lock file ``.<db>.lfo-lock`` beside it; a
    no-op for other stores): MLflow
    creating and migrating a new store, or making the experiment, in two processes at once
    races (alembic's migrations, "experiment already exists")."""
    db = sqlite_path(uri)
    if db is None:
        yield
        return
    with file_lock(db.with_name(f".{db.name}.lfo-lock")):
        yield


def git_commit(root: Path) -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def pipeline_id(root: Path, params_path: Path) -> str:
    if os.environ.get("LFO_PIPELINE_ID"):
        return os.environ["LFO_PIPELINE_ID"]
    h = hashlib.sha256()
    h.update(git_commit(root).encode())
    h.update(read_bytes(params_path) if params_path.exists() else b"")
    h.update(os.environ.get("DVC_EXP_NAME", "").encode())
    return h.hexdigest()[:16]


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def param_value(v: Any) -> str:
    """A param as a user filters on it in the MLflow UI: lists comma-separated
    (``team,intruders``), booleans and None as YAML writes them, numbers as Python does."""
    if isinstance(v, (list, tuple)):
        return ",".join(param_value(x) if not isinstance(x, (list, tuple)) else "[" + param_value(x) + "]"
                        for x in v)
    if isinstance(v, bool) or v is None:
        return {True: "true", False: "false", None: "null"}[v]
    return str(v)


def params_flat(params: Mapping[str, Any]) -> dict[str, str]:
    return {k: param_value(v) for k, v in flatten(params).items()}


def experiment_label(root: Path) -> str:
    """What tells this execution apart: the DVC experiment's name, else the commit
    (7 hex digits)."""
    return os.environ.get("DVC_EXP_NAME") or git_commit(root)[:7]


def numeric(d: Mapping[str, Any]) -> dict[str, float]:
    return {k.replace("[", "_").replace("]", ""): float(v) for k, v in flatten(d).items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v == v}


class _Off:
    on = False

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None: ...
    def log_artifact(self, path: str | Path) -> None: ...
    def log_pyfunc(self, *args, **kwargs) -> None: ...


class _Run:
    on = True

    def __init__(self, mlflow, tags: Mapping[str, str]):
        self.mlflow, self.tags = mlflow, dict(tags)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        self.mlflow.log_metrics(numeric(metrics), step=step)

    def log_pyfunc(self, name: str, code: str | Path, artifacts: Mapping[str, str], inputs, outputs,
                   example, pip_requirements, code_paths=()) -> None:
        """A pyfunc model from code (``code``: the script that calls ``set_model``; the
        modules it imports from ``code_paths``), named ``name`` and registered in the
        Model Registry under ``name`` (one version per run, tagged like the run);
        ``inputs`` / ``outputs``: (type, column) pairs."""
        from mlflow.models import ModelSignature
        from mlflow.types import ColSpec, Schema
        signature = ModelSignature(inputs=Schema([ColSpec(t, c) for t, c in inputs]),
                                   outputs=Schema([ColSpec(t, c) for t, c in outputs]))
        info = self.mlflow.pyfunc.log_model(name=name, python_model=str(code), artifacts=dict(artifacts),
                                            signature=signature, input_example=example,
                                            registered_model_name=name, pip_requirements=list(pip_requirements),
                                            code_paths=[str(p) for p in code_paths] or None)
        version = getattr(info, "registered_model_version", None)
        if version is not None:
            client = self.mlflow.MlflowClient()
            for k, v in self.tags.items():
                client.set_model_version_tag(name, str(version), k, v)

    def log_artifact(self, path: str | Path) -> None:
        if Path(path).exists():
            self.mlflow.log_artifact(str(path))


def _open_store(mlflow) -> tuple[Path, str]:
    """Point ``mlflow`` at the project's store and experiment: (repo root, experiment id)."""
    root = repo_root()
    uri = tracking_uri()
    # the project's own store keeps its artifacts beside it; decided from the URI, not
    # from whether MLFLOW_TRACKING_URI is set: MLflow 3's set_tracking_uri exports it
    own_store = uri == f"sqlite:///{root / catalog.MLFLOW_DB}"
    _quiet_store_logs()
    with store_lock(uri):
        mlflow.set_tracking_uri(uri)
        if mlflow.get_experiment_by_name(EXPERIMENT) is None:
            art = (root / catalog.MLARTIFACTS).as_uri() if own_store else None
            mlflow.create_experiment(EXPERIMENT, artifact_location=art)
        return root, mlflow.set_experiment(EXPERIMENT).experiment_id


def _quiet_store_logs() -> None:
    """MLflow's and alembic's INFO lines on creating / migrating the sqlite store, the
    input-example check and the artifact progress bars of log_model (stage logs show the
    stage's own progress only)."""
    import logging
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    # a server that went away mid-stage: a few short tries, not MLflow's 7 retries of 120 s
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR", "1")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "20")
    for name in ("alembic", "alembic.runtime.migration", "mlflow.store.db", "mlflow.pyfunc"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # its database errors come back as the stage's one line; not as a logged traceback too
    logging.getLogger("mlflow.store.db.utils").setLevel(logging.CRITICAL)


def log_sweep_point(study: str, experiment: str, rev: str | None, params: Mapping[str, Any],
                    metrics: Mapping[str, Any]) -> bool:
    """One MLflow run per finished sweep experiment (tag ``stage = sweep``): all its
    params flattened and the study's metrics, so that the UI's compare view has every
    point even when the DVC run-cache restored a stage instead of running it.  Logged
    once per (experiment, commit); returns whether a run was written."""
    if os.environ.get("LFO_TRACKING", "1") == "0":
        return False
    probe()
    import mlflow
    _, exp_id = _open_store(mlflow)
    key = f"{experiment}@{rev or 'unknown'}"
    if mlflow.search_runs([exp_id], f"tags.sweep_point = '{key}'", output_format="list"):
        return False
    with mlflow.start_run(run_name=f"sweep@{experiment}", tags={"stage": "sweep", "study": study, "dvc_exp": experiment,
                                                     "dvc_rev": rev or "unknown", "sweep_point": key}):
        items = list(params_flat(params).items())
        for i in range(0, len(items), 100):  # mlflow's batch limit
            mlflow.log_params(dict(items[i:i + 100]))
        mlflow.log_metrics(numeric(metrics))
    return True


@contextlib.contextmanager
def stage_run(stage: str, params: Mapping[str, Any], params_path: str | Path = catalog.PARAMS) -> Iterator[Any]:
    """An MLflow run for one stage execution, with ``params`` logged flattened.

    The run is kept by a tracking agent: a child process (``python -m lfo.pipeline.tracking``)
    started here, which imports MLflow, opens the store and starts the run while the stage
    computes (about 4 s of imports and store set-up that the stage no longer waits for), then
    does what the stage's tracker asks, in order, and ends the run when the stage leaves this
    block: FINISHED, or FAILED when the block raised.  The stage process itself never imports
    MLflow, so nothing but its own threads runs when it forks its workers.  The store is
    probed first (:func:`probe`: a few seconds at most, before any work); a failure of the
    agent later (a write it cannot do: a full disk, a server gone) is raised here, at the
    block's end, as one :class:`~lfo.errors.LfoError` naming the tracking URI, the stage's
    outputs being whole by then.  The agent has :data:`END_TIMEOUT` seconds to finish."""
    if os.environ.get("LFO_TRACKING", "1") == "0":
        yield _Off()
        return
    probe()  # a store that cannot take the run: said now, before the stage computes
    agent = _Agent(stage, params_flat(params), str(params_path))
    try:
        yield agent
    except BaseException:
        agent.end("FAILED", raise_error=False)  # the stage's own error is the one to see
        raise
    agent.end("FINISHED")


#: the stage's ends of its agents' pipes (file descriptors)
_AGENT_PIPES: list[int] = []


def _release_agent_pipes() -> None:
    """In a process forked from the stage (a pool worker): close the stage's ends of the
    agents' pipes, which the child never uses.  A worker holding the write end of the
    agent's stdin would keep the agent waiting after the stage itself was killed."""
    for fd in _AGENT_PIPES:
        try:
            os.close(fd)
        except OSError:
            pass
    _AGENT_PIPES.clear()


os.register_at_fork(after_in_child=_release_agent_pipes)


class _Agent:
    """The stage's side of the tracking agent: each call one JSON line on the agent's stdin."""

    on = True

    def __init__(self, stage: str, params: Mapping[str, str], params_path: str):
        import subprocess
        import sys
        self.uri, self.stage = tracking_uri(), stage
        self.proc = subprocess.Popen([sys.executable, "-m", __name__], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, encoding="utf-8")
        self._fds = [self.proc.stdin.fileno(), self.proc.stdout.fileno()]
        _AGENT_PIPES.extend(self._fds)
        self._send({"stage": stage, "params": dict(params), "params_path": params_path})

    def _send(self, message: Mapping[str, Any]) -> None:
        import json
        try:
            self.proc.stdin.write(json.dumps(message) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, ValueError):  # the agent ended early: end() reports why
            pass

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        self._send({"op": "log_metrics", "metrics": numeric(metrics), "step": step})

    def log_artifact(self, path: str | Path) -> None:
        self._send({"op": "log_artifact", "path": str(Path(path).resolve())})

    def log_pyfunc(self, name: str, code: str | Path, artifacts: Mapping[str, str], inputs, outputs,
                   example, pip_requirements, code_paths=()) -> None:
        """See :meth:`_Run.log_pyfunc`; ``example`` a DataFrame of floats."""
        self._send({"op": "log_pyfunc", "name": name, "code": str(Path(code).resolve()),
                    "artifacts": {k: str(Path(v).resolve()) for k, v in artifacts.items()},
                    "inputs": [list(x) for x in inputs], "outputs": [list(x) for x in outputs],
                    "example": {"columns": list(example.columns), "data": example.to_numpy().tolist()},
                    "pip_requirements": list(pip_requirements),
                    "code_paths": [str(Path(p).resolve()) for p in code_paths]})

    def end(self, status: str, raise_error: bool = True) -> None:
        for fd in self._fds:
            if fd in _AGENT_PIPES:
                _AGENT_PIPES.remove(fd)
        self._send({"op": "end", "status": status})
        try:
            self.proc.stdin.close()
        except (BrokenPipeError, ValueError):
            pass
        reply = self._reply(END_TIMEOUT)
        code = self.proc.wait()
        if (code != 0 or reply != "ok") and raise_error:
            from ..errors import LfoError
            raise LfoError(f"MLflow tracking at {self.uri}: {reply or f'the tracking agent exited with {code}'} "
                           f"(the stage's outputs are whole: `dvc commit -f {self.stage}` records them without "
                           f"recomputing) {OFF_HINT}")


    def _reply(self, timeout: float) -> str:
        """The agent's last word, or after ``timeout`` seconds a note that it had none (and
        the agent killed: a store that stopped answering must not hang the stage)."""
        import select
        import time
        fd, chunks, deadline = self.proc.stdout.fileno(), [], time.monotonic() + timeout
        while True:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                self.proc.kill()
                return f"the tracking agent did not finish within {timeout:g} s (killed)"
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                return b"".join(chunks).decode("utf-8", "replace").strip()
            chunks.append(chunk)


def _lines_from_stage(fd: int, stage_pid: int) -> Iterator[str]:
    """The lines the stage writes on ``fd``, until it closes it or is gone (the agent's
    parent is no longer ``stage_pid``: killed, whoever still holds the pipe)."""
    import select
    buf = b""
    while True:
        ready, _, _ = select.select([fd], [], [], 1.0)
        if not ready:
            if os.getppid() != stage_pid:
                return
            continue
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            return
        buf += chunk
        *done, buf = buf.split(b"\n")
        for line in done:
            yield line.decode("utf-8")


def _store_error(exc: BaseException) -> str:
    """One line for what went wrong in the store; a sqlite store that could not be written
    (SQLite says only "disk I/O error" or "disk is full") named with the errno that explains
    it: the disk's free space, the file-size limit (:func:`_no_room`, the probe's own check)."""
    line = f"{type(exc).__name__}: {exc}".splitlines()[0]
    db = sqlite_path(tracking_uri())
    text = str(exc)
    if db is None or not ("disk I/O error" in text or "disk is full" in text):
        return line
    why = (_no_room(db, db.parent) if db.parent.exists() else None) or "SQLite could not write it"
    return f"{db}: {why} ({line}); free space (or raise the limit) and re-run"


def _agent_main() -> int:
    """The tracking agent (see :func:`stage_run`): the first line on stdin names the run, each
    further line is one tracker call; prints ``ok`` or the one-line error on its stdout when
    stdin ends.  Stops (SIGINT, SIGTERM) are the stage's to handle: the agent ignores them and
    ends the run when the stage says so, or as KILLED when the stage vanished without a word."""
    import json
    import signal
    import sys
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    reply = os.dup(1)  # the stage's pipe: one line, ok or the error, when the work is done
    os.dup2(2, 1)  # MLflow's own prints ("Registered model ...") go with the stage's log
    sys.stdout = sys.stderr
    status, error = "KILLED", None
    lines = _lines_from_stage(sys.stdin.fileno(), os.getppid())
    try:
        spec = json.loads(next(lines))
        import mlflow
        root, _ = _open_store(mlflow)
        tags = {"stage": spec["stage"], "git_commit": git_commit(root),
                "pipeline": pipeline_id(root, root / Path(spec["params_path"]).name)}
        for env, tag in (("DVC_EXP_NAME", "dvc_exp"), ("DVC_EXP_BASELINE_REV", "dvc_baseline")):
            if os.environ.get(env):
                tags[tag] = os.environ[env]
        tags["experiment"] = experiment_label(root)
        mlflow.start_run(run_name=f"{spec['stage']}@{tags['experiment']}", tags=tags)
        items = list(spec["params"].items())
        for i in range(0, len(items), 100):  # mlflow's batch limit
            mlflow.log_params(dict(items[i:i + 100]))
        run = _Run(mlflow, {k: tags[k] for k in ("stage", "experiment", "git_commit", "pipeline", "dvc_exp")
                            if k in tags})
        for line in lines:
            cmd = json.loads(line)
            op = cmd.pop("op")
            if op == "end":
                status = cmd["status"]
                break
            if op == "log_metrics":
                mlflow.log_metrics(cmd["metrics"], step=cmd["step"])
            elif op == "log_artifact":
                run.log_artifact(cmd["path"])
            elif op == "log_pyfunc":
                import pandas as pd
                ex = cmd.pop("example")
                run.log_pyfunc(example=pd.DataFrame(ex["data"], columns=ex["columns"], dtype="float64"), **cmd)
    except Exception as exc:  # noqa: BLE001 - reported to the stage, which raises it
        status, error = "FAILED", _store_error(exc)
    finally:
        if "mlflow" in sys.modules and sys.modules["mlflow"].active_run() is not None:
            try:
                sys.modules["mlflow"].end_run(status)
            except Exception as exc:  # noqa: BLE001
                error = error or _store_error(exc)
        for _ in lines:  # whatever the stage still sends
            pass
    try:
        os.write(reply, ("ok\n" if error is None else error + "\n").encode("utf-8"))
    except BrokenPipeError:  # the stage is gone (killed): nobody to tell
        pass
    return 0 if error is None else 1


if __name__ == "__main__":
    # the run is ended and the reply sent: leave without the interpreter's teardown of
    # MLflow's modules (~0.5 s the stage would wait for)
    import sys
    code = _agent_main()
    sys.stderr.flush()
    os._exit(code)
