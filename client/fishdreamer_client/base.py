"""What both transports share: the call surface, retries within a deadline, and a bounded stream of frames."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterable, AsyncIterator, Awaitable, Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from fishdreamer_client.errors import DeadlineExceededError, FishDreamerError
from fishdreamer_client.images import ImageInput, encoded_image
from fishdreamer_client.options import CompleteOptions
from fishdreamer_client.results import Completion, Health, ModelInfo, StreamResult
from fishdreamer_client.retry import Retry

T = TypeVar("T")
DEFAULT_TIMEOUT_S = 60.0
RetryHook = Callable[[FishDreamerError, int, float], None]  # (error, retry number, delay s): e.g. a log line


@dataclass
class Frame:
    """One frame of a stream: the caller's id and the image (a path is read only when the frame is sent)."""

    frame_id: str
    image: ImageInput


FrameSource = Iterable["Frame | tuple[str, ImageInput]"] | AsyncIterable["Frame | tuple[str, ImageInput]"]


class AsyncClientBase:
    """The async surface; :class:`~fishdreamer_client.AsyncHttpClient` and ``AsyncGrpcClient`` implement it."""

    def __init__(self, *, api_key: str | None, timeout: float, retry: Retry, on_retry: RetryHook | None = None) -> None:
        self.api_key = api_key
        self.timeout = timeout
        self.retry = retry
        self.on_retry = on_retry

    # --- the surface ------------------------------------------------------------------------------
    async def complete(
        self, image: ImageInput, options: CompleteOptions | None = None, *, timeout: float | None = None, **kw: Any
    ) -> Completion:
        """Complete one frame; ``kw`` are :class:`CompleteOptions` fields (``fov_circle=``, ``include_confidence=``…).
        Full queues and warm-ups are retried per ``retry``; ``timeout`` bounds all tries together."""
        options = _options(options, kw)
        data = await asyncio.to_thread(encoded_image, image) if isinstance(image, (str, Path)) else encoded_image(image)
        return await self._retrying(lambda remaining: self._complete_once(data, options, remaining), timeout)

    async def model_info(self, *, timeout: float | None = None) -> ModelInfo:
        return await self._retrying(self._model_info_once, timeout)

    async def health(self, *, timeout: float | None = None) -> Health:
        """Liveness and readiness; a server that cannot be reached is ``Health(live=False, ready=False)``."""
        return await self._health(timeout or self.timeout)

    async def stream(
        self,
        frames: FrameSource,
        options: CompleteOptions | None = None,
        *,
        window: int = 8,
        **kw: Any,
    ) -> AsyncIterator[StreamResult]:
        """Complete many frames with at most ``window`` in flight; results come as they are ready (not in order).
        A frame the server refuses, or whose file cannot be read, is a result with ``error`` set; the stream goes
        on. A caller's mistake (an item that is no ``(frame_id, image)`` pair, an image of the wrong type, a
        frame source that raises) raises from here, with its own cause, and ends the stream."""
        if window < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        options = _options(options, kw)
        async for result in self._stream(_frames(frames), options, window):
            yield result

    async def close(self) -> None:
        raise NotImplementedError

    async def __aenter__(self: T) -> T:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # --- what a transport provides ----------------------------------------------------------------
    async def _complete_once(self, image: bytes, options: CompleteOptions, timeout: float) -> Completion:
        raise NotImplementedError

    async def _model_info_once(self, timeout: float) -> ModelInfo:
        raise NotImplementedError

    async def _health(self, timeout: float) -> Health:
        raise NotImplementedError

    async def _stream(
        self, frames: AsyncIterator[Frame], options: CompleteOptions, window: int
    ) -> AsyncIterator[StreamResult]:
        """A window of concurrent ``complete`` calls (HTTP); gRPC overrides this with one CompleteStream."""
        running: set[asyncio.Task[StreamResult]] = set()

        async def one(frame: Frame) -> StreamResult:
            started = time.perf_counter()
            attempts = 0

            async def attempt(remaining: float) -> Completion:
                nonlocal attempts, started
                attempts += 1
                started = time.perf_counter()
                return await self._complete_once(data, options, remaining)

            try:
                data = await asyncio.to_thread(encoded_image, frame.image)
                completion = await self._retrying(attempt, None)
            except (FishDreamerError, OSError) as exc:
                return StreamResult(frame.frame_id, None, exc, max(attempts, 1), _ms_since(started))
            return StreamResult(frame.frame_id, completion, None, attempts, _ms_since(started))

        try:
            async for frame in frames:
                if len(running) >= window:
                    finished, _ = await asyncio.wait(running, return_when=asyncio.FIRST_COMPLETED)
                    for task in finished:
                        running.discard(task)
                        yield task.result()
                running.add(asyncio.create_task(one(frame)))
            while running:
                finished, _ = await asyncio.wait(running, return_when=asyncio.FIRST_COMPLETED)
                for task in finished:
                    running.discard(task)
                    yield task.result()
        finally:
            for task in running:
                task.cancel()

    # --- retries within a deadline ----------------------------------------------------------------
    async def _retrying(self, attempt: Callable[[float], Awaitable[T]], timeout: float | None) -> T:
        deadline = time.monotonic() + (timeout or self.timeout)
        tries = 0
        while True:
            tries += 1
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DeadlineExceededError("deadline_exceeded", f"no answer within {timeout or self.timeout:g} s")
            try:
                return await attempt(remaining)
            except FishDreamerError as exc:
                if not exc.retryable or tries >= self.retry.attempts:
                    raise
                delay = self.retry.delay(tries, exc.retry_after_s)
                if time.monotonic() + delay >= deadline:
                    raise  # the retry could not finish in time: the caller gets the server's answer now
                if self.on_retry is not None:
                    self.on_retry(exc, tries, delay)
                await asyncio.sleep(delay)


def _options(options: CompleteOptions | None, kw: dict[str, Any]) -> CompleteOptions:
    if options is not None and kw:
        raise TypeError("give either options= or keyword options, not both")
    return options if options is not None else CompleteOptions(**kw)


async def _frames(source: FrameSource) -> AsyncIterator[Frame]:
    if isinstance(source, AsyncIterable):
        async for item in source:
            yield _frame(item)
    else:
        for item in source:
            yield _frame(item)


def _frame(item: Frame | tuple[str, ImageInput]) -> Frame:
    if isinstance(item, Frame):
        return item
    if isinstance(item, (tuple, list)) and len(item) == 2:
        return Frame(str(item[0]), item[1])
    what = f"a {type(item).__name__} of {len(item)}" if isinstance(item, (tuple, list)) else type(item).__name__
    raise TypeError(
        f"stream() takes Frame objects or (frame_id, image) pairs, got {what}; "
        "e.g. stream((str(i), image) for i, image in enumerate(images))"
    )


def _ms_since(started: float) -> float:
    return (time.perf_counter() - started) * 1000
