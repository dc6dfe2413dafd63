"""The gRPC transport: ``fishdreamer.v1.FishDreamer`` (Complete, CompleteStream, GetModelInfo) and grpc.health.v1."""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc

from fishdreamer_client.base import DEFAULT_TIMEOUT_S, AsyncClientBase, Frame, RetryHook
from fishdreamer_client.errors import (
    UNREACHABLE,
    FishDreamerError,
    InvalidRequestError,
    UnavailableError,
    error_from_frame,
    error_from_grpc,
    message_too_large,
)
from fishdreamer_client.images import encoded_image
from fishdreamer_client.options import CompleteOptions
from fishdreamer_client.results import Completion, Health, ModelInfo, StreamResult
from fishdreamer_client.retry import Retry

# Answers carry up to four PNGs of the input's size: take more than grpcio's 4 MB default (the server's limit).
MAX_RECEIVE_MESSAGE_BYTES = 256 * 1024 * 1024
CHANNEL_OPTIONS = (("grpc.max_receive_message_length", MAX_RECEIVE_MESSAGE_BYTES), ("grpc.max_send_message_length", -1))
# The server's receive limit (its max_body_bytes: 32 MiB unless configured; not advertised over gRPC). A message
# over it ends the whole call in grpc core, a CompleteStream with every frame on it: the client checks first.
DEFAULT_MAX_MESSAGE_BYTES = 32 * 1024 * 1024
HEALTH_CHECK = "/grpc.health.v1.Health/Check"  # called with hand-made bytes: no grpcio-health-checking needed
SERVING = 1  # grpc.health.v1.HealthCheckResponse.SERVING


@dataclass
class _Job:
    frame: Frame
    attempts: int = 0
    sent_at: float = 0.0


class AsyncGrpcClient(AsyncClientBase):
    """``AsyncGrpcClient("127.0.0.1:50051")``; ``tls=True`` (system roots) or ``tls_ca=`` for a TLS server.

    ``max_message_bytes``: the server's ``max_body_bytes`` (default 32 MiB, the server's default). A request over
    it is refused here, before it is sent (``InvalidRequestError`` ``message_too_large``; in a stream, that
    frame's result), since the server's grpc would end the whole call; ``None`` checks nothing."""

    def __init__(
        self,
        address: str,
        *,
        api_key: str | None = None,
        tls: bool = False,
        tls_ca: str | Path | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
        retry: Retry = Retry(),
        on_retry: RetryHook | None = None,
        max_message_bytes: int | None = DEFAULT_MAX_MESSAGE_BYTES,
    ) -> None:
        super().__init__(api_key=api_key, timeout=timeout, retry=retry, on_retry=on_retry)
        if max_message_bytes is not None and max_message_bytes < 1:
            raise ValueError(f"max_message_bytes must be at least 1 (or None), got {max_message_bytes}")
        self.max_message_bytes = max_message_bytes
        self.address = address
        self.tls = tls or tls_ca is not None
        self._root_certificates = Path(tls_ca).read_bytes() if tls_ca is not None else None
        self._metadata = (("authorization", f"Bearer {api_key}"),) if api_key else ()
        self._channel: grpc.aio.Channel | None = None  # made on first use, on the loop that uses it

    @property
    def channel(self) -> grpc.aio.Channel:
        if self._channel is None:
            if self.tls:
                credentials = grpc.ssl_channel_credentials(root_certificates=self._root_certificates)
                self._channel = grpc.aio.secure_channel(self.address, credentials, options=CHANNEL_OPTIONS)
            else:
                self._channel = grpc.aio.insecure_channel(self.address, options=CHANNEL_OPTIONS)
        return self._channel

    def _stub(self) -> Any:
        from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

        return pb_grpc.FishDreamerStub(self.channel)

    async def wait_connected(self, timeout: float) -> None:
        """Wait (bounded) until the server accepts the connection; :class:`UnavailableError` if it does not."""
        try:
            await asyncio.wait_for(self.channel.channel_ready(), timeout)
        except asyncio.TimeoutError:
            raise UnavailableError(UNREACHABLE, f"no gRPC server accepted a connection at {self.address}") from None

    def _too_large(self, size: int, what: str = "request message") -> InvalidRequestError | None:
        """The error for a message of ``size`` bytes over ``max_message_bytes``; None when it fits."""
        if self.max_message_bytes is None or size <= self.max_message_bytes:
            return None
        return message_too_large(size, self.max_message_bytes, what)

    async def _complete_once(self, image: bytes, options: CompleteOptions, timeout: float) -> Completion:
        request = options.grpc_request(image)
        if (too_large := self._too_large(request.ByteSize())) is not None:
            raise too_large
        try:
            response = await self._stub().Complete(request, timeout=timeout, metadata=self._metadata)
        except grpc.aio.AioRpcError as exc:
            raise _error(exc) from None
        return Completion.from_proto(response)

    async def _model_info_once(self, timeout: float) -> ModelInfo:
        from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb

        try:
            info = await self._stub().GetModelInfo(pb.GetModelInfoRequest(), timeout=timeout, metadata=self._metadata)
        except grpc.aio.AioRpcError as exc:
            raise _error(exc) from None
        return ModelInfo.from_proto(info)

    async def _health(self, timeout: float) -> Health:
        check = self.channel.unary_unary(HEALTH_CHECK, request_serializer=bytes, response_deserializer=bytes)
        try:
            answer = await check(b"", timeout=timeout)  # HealthCheckRequest(service=""): the whole server
        except grpc.aio.AioRpcError as exc:
            return Health(live=exc.code() != grpc.StatusCode.UNAVAILABLE, ready=False)
        return Health(live=True, ready=_health_status(answer) == SERVING)

    async def _stream(
        self, frames: AsyncIterator[Frame], options: CompleteOptions, window: int
    ) -> AsyncIterator[StreamResult]:
        """One CompleteStream (reopened after a retryable stream failure) with at most ``window`` frames out."""
        run = _StreamRun(self, frames, options, window)
        driver = asyncio.create_task(run.drive())
        try:
            while True:
                result = await run.results.get()
                if result is None:
                    break
                yield result
            await driver  # a stream-level failure that was not retried is raised here
        finally:
            driver.cancel()

    async def close(self) -> None:
        if self._channel is not None:
            await self._channel.close()
            self._channel = None


class _StreamRun:
    """The state of one ``stream`` call: frames waiting, in flight and scheduled for a retry."""

    def __init__(self, client: AsyncGrpcClient, frames: AsyncIterator[Frame], options: CompleteOptions, window: int):
        self.client = client
        self.source = frames
        self.exhausted = False
        self.options = options
        self.window = window
        self.pending: deque[_Job] = deque()  # retries due
        self.scheduled = 0  # retries waiting for their delay
        # by the id on the wire: the caller's frame_id, made unique when the caller repeats one still in flight
        # (answers come in any order, so a repeated id could not tell whose answer it is)
        self.in_flight: dict[str, _Job] = {}
        self.sent = 0
        self.results: asyncio.Queue[StreamResult | None] = asyncio.Queue()
        self.wake = asyncio.Event()

    def finished(self) -> bool:
        return self.exhausted and not self.pending and not self.scheduled and not self.in_flight

    async def drive(self) -> None:
        retry = self.client.retry
        try:
            stream_failures = 0
            while not self.finished():
                try:
                    await self._one_stream()
                    stream_failures = 0
                except grpc.aio.AioRpcError as exc:
                    error = _error(exc)
                    stream_failures += 1
                    if not error.retryable or stream_failures >= retry.attempts:
                        raise error from None
                    for job in self._take_in_flight():  # unanswered frames go round again
                        self._retry_or_fail(job, error)
                    delay = retry.delay(stream_failures, error.retry_after_s)
                    if self.client.on_retry is not None:
                        self.client.on_retry(error, stream_failures, delay)
                    await asyncio.sleep(delay)
        finally:
            self.results.put_nowait(None)

    async def _next_job(self) -> _Job | None:
        while True:
            if self.pending:
                return self.pending.popleft()
            if not self.exhausted:
                try:
                    return _Job(await self.source.__anext__())
                except StopAsyncIteration:
                    self.exhausted = True
                    continue
            if self.finished():
                return None
            self.wake.clear()
            await self.wake.wait()

    async def _one_stream(self) -> None:
        from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb

        call = self.client._stub().CompleteStream(metadata=self.client._metadata)
        window = asyncio.Semaphore(self.window)

        async def send() -> None:
            while True:
                await window.acquire()
                job = await self._next_job()
                if job is None:
                    break
                failure: Exception | None
                try:
                    # a frame over the message limit fails alone: sent, it would end the call for every frame
                    failure = await asyncio.to_thread(self._file_too_large, job.frame.image)
                    if failure is None:
                        image = await asyncio.to_thread(encoded_image, job.frame.image)
                        wire_id = self._wire_id(job.frame.frame_id)
                        message = pb.StreamFrame(frame_id=wire_id, request=self.options.grpc_request(image))
                        failure = self.client._too_large(message.ByteSize())
                except OSError as exc:  # an unreadable file fails its frame, not the stream
                    failure = exc
                if failure is not None:
                    window.release()
                    job.attempts += 1
                    self._fail(job, failure)
                    continue
                job.attempts += 1
                job.sent_at = time.perf_counter()
                self.in_flight[wire_id] = job
                await call.write(message)
            await call.done_writing()

        sender = asyncio.create_task(send())
        # a sender that fails (a frame source that raises, an image of the wrong type) ends the call: else the
        # server waits for frames that never come and the caller waits for answers
        sender.add_done_callback(lambda task: task.cancelled() or task.exception() is None or call.cancel())
        failed: BaseException | None = None
        try:
            async for answer in call:
                job = self.in_flight.pop(answer.frame_id, None)
                if job is None:
                    continue
                window.release()
                if answer.WhichOneof("outcome") == "result":
                    completion = Completion.from_proto(answer.result)
                    self.results.put_nowait(StreamResult(job.frame.frame_id, completion, None, job.attempts, _ms(job)))
                else:
                    error = error_from_frame(answer.error)
                    if error.retryable:
                        self._retry_or_fail(job, error)
                    else:
                        self._fail(job, error)
                self.wake.set()
            if sender.done():
                sender.result()  # a failed write is the stream's failure
        except asyncio.CancelledError:
            failed = sender.exception() if sender.done() and not sender.cancelled() else None
            if failed is None:
                raise
        finally:
            sender.cancel()
        if failed is not None:  # raised here, not in the except: it keeps its own cause and traceback
            raise failed
        self.pending.extend(self._take_in_flight())  # the server ended the stream early: send them again

    def _file_too_large(self, image: object) -> InvalidRequestError | None:
        """A file that alone is over the message limit: refused from its size, without reading it."""
        if not isinstance(image, (str, Path)) or self.client.max_message_bytes is None:
            return None
        return self.client._too_large(Path(image).stat().st_size, f"file {image}")

    def _wire_id(self, frame_id: str) -> str:
        wire_id = frame_id
        while wire_id in self.in_flight:
            self.sent += 1
            wire_id = f"{frame_id}#{self.sent}"
        return wire_id

    def _take_in_flight(self) -> list[_Job]:
        jobs = list(self.in_flight.values())
        self.in_flight.clear()
        return jobs

    def _retry_or_fail(self, job: _Job, error: FishDreamerError) -> None:
        if job.attempts >= self.client.retry.attempts:
            self._fail(job, error)
            return
        self.scheduled += 1

        def requeue() -> None:
            self.scheduled -= 1
            self.pending.append(job)
            self.wake.set()

        asyncio.get_running_loop().call_later(self.client.retry.delay(job.attempts, error.retry_after_s), requeue)

    def _fail(self, job: _Job, error: Exception) -> None:
        self.results.put_nowait(StreamResult(job.frame.frame_id, None, error, job.attempts, _ms(job)))
        self.wake.set()


def _error(exc: grpc.aio.AioRpcError) -> FishDreamerError:
    return error_from_grpc(exc.code().name, exc.details() or "", exc.trailing_metadata() or ())


def _ms(job: _Job) -> float:
    return (time.perf_counter() - job.sent_at) * 1000 if job.sent_at else 0.0


def _health_status(answer: bytes) -> int:
    """HealthCheckResponse's field 1 (status, a varint) from its wire bytes; 0 (UNKNOWN) when absent."""
    if len(answer) >= 2 and answer[0] == 0x08:
        return answer[1] & 0x7F
    return 0
