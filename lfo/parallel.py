"""Mission-sharded parallel map: the one place that runs work in other processes.

Stages hand pure tasks (a mission, a batch of missions) to an executor and get the
results back in input order, whatever ran them: so outputs do not depend on the
executor or the number of workers.  The executor is

* this process, for ``workers <= 1`` (or a single task);
* a local :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes
  (the default: all cores);
* a Dask cluster when ``$LFO_DASK_SCHEDULER`` names a scheduler address
  (``tcp://host:8786``): ``dask.distributed.Client(address).get_executor()``, which
  speaks concurrent.futures.  Needs the optional extra: ``pip install '.[dask]'``.
  Tasks carry their inputs and return their outputs (no shared disk needed); the
  stage process writes every file.

At most ``window`` tasks are in flight (default: twice the workers), so a stage holds
a bounded number of results however many missions it runs.
"""
from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Callable, Iterable, Iterator, TypeVar

from tqdm import tqdm

from .errors import LfoError
from .io.atomic import raise_if_stopped, uninterrupted
from .io.files import point_at_null

T = TypeVar("T")
R = TypeVar("R")

#: environment variable naming a Dask scheduler address
SCHEDULER_ENV = "LFO_DASK_SCHEDULER"


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


@contextlib.contextmanager
def executor(workers: int | None = None) -> Iterator[tuple[Executor | None, int]]:
    """(executor, worker count) for the current environment; ``None`` means: run here."""
    address = os.environ.get(SCHEDULER_ENV, "").strip()
    if address:
        try:
            from dask.distributed import Client
        except ImportError as exc:
            raise LfoError(f"${SCHEDULER_ENV}={address} needs dask.distributed: "
                               "pip install 'lfo[dask]' (or '.[dask]' in the repository)") from exc
        try:
            client = Client(address, set_as_default=False, timeout="20s")
        except OSError as exc:
            raise LfoError(f"${SCHEDULER_ENV}={address}: cannot reach the Dask scheduler ({exc})") from exc
        with client:
            n = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
            yield client.get_executor(pure=False), n
        return
    workers = default_workers() if workers is None else workers
    if workers <= 1:
        yield None, 1
        return
    # fork, whatever the platform's default (forkserver from Python 3.14 on Linux): the workers
    # inherit the compiled kernels and the at-fork hooks, and their parent is the stage
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"),
                             initializer=_worker_signals, initargs=(os.getpid(),))
    try:
        yield ex, workers
    except BaseException:  # a failed task, a stopped stage: end the tasks in flight now
        _end_pool(ex)
        raise
    else:
        ex.shutdown(wait=True)


def _end_pool(ex: ProcessPoolExecutor) -> None:
    """End a pool whose tasks are no longer wanted, now.

    Kill the workers, then shut down waiting: the pool's manager thread sees its workers
    gone, fails what is pending and ends, and is joined here.  (Python 3.11's
    shutdown(wait=False) left that thread running into the interpreter's exit hook, which
    raced it: "Bad file descriptor", or a hang, under load.)  SIGKILL, not SIGTERM: a worker
    forked just before the stop still runs the stage's handler until its initializer
    replaces it, and that handler ignores a second stop (measured: an orphan worker holding
    the stage's pipes open).  Workers hold nothing to save: the stage process writes every
    file.

    A worker killed while it was sending a result leaves half a message in the result pipe;
    the manager thread, reading it, would wait for the rest forever (and the stage with it,
    in the join: the Ctrl-C hang).  So if the thread has not ended a second after the kill,
    :func:`_unblock_manager` ends its read."""
    procs = list((getattr(ex, "_processes", None) or {}).values())
    for proc in procs:
        proc.kill()
    for proc in procs:
        proc.join(timeout=5)
    manager = getattr(ex, "_executor_manager_thread", None)
    if manager is not None:
        manager.join(timeout=1.0)
        if manager.is_alive():
            _unblock_manager(ex)
    ex.shutdown(wait=True, cancel_futures=True)


def _unblock_manager(ex: ProcessPoolExecutor) -> None:
    """End the manager thread's read of a half-sent result (its workers are dead): the read
    end of the result pipe becomes /dev/null, and one byte written into the pipe returns
    the read under way; the thread's next read meets end of file, it fails the pool as
    broken and ends.  (CPython's private attributes; where they are missing, nothing.)"""
    queue = getattr(ex, "_result_queue", None)
    reader, writer = getattr(queue, "_reader", None), getattr(queue, "_writer", None)
    if reader is None or writer is None or reader.closed or writer.closed:
        return
    point_at_null(reader.fileno())
    try:
        os.set_blocking(writer.fileno(), False)
        os.write(writer.fileno(), b"\0")
    except OSError:  # no read under way (the pipe's read end is gone): nothing to return
        pass


def _result(future: Future) -> R:
    """``future.result()`` in short waits: a signal that the kernel hands to another
    thread of this process runs its Python handler only when the main thread wakes."""
    while True:
        raise_if_stopped()  # a stop lost inside a callback (see lfo.io.atomic) ends the wait
        try:
            return future.result(timeout=0.1)
        except FutureTimeout:
            continue


def _worker_signals(parent: int) -> None:
    """In a pool worker: SIGTERM ends it (a stopping stage process kills it outright);
    SIGINT, which a terminal sends to the whole group, is the stage process's to handle;
    and it ends with its stage process, however that ended (:func:`_end_with`)."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _end_with(parent)


#: Linux's prctl option: the signal a process gets when its parent ends
_PR_SET_PDEATHSIG = 1


def _end_with(parent: int) -> None:
    """End this process when process ``parent`` (its parent) ends, SIGKILL included: on
    Linux the kernel sends it SIGKILL then (``PR_SET_PDEATHSIG``); elsewhere a daemon
    thread looks every half second.  A parent already gone (it died between the fork and
    this call) ends it now.  Without this a killed stage's workers live on as orphans,
    holding memory and cores."""
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:
        os._exit(1)
    if not armed:
        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, name="lfo-parent-watch", daemon=True).start()


#: most missions the engine steps in one batch (a batch's records and MCAP bytes are held together)
MAX_BATCH = 32
#: ... on a Dask cluster, whose size is not known here: smaller batches, more tasks to spread
DASK_BATCH = 8


def batches(items: list[T], workers: int | None = None, max_size: int = MAX_BATCH) -> list[list[T]]:
    """``items`` in contiguous batches, as few as a multiple of the workers allows with none
    larger than ``max_size`` (``DASK_BATCH`` on a Dask cluster), sizes as equal as possible.
    The mission engine's results do not depend on the batch a mission runs in (tested), so
    neither do the outputs."""
    workers = default_workers() if workers is None else max(1, workers)
    if os.environ.get(SCHEDULER_ENV, "").strip():
        max_size = min(max_size, DASK_BATCH)
    n = workers * -(-(-(-len(items) // max_size)) // workers)
    n = min(len(items), n) if items else 0
    bounds = [round(i * len(items) / n) for i in range(n + 1)] if n else [0]
    return [list(items[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


def imap_ordered(fn: Callable[[T], R], items: Iterable[T], workers: int | None = None,
                 desc: str | None = None, unit: str = "mission", window: int | None = None,
                 total: int | None = None, size: Callable[[T], int] | None = None) -> Iterator[R]:
    """Yield ``fn(item)`` for each item, in order, with at most ``window`` tasks in
    flight, and a progress bar on stderr.  ``items`` is consumed lazily (a generator
    keeps the inputs out of memory too); ``total`` sizes the bar when it has no len().
    ``size(item)``: how many units an item is (a batch of missions: its missions); the bar
    counts units."""
    items = list(items) if size is not None else items
    total = (sum(size(it) for it in items) if size is not None else len(items)) if hasattr(items, "__len__") else total
    single = (len(items) <= 1) if hasattr(items, "__len__") else (total is not None and total <= 1)
    step = size or (lambda it: 1)
    bar = tqdm(total=total, desc=desc, unit=unit, disable=desc is None, leave=False)
    try:
        with contextlib.nullcontext((None, 1)) if single else executor(workers) as (ex, n):
            if ex is None:
                for it in items:
                    raise_if_stopped()
                    yield fn(it)
                    bar.update(step(it))
                return
            limit = max(1, window or 2 * n)
            todo, pending = iter(items), deque()

            def fill() -> None:
                for it in todo:
                    # a stop held while submit forks the pool's workers: one forked but not
                    # yet recorded by the pool would outlive the stage (it holds the pipes)
                    with uninterrupted():
                        pending.append((ex.submit(fn, it), step(it)))
                    if len(pending) >= limit:
                        return

            fill()
            while pending:
                future, units = pending.popleft()
                res = _result(future)
                fill()
                yield res
                bar.update(units)
    finally:
        bar.close()
