"""model.spare: side work runs on a free spare worker, in the caller when none is free, and never waits on a queue."""

from __future__ import annotations

import threading

import pytest

from model.spare import SpareCores, beside


def where() -> str:
    return threading.current_thread().name


def test_without_a_pool_the_work_runs_in_the_caller_when_asked_for() -> None:
    job = beside(None, where)
    assert job.result() == threading.current_thread().name


def started_then(started: threading.Event, work):
    def run(*args):
        started.set()
        return work(*args)

    return run


def test_a_free_spare_worker_does_the_work() -> None:
    spare, started = SpareCores(1), threading.Event()
    try:
        job = beside(spare, started_then(started, where))
        assert started.wait(10)  # taken up: result() now waits for it rather than taking it back
        assert job.result().startswith("fishdreamer-spare")
    finally:
        spare.close()


def test_a_busy_spare_worker_is_not_waited_for() -> None:
    spare, started, release = SpareCores(1), threading.Event(), threading.Event()
    try:
        blocker = beside(spare, started_then(started, release.wait), 30)
        assert started.wait(10)  # the only spare worker is taken
        job = beside(spare, where)
        assert job.result() == threading.current_thread().name  # taken back from the queue, run here at once
        release.set()
        assert blocker.result() is True
    finally:
        release.set()
        spare.close()


def test_a_closed_pool_still_answers() -> None:
    spare = SpareCores(1)
    spare.close()
    assert beside(spare, lambda: 7).result() == 7


def test_errors_reach_the_caller() -> None:
    spare = SpareCores(1)
    try:
        with pytest.raises(ZeroDivisionError):
            beside(spare, lambda: 1 / 0).result()
    finally:
        spare.close()


def test_no_spare_workers_is_refused() -> None:
    with pytest.raises(ValueError, match="≥ 1"):
        SpareCores(0)
