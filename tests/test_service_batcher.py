"""The batching core on its own: batch closing, own results, drops before inference, bounded queue."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest

from service.core.batcher import Batcher, BatcherClosedError, DeadlineExceededError, QueueFullError
from tests.service_support import load_predictor


class RecordingRuntime:
    """Wraps a real ``run_batch`` and records each batch; ``gate`` can hold the worker busy."""

    def __init__(self, run_batch) -> None:
        self.run_batch_inner = run_batch
        self.batches: list[np.ndarray] = []
        self.gate = threading.Event()
        self.gate.set()
        self.started = threading.Event()

    def __call__(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.started.set()
        self.gate.wait(timeout=30)
        self.batches.append(batch.copy())
        return self.run_batch_inner(batch)


@pytest.fixture(scope="module")
def predictor(compact_weights):
    return load_predictor(compact_weights)


@pytest.fixture
def runtime(predictor) -> RecordingRuntime:
    return RecordingRuntime(predictor.run_batch)


@pytest.fixture
def frames(predictor) -> list[np.ndarray]:
    size = predictor.spec.input_size
    rng = np.random.default_rng(5)
    return [rng.random((3, size, size), dtype=np.float32) for _ in range(6)]


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, timeout=120))


def test_each_frame_gets_its_own_result_and_batches_form(runtime, frames, predictor):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=4, max_delay_s=0.2, max_queue=16)
        batcher.start()
        results = await asyncio.gather(*(batcher.submit(f) for f in frames))
        await batcher.close()
        return results

    results = run(scenario())
    assert [len(b) for b in runtime.batches] == [4, 2]
    for frame, result in zip(frames, results, strict=True):
        alone_image, alone_logits = predictor.run_batch(frame[None])
        np.testing.assert_allclose(result.image, alone_image[0], atol=1e-3)
        np.testing.assert_allclose(result.logits, alone_logits[0], atol=1e-3)
    assert [r.batch_size for r in results] == [4, 4, 4, 4, 2, 2]
    assert not np.allclose(results[0].image, results[1].image)


@pytest.mark.parametrize("warmup_batches", [0, 2])
def test_warm_up_runs_every_batch_size_once_then_full_batches(runtime, frames, warmup_batches):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=3, max_delay_s=0.0, max_queue=16)
        batcher.start()
        await batcher.warm_up(frames[0], warmup_batches)
        await batcher.close()

    run(scenario())
    # a runtime that compiles each batch shape on first use has compiled them all before serving
    assert [len(b) for b in runtime.batches] == ([1, 2, 3, 3] if warmup_batches else [])


def test_a_lone_frame_runs_after_the_max_delay(runtime, frames):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=8, max_delay_s=0.05, max_queue=16)
        batcher.start()
        result = await batcher.submit(frames[0])
        await batcher.close()
        return result

    result = run(scenario())
    assert result.batch_size == 1
    assert 0.04 <= result.queue_wait_s < 5


# --- wait="arriving": a batch waits only for frames that are on their way --------------------------
def test_with_nothing_on_its_way_a_lone_frame_does_not_wait_out_the_delay(runtime, frames):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=8, max_delay_s=60.0, max_queue=16, wait="arriving")
        batcher.start()
        result = await asyncio.wait_for(batcher.submit(frames[0]), 30)  # a 60 s wait would time out
        await batcher.close()
        return result

    result = run(scenario())
    assert result.batch_size == 1 and result.queue_wait_s < 30


def test_a_batch_waits_for_a_frame_that_is_being_decoded(runtime, frames):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=2, max_delay_s=60.0, max_queue=16, wait="arriving")
        batcher.start()
        with batcher.arriving():  # the second frame is still being decoded
            first = asyncio.create_task(batcher.submit(frames[0]))
            await asyncio.sleep(0.3)
            waited = not first.done() and not runtime.batches
        second = await batcher.submit(frames[1])  # submitted as it stops arriving, like the pipeline does
        results = [await first, second]
        await batcher.close()
        return waited, results

    waited, results = run(scenario())
    assert waited, "the first frame went to the model without the one on its way"
    assert [r.batch_size for r in results] == [2, 2] and [len(b) for b in runtime.batches] == [2]


def test_a_frame_that_fails_on_its_way_stops_the_wait_for_it(runtime, frames):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=2, max_delay_s=60.0, max_queue=16, wait="arriving")
        batcher.start()
        with pytest.raises(ValueError), batcher.arriving():  # e.g. its image did not decode
            first = asyncio.create_task(batcher.submit(frames[0]))
            await asyncio.sleep(0.1)
            raise ValueError("undecodable")
        result = await asyncio.wait_for(first, 30)
        await batcher.close()
        return result

    assert run(scenario()).batch_size == 1


def test_an_unknown_wait_rule_is_refused():
    with pytest.raises(ValueError, match="'arriving' or 'delay'"):
        Batcher(lambda batch: batch, max_batch_size=1, max_delay_s=0, max_queue=1, wait="sometimes")


def test_cancelled_and_expired_frames_never_reach_the_model(runtime, frames):
    drops: list[str] = []

    async def scenario():
        batcher = Batcher(runtime, max_batch_size=1, max_delay_s=0.0, max_queue=16, on_drop=drops.append)
        batcher.start()
        runtime.gate.clear()  # hold the worker on the first frame
        first = asyncio.create_task(batcher.submit(frames[0]))
        await asyncio.to_thread(runtime.started.wait, 10)
        loop = asyncio.get_running_loop()
        left = asyncio.create_task(batcher.submit(frames[1]))
        late = asyncio.create_task(batcher.submit(frames[2], deadline=loop.time() + 0.05))
        kept = asyncio.create_task(batcher.submit(frames[3]))
        await asyncio.sleep(0.1)
        assert late.done()  # answered at its deadline, while the worker is still busy
        left.cancel()
        runtime.gate.set()
        await first
        with pytest.raises(DeadlineExceededError):
            await late
        await kept
        await batcher.close()

    run(scenario())
    assert sorted(drops) == ["cancelled", "deadline"]  # each frame counted under its own reason
    ran = [b[0] for b in runtime.batches]
    assert len(ran) == 2
    np.testing.assert_array_equal(ran[0], frames[0])
    np.testing.assert_array_equal(ran[1], frames[3])


def test_a_full_queue_rejects_at_once_and_keeps_serving(runtime, frames):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=1, max_delay_s=0.0, max_queue=2)
        batcher.start()
        runtime.gate.clear()
        busy = asyncio.create_task(batcher.submit(frames[0]))
        await asyncio.to_thread(runtime.started.wait, 10)
        queued = [asyncio.create_task(batcher.submit(f)) for f in frames[1:3]]
        await asyncio.sleep(0)
        with pytest.raises(QueueFullError) as rejected:
            await batcher.submit(frames[3])
        runtime.gate.set()
        done = await asyncio.gather(busy, *queued)
        after = await batcher.submit(frames[4])  # still serving
        await batcher.close()
        return rejected.value, done, after

    rejected, done, after = run(scenario())
    assert rejected.retry_after_s >= 1
    assert len(done) == 3 and after.batch_size == 1


def test_close_finishes_queued_frames_then_refuses(runtime, frames):
    async def scenario():
        batcher = Batcher(runtime, max_batch_size=2, max_delay_s=1.0, max_queue=16)
        batcher.start()
        queued = [asyncio.create_task(batcher.submit(f)) for f in frames[:3]]
        await asyncio.sleep(0)
        await batcher.close()
        results = await asyncio.gather(*queued)
        with pytest.raises(BatcherClosedError):
            await batcher.submit(frames[0])
        return results

    results = run(scenario())
    assert len(results) == 3
    assert sum(len(b) for b in runtime.batches) == 3
