"""The one batching core: a bounded queue of frames, closed into batches, run on one worker thread.

HTTP and gRPC both call :meth:`Batcher.submit`. A batch closes when it holds ``max_batch_size``
live frames or when its first frame has waited ``max_delay_s`` — or, with ``wait="arriving"``, as
soon as no other frame is on its way (:meth:`Batcher.arriving`: being decoded), since waiting then
only adds latency. Frames whose caller went away (the awaiting task was cancelled) or whose
deadline passed are dropped before inference. A full queue rejects at once instead of growing
memory. Everything except the model call runs on the event loop, so no locks are needed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

log = logging.getLogger(__name__)

RunBatch = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class BatcherError(Exception):
    """Base class of the reasons a frame got no inference result."""


class QueueFullError(BatcherError):
    def __init__(self, depth: int, retry_after_s: float, message: str | None = None) -> None:
        super().__init__(
            message or f"the inference queue is full ({depth} frames waiting); retry in {retry_after_s:.0f} s"
        )
        self.retry_after_s = retry_after_s


class DeadlineExceededError(BatcherError):
    """The frame's deadline passed before it reached the model."""


class BatcherClosedError(BatcherError):
    """The batcher is shutting down and takes no new frames."""


class InferenceError(BatcherError):
    """The runtime raised while running a batch (a bug or a broken device, not the caller's fault)."""


@dataclass(frozen=True)
class InferenceResult:
    """One frame's share of a batch's output."""

    image: np.ndarray  # float32 [3, S, S], raw network output
    logits: np.ndarray  # float32 [C, S, S]
    batch_size: int  # live frames in the batch this frame ran in
    queue_wait_s: float  # enqueue → batch start
    inference_s: float  # the model call for the whole batch


@dataclass
class _Pending:
    model_input: np.ndarray
    future: asyncio.Future[InferenceResult]
    enqueued_at: float  # loop.time()
    deadline: float | None  # loop.time() after which the result is useless
    expired: bool = False  # the deadline timer answered the caller
    link: Any = None  # the request's trace span context: the batch span links it

    def expire(self) -> None:
        """At the deadline, queued or mid-batch: answer the caller now; a late result is discarded."""
        if not self.future.done():
            self.expired = True
            self.future.set_exception(
                DeadlineExceededError(
                    "no inference result before the request deadline (queued behind others, or the model is "
                    "overloaded or stuck); retry later"
                )
            )

    def drop_reason(self, now: float) -> str | None:
        """Why the frame must not reach the model (its caller is told), or None to run it."""
        if self.future.done():  # the deadline timer fired, or the caller went away
            return "deadline" if self.expired else "cancelled"
        if self.deadline is not None and now >= self.deadline:
            self.expire()
            return "deadline"
        return None


BatchObserver = Callable[[int, float], None]  # (batch_size, inference_s)
DropObserver = Callable[[str], None]  # reason: "cancelled" | "deadline"


class Batcher:
    """Bounded queue + batch former + single inference worker, shared by every front end."""

    def __init__(
        self,
        run_batch: RunBatch,
        *,
        max_batch_size: int,
        max_delay_s: float,
        max_queue: int,
        on_batch: BatchObserver | None = None,
        on_drop: DropObserver | None = None,
        wait: Literal["arriving", "delay"] = "delay",
    ) -> None:
        if max_batch_size < 1 or max_queue < 1 or max_delay_s < 0:
            raise ValueError("max_batch_size and max_queue must be ≥ 1, max_delay_s ≥ 0")
        if wait not in ("arriving", "delay"):
            raise ValueError(f"wait must be 'arriving' or 'delay', not {wait!r}")
        self._run_batch = run_batch
        self.max_batch_size = max_batch_size
        self.max_delay_s = max_delay_s
        self.max_queue = max_queue
        self._on_batch = on_batch
        self._on_drop = on_drop
        self._pending: deque[_Pending] = deque()
        self._wait_only_for_arrivals = wait == "arriving"
        self._arriving = 0  # frames on their way here (see ``arriving``)
        self._arrived: asyncio.Event | None = None
        self._worker: asyncio.Task[None] | None = None
        # One thread per model instance: batches run one after another, never concurrently.
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fishdreamer-infer")
        self._closing = False
        self._last_batch_s = 0.0
        self._batch_started: float | None = None  # loop.time() when the running batch began
        # (links, perf_counter start, inference_s, batch size) per batch with a traced frame (service.core.tracing)
        self.on_batch_links: Callable[[list[Any], float, float, int], None] | None = None

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the batch former on the running event loop."""
        if self._worker is not None:
            raise RuntimeError("Batcher.start() called twice")
        self._arrived = asyncio.Event()
        self._worker = asyncio.get_running_loop().create_task(self._form_batches(), name="fishdreamer-batcher")

    async def warm_up(self, sample_input: np.ndarray, batches: int) -> None:
        """Run every batch size once, then ``batches`` full-size batches, straight on the worker thread
        (before any request is accepted): a runtime may compile each batch size on first use."""
        sizes = [*range(1, self.max_batch_size), *[self.max_batch_size] * batches] if batches else []
        loop = asyncio.get_running_loop()
        for size in sizes:
            started = time.perf_counter()
            await loop.run_in_executor(self._executor, self._run_batch, np.stack([sample_input] * size))
            self._last_batch_s = time.perf_counter() - started
            log.info("warm-up batch of %d ran in %.1f ms", size, self._last_batch_s * 1000)

    async def close(self) -> None:
        """Finish every frame already queued, then stop the worker. New frames are refused."""
        self._closing = True
        if self._arrived is not None:
            self._arrived.set()
        if self._worker is not None:
            await self._worker
        await asyncio.to_thread(self._executor.shutdown, wait=True)  # off the loop: a caller may time it out

    # --- submitting ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def arriving(self) -> Iterator[None]:
        """Count one frame as on its way (decoding, preparing) until it is submitted or has failed.

        Call on the event loop. With ``wait="arriving"`` a batch waits out its delay only while such
        frames exist.
        """
        self._arriving += 1
        try:
            yield
        finally:
            self._arriving -= 1
            if self._arrived is not None:
                self._arrived.set()  # the batch former looks again: nothing more may be coming

    @property
    def queue_depth(self) -> int:
        return len(self._pending)

    async def submit(self, model_input: np.ndarray, deadline: float | None = None, link: Any = None) -> InferenceResult:
        """Queue one frame ``[3, S, S]`` and wait for its result.

        ``deadline`` is in ``loop.time()`` seconds: the caller gets ``DeadlineExceededError`` then, even
        while the frame's batch is still in the model. Cancelling the awaiting task drops the frame
        before inference. Raises ``QueueFullError`` at once when the queue is full.
        """
        if self._worker is None or self._arrived is None:
            raise RuntimeError("Batcher.start() was not called")
        if self._closing:
            raise BatcherClosedError("the server is shutting down")
        loop = asyncio.get_running_loop()
        now = loop.time()
        if len(self._pending) >= self.max_queue:
            self._prune(now)
            if len(self._pending) >= self.max_queue:
                raise QueueFullError(len(self._pending), self.retry_after_s())
        if deadline is not None and now >= deadline:
            raise DeadlineExceededError("the deadline passed before the frame was queued")
        pending = _Pending(model_input, loop.create_future(), now, deadline, link=link)
        pending.future.add_done_callback(self._on_frame_done)
        if deadline is not None:
            timer = loop.call_at(deadline, pending.expire)
            pending.future.add_done_callback(lambda _: timer.cancel())
        self._pending.append(pending)
        self._arrived.set()
        return await pending.future  # cancelling this await cancels the future: the worker skips it

    def _on_frame_done(self, future: asyncio.Future[InferenceResult]) -> None:
        if (future.cancelled() or future.exception() is not None) and self._arrived is not None:
            self._arrived.set()  # wake the batch former to prune it: the caller's queue slot comes free now

    @property
    def last_batch_s(self) -> float:
        """Seconds the latest batch (or warm-up batch) took in the model."""
        return self._last_batch_s

    def running_for_s(self) -> float:
        """How long the batch now in the model has been running (0 when none is)."""
        if self._batch_started is None:
            return 0.0
        return asyncio.get_running_loop().time() - self._batch_started

    def retry_after_s(self) -> float:
        """A hint for rejected callers: the time to work off the current queue, at least 1 s."""
        batches_ahead = -(-len(self._pending) // self.max_batch_size)
        return max(1.0, float(np.ceil(batches_ahead * self._last_batch_s)))

    # --- the worker ------------------------------------------------------------------------------
    def _prune(self, now: float) -> None:
        """Drop frames that must not reach the model, keeping the order of the rest."""
        kept: deque[_Pending] = deque()
        for pending in self._pending:
            reason = pending.drop_reason(now)
            if reason is None:
                kept.append(pending)
            elif self._on_drop is not None:
                self._on_drop(reason)
        self._pending = kept

    def _take_batch(self) -> list[_Pending]:
        loop = asyncio.get_running_loop()
        self._prune(loop.time())
        batch = []
        while self._pending and len(batch) < self.max_batch_size:
            batch.append(self._pending.popleft())
        return batch

    async def _wait_for_batch(self) -> list[_Pending]:
        """Wait until a batch closes (full, or its first frame's delay is spent); [] when closing."""
        assert self._arrived is not None
        loop = asyncio.get_running_loop()
        while True:
            self._prune(loop.time())
            if self._pending:
                break
            if self._closing:
                return []
            self._arrived.clear()
            await self._arrived.wait()
        close_at = self._pending[0].enqueued_at + self.max_delay_s
        while len(self._pending) < self.max_batch_size and not self._closing:
            if self._wait_only_for_arrivals and self._arriving == 0:
                break  # no frame is on its way: waiting out the delay would only add latency
            remaining = close_at - loop.time()
            if remaining <= 0:
                break
            self._arrived.clear()
            try:
                await asyncio.wait_for(self._arrived.wait(), remaining)
            except asyncio.TimeoutError:  # TimeoutError itself only from 3.11; we support 3.10
                break
            self._prune(loop.time())
        return self._take_batch()

    async def _form_batches(self) -> None:
        while True:
            batch = await self._wait_for_batch()
            if not batch:
                if self._closing and not self._pending:
                    return
                continue
            await self._run(batch)

    async def _run(self, batch: Sequence[_Pending]) -> None:
        loop = asyncio.get_running_loop()
        started_at = loop.time()
        started = time.perf_counter()
        self._batch_started = started_at
        try:
            images, logits = await loop.run_in_executor(
                self._executor, self._stack_and_run, [p.model_input for p in batch]
            )
        except Exception as exc:  # the runtime's failure belongs to every frame of the batch
            log.exception("inference failed for a batch of %d", len(batch))
            for pending in batch:
                if not pending.future.done():
                    pending.future.set_exception(InferenceError(f"inference failed: {exc}"))
            return
        finally:
            self._batch_started = None
        inference_s = time.perf_counter() - started
        self._last_batch_s = inference_s
        if self._on_batch is not None:
            self._on_batch(len(batch), inference_s)
        links = [pending.link for pending in batch if pending.link is not None]
        if links and self.on_batch_links is not None:
            self.on_batch_links(links, started, inference_s, len(batch))
        for index, pending in enumerate(batch):
            if pending.future.done():  # its caller left while the batch ran
                continue
            pending.future.set_result(
                InferenceResult(
                    image=images[index],
                    logits=logits[index],
                    batch_size=len(batch),
                    queue_wait_s=started_at - pending.enqueued_at,
                    inference_s=inference_s,
                )
            )

    def _stack_and_run(self, model_inputs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        # Stacking happens here, on the worker thread, to keep copies off the event loop.
        images, logits = self._run_batch(np.stack(model_inputs))
        if len(images) != len(model_inputs) or len(logits) != len(model_inputs):
            raise RuntimeError(f"runtime returned {len(images)} results for a batch of {len(model_inputs)}")
        return images, logits
