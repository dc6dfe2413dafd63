"""What a gRPC call may cost before anything is known about its caller: checked before its message is read.

grpc.aio reads a unary call's whole request message before it calls the handler, so a refusal
(no API key, too many calls) given *in* a unary handler comes after up to ``max_body_bytes`` have
been received and copied. Handlers built here are request-streaming shaped instead: grpc calls
them at once, and they decide before reading the message, which then never leaves the client's
HTTP/2 flow-control window.

:class:`CallLimiter` caps the FishDreamer calls open at once (health and reflection are never
counted, so probes are answered while the cap is reached), bounding the bytes in flight to
``max_calls × max_body_bytes`` before authentication and admission. :class:`ProbeLimiter` bounds
health and reflection the same way without ever refusing a probe: one more ends the oldest.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

import grpc

log = logging.getLogger(__name__)

_NO_MESSAGE = object()


def refusing_before_receiving(
    handler: grpc.RpcMethodHandler,
    code: grpc.StatusCode,
    detail: str,
    metadata: tuple[tuple[str, str], ...] = (),
) -> grpc.RpcMethodHandler:
    """The same method, answering ``code`` without reading the request message."""

    async def refuse(_: Any, context: grpc.aio.ServicerContext) -> None:
        if metadata:
            context.set_trailing_metadata(metadata)
        await context.abort(code, detail)

    async def refuse_stream(_: Any, context: grpc.aio.ServicerContext) -> AsyncIterator[Any]:
        await refuse(_, context)
        yield  # unreachable: makes this an async generator, as streaming responses require

    if handler.response_streaming:
        return grpc.stream_stream_rpc_method_handler(
            refuse_stream, handler.request_deserializer, handler.response_serializer
        )
    return grpc.stream_unary_rpc_method_handler(refuse, handler.request_deserializer, handler.response_serializer)


def guarded_before_receiving(
    handler: grpc.RpcMethodHandler,
    enter: Callable[[grpc.aio.ServicerContext], Awaitable[None]],
    leave: Callable[[], None],
    message_timeout_s: float | None = None,
    ended: Callable[[], str | None] | None = None,
) -> grpc.RpcMethodHandler:
    """The same method, running ``enter(context)`` before the request message is read.

    ``enter`` refuses a call by aborting it (``context.abort`` raises); once it returned, ``leave()``
    runs when the call ends, however it ends. Unary requests are read here (within ``message_timeout_s``
    when given), then handed on. A call whose task is cancelled while ``ended()`` gives a reason ends
    RESOURCE_EXHAUSTED with it (a status closes the stream; a bare cancel would leave grpc reading it).
    """
    serializers = (handler.request_deserializer, handler.response_serializer)

    async def end_instead(context: grpc.aio.ServicerContext) -> None:
        reason = ended() if ended is not None else None
        if reason is None:
            raise asyncio.CancelledError
        await context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, reason)

    async def first_message(requests: AsyncIterator[Any], context: grpc.aio.ServicerContext) -> Any:
        try:
            request = await asyncio.wait_for(anext(aiter(requests), _NO_MESSAGE), message_timeout_s)
        except asyncio.TimeoutError:  # a message stalled before its end holds its bytes: not for long
            await context.abort(
                grpc.StatusCode.DEADLINE_EXCEEDED,
                f"the request message did not arrive within {message_timeout_s:g} s; send it at once",
            )
        if request is _NO_MESSAGE:  # a unary call carries exactly one
            try:
                await context.abort(grpc.StatusCode.INVALID_ARGUMENT, "the call carried no request message")
            except grpc.aio.InternalError:  # grpc ended it first (a message over the size limit): its status stands
                raise asyncio.CancelledError from None
        return request

    if handler.request_streaming and handler.response_streaming:
        inner_stream = handler.stream_stream

        async def stream(requests: AsyncIterator[Any], context: grpc.aio.ServicerContext) -> AsyncIterator[Any]:
            await enter(context)
            try:
                async for response in inner_stream(requests, context):
                    yield response
            except asyncio.CancelledError:
                await end_instead(context)
            finally:
                leave()

        return grpc.stream_stream_rpc_method_handler(stream, *serializers)
    if not handler.request_streaming and not handler.response_streaming:
        inner_unary = handler.unary_unary

        async def unary(requests: AsyncIterator[Any], context: grpc.aio.ServicerContext) -> Any:
            await enter(context)
            try:
                return await inner_unary(await first_message(requests, context), context)
            except asyncio.CancelledError:
                await end_instead(context)
            finally:
                leave()

        return grpc.stream_unary_rpc_method_handler(unary, *serializers)
    if not handler.request_streaming:
        inner_unary_stream = handler.unary_stream

        async def unary_stream(requests: AsyncIterator[Any], context: grpc.aio.ServicerContext) -> None:
            await enter(context)
            try:
                answers = inner_unary_stream(await first_message(requests, context), context)
                if inspect.isasyncgen(answers):
                    async for response in answers:
                        await context.write(response)
                else:  # a handler that writes through the context itself (grpc_health's Watch)
                    await answers
            except asyncio.CancelledError:
                await end_instead(context)
            finally:
                leave()

        return grpc.stream_stream_rpc_method_handler(unary_stream, *serializers)
    return handler  # no such methods in this service


class CallLimiter(grpc.aio.ServerInterceptor):
    """RESOURCE_EXHAUSTED for a call while ``max_calls`` are already open (before reading it); methods under
    ``uncounted_prefixes`` (health, reflection) are never counted nor refused."""

    def __init__(self, max_calls: int, uncounted_prefixes: tuple[str, ...]) -> None:
        self.max_calls = max_calls
        self.uncounted_prefixes = uncounted_prefixes
        self.open_calls = 0

    async def intercept_service(self, continuation: Any, handler_call_details: grpc.HandlerCallDetails) -> Any:
        handler = await continuation(handler_call_details)
        if handler is None or handler_call_details.method.startswith(self.uncounted_prefixes):
            return handler
        return guarded_before_receiving(handler, self._enter, self._leave)

    async def _enter(self, context: grpc.aio.ServicerContext) -> None:
        if self.open_calls >= self.max_calls:
            context.set_trailing_metadata((("fishdreamer-error", "too_many_calls"), ("retry-after-s", "1")))
            await context.abort(
                grpc.StatusCode.RESOURCE_EXHAUSTED,
                f"the server has {self.open_calls} calls open, its limit; retry in 1 s",
            )
        self.open_calls += 1

    def _leave(self) -> None:
        self.open_calls -= 1


class ProbeLimiter(grpc.aio.ServerInterceptor):
    """Health and reflection (no key needed, so anyone's): at most ``max_calls`` open, a unary request message
    within ``message_timeout_s``; a call beyond the cap ends the oldest open one instead of being refused.

    grpc takes in the whole message of a call being read (up to ``max_body_bytes``), so probes stalled
    before their message's end held its bytes: 24 of them held ~700 MiB. Ending the oldest keeps a real
    probe (answered in milliseconds) served through such a flood; a long ``Watch`` it ends is re-opened
    by its client.
    """

    def __init__(self, max_calls: int, prefixes: tuple[str, ...], message_timeout_s: float) -> None:
        self.max_calls = max_calls
        self.prefixes = prefixes
        self.message_timeout_s = message_timeout_s
        self.open: dict[asyncio.Task[Any], None] = {}  # insertion-ordered: the oldest first
        self.ended: set[asyncio.Task[Any]] = set()  # cancelled to make room, not by their client

    @property
    def open_calls(self) -> int:
        return len(self.open)

    async def intercept_service(self, continuation: Any, handler_call_details: grpc.HandlerCallDetails) -> Any:
        handler = await continuation(handler_call_details)
        if handler is None or not handler_call_details.method.startswith(self.prefixes):
            return handler
        task = None

        async def enter(_: grpc.aio.ServicerContext) -> None:
            nonlocal task
            task = asyncio.current_task()
            assert task is not None
            while len(self.open) >= self.max_calls:
                oldest = next(iter(self.open))
                del self.open[oldest]
                self.ended.add(oldest)
                oldest.cancel()  # it ends RESOURCE_EXHAUSTED (see ended below)
                log.debug("ended the oldest of %d open health / reflection calls for a new one", self.max_calls)
            self.open[task] = None

        def leave() -> None:
            self.open.pop(task, None)  # type: ignore[arg-type]
            self.ended.discard(task)  # type: ignore[arg-type]

        def ended() -> str | None:
            if task not in self.ended:
                return None
            return f"ended for a newer call: at most {self.max_calls} health / reflection calls are open at once"

        return guarded_before_receiving(handler, enter, leave, self.message_timeout_s, ended)
