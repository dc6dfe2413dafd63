"""Run one job per sample over worker processes with a progress bar; results come back in input order."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

from tqdm import tqdm

Item = TypeVar("Item")
Result = TypeVar("Result")


def _init_worker() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core; OpenCV's own threads would oversubscribe


def default_workers() -> int:
    return max(1, min(len(os.sched_getaffinity(0)), 8))


def run_parallel(
    job: Callable[[Item], Result],
    items: Sequence[Item],
    workers: int,
    description: str,
    progress: bool = True,
) -> Iterator[Result]:
    """Yield ``job(item)`` for every item, in order. ``job`` must be picklable (module-level)."""
    bar = tqdm(total=len(items), desc=description, unit="sample", disable=not progress, dynamic_ncols=True)
    try:
        if workers <= 1 or len(items) <= 1:
            _init_worker()
            for item in items:
                yield job(item)
                bar.update()
            return
        context = multiprocessing.get_context("spawn")  # fork after OpenCV/torch threads can deadlock
        chunk = max(1, min(16, len(items) // (workers * 8)))
        with context.Pool(workers, initializer=_init_worker) as pool:
            for result in pool.imap(job, items, chunksize=chunk):
                yield result
                bar.update()
    finally:
        bar.close()
