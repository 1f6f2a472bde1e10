"""Mission-sharded parallel map: the one place that runs work in worker processes.

Results come back in input order whatever the number of workers, and each task
seeds itself from its mission index, so outputs do not depend on ``workers``.
"""
from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterable, Iterator, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def imap_ordered(fn: Callable[[T], R], items: Iterable[T], workers: int | None = None,
                 desc: str | None = None, unit: str = "mission") -> Iterator[R]:
    """Yield ``fn(item)`` for each item, in order, computed by ``workers`` processes
    (0 or 1: in this process), with a progress bar on stderr."""
    items = list(items)
    workers = default_workers() if workers is None else workers
    bar = tqdm(total=len(items), desc=desc, unit=unit, disable=desc is None, leave=False)
    try:
        if workers <= 1 or len(items) <= 1:
            for it in items:
                yield fn(it)
                bar.update()
            return
        with ProcessPoolExecutor(max_workers=min(workers, len(items))) as ex:
            for res in ex.map(fn, items):
                yield res
                bar.update()
    finally:
        bar.close()
