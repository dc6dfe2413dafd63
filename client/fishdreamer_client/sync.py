"""The blocking surface: each sync client drives its async twin on a private event-loop thread."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Coroutine, Iterable, Iterator
from typing import Any, TypeVar

from fishdreamer_client.base import AsyncClientBase, Frame
from fishdreamer_client.grpc_transport import AsyncGrpcClient
from fishdreamer_client.http_transport import AsyncHttpClient
from fishdreamer_client.images import ImageInput
from fishdreamer_client.options import CompleteOptions
from fishdreamer_client.results import Completion, Health, ModelInfo, StreamResult

T = TypeVar("T")


class _LoopThread:
    """One event loop on a daemon thread; grpc.aio channels and httpx pools live on it."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="fishdreamer-client", daemon=True)
        self.thread.start()

    def run(self, coroutine: Coroutine[Any, Any, T]) -> T:
        return asyncio.run_coroutine_threadsafe(coroutine, self.loop).result()

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=5)
        self.loop.close()


class _SyncClient:
    _async: AsyncClientBase

    def __init__(self, make: type[AsyncClientBase], target: str, **kw: Any) -> None:
        self._loop = _LoopThread()

        async def build() -> AsyncClientBase:
            return make(target, **kw)

        self._async = self._loop.run(build())

    def complete(
        self, image: ImageInput, options: CompleteOptions | None = None, *, timeout: float | None = None, **kw: Any
    ) -> Completion:
        """Complete one frame (see :meth:`AsyncClientBase.complete`)."""
        return self._loop.run(self._async.complete(image, options, timeout=timeout, **kw))

    def model_info(self, *, timeout: float | None = None) -> ModelInfo:
        return self._loop.run(self._async.model_info(timeout=timeout))

    def health(self, *, timeout: float | None = None) -> Health:
        return self._loop.run(self._async.health(timeout=timeout))

    def stream(
        self,
        frames: Iterable[Frame | tuple[str, ImageInput]],
        options: CompleteOptions | None = None,
        *,
        window: int = 8,
        **kw: Any,
    ) -> Iterator[StreamResult]:
        """Complete many frames, at most ``window`` in flight; results as they are ready."""
        results = self._async.stream(frames, options, window=window, **kw)
        try:
            while True:
                try:
                    yield self._loop.run(results.__anext__())
                except StopAsyncIteration:
                    return
        finally:
            if self._loop.loop.is_running():  # not after close(): nothing would run the coroutine
                self._loop.run(results.aclose())

    def close(self) -> None:
        if self._loop.loop.is_running():
            self._loop.run(self._async.close())
            self._loop.stop()

    def __enter__(self: T) -> T:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class HttpClient(_SyncClient):
    """``HttpClient("http://127.0.0.1:8000", api_key=..., tls_ca=...)``: the blocking HTTP client."""

    def __init__(self, url: str, **kw: Any) -> None:
        super().__init__(AsyncHttpClient, url, **kw)


class GrpcClient(_SyncClient):
    """``GrpcClient("127.0.0.1:50051", api_key=..., tls_ca=...)``: the blocking gRPC client."""

    def __init__(self, address: str, **kw: Any) -> None:
        super().__init__(AsyncGrpcClient, address, **kw)

    def wait_connected(self, timeout: float) -> None:
        assert isinstance(self._async, AsyncGrpcClient)
        self._loop.run(self._async.wait_connected(timeout))
