"""Side work on a spare core when one is free, else in the caller: a request's independent parts overlap at low load.

At concurrency 1 the cores sit idle around the model call while one thread fills, mixes and encodes the frame;
``beside`` hands an independent part (the classical fill, the label PNGs) to a spare worker and the caller
takes the result when it needs it. A part no spare worker has started by then is taken back and run in the
caller, so no thread ever waits on a queue: under load it costs one submit and one cancel.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any


class SpareCores:
    """A small pool for side work; ``workers`` is how many cores a request may borrow beside its own thread."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"spare workers must be ≥ 1, got {workers}")
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="fishdreamer-spare")

    def submit(self, work: Callable[..., Any], *args: Any) -> Future | None:
        try:
            return self._pool.submit(work, *args)
        except RuntimeError:  # shut down: the caller does the work itself
            return None

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class SideJob:
    """One part of a request's work, maybe running on a spare core; ``result()`` always returns its value."""

    def __init__(self, future: Future | None, work: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self._future, self._work, self._args = future, work, args

    def result(self) -> Any:
        if self._future is None or self._future.cancel():  # nobody took it up: do it here, wait for no queue
            return self._work(*self._args)
        return self._future.result()


def beside(spare: SpareCores | None, work: Callable[..., Any], *args: Any) -> SideJob:
    """``work(*args)`` started on ``spare`` if there is one (else run when its result is asked for)."""
    return SideJob(None if spare is None else spare.submit(work, *args), work, args)
