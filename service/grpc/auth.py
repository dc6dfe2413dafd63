"""The API key over gRPC: an interceptor that answers UNAUTHENTICATED before the message is received."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterable

import grpc

from service.core.auth import HOW_TO_AUTHENTICATE_GRPC, TWICE, key_matches, presented_once, refusal
from service.grpc.limits import refusing_before_receiving


class GrpcApiKeyInterceptor(grpc.aio.ServerInterceptor):
    """UNAUTHENTICATED for every method outside ``open_prefixes`` without the right metadata key."""

    def __init__(self, api_key: str, open_prefixes: Iterable[str]) -> None:
        self.api_key = api_key
        self.open_prefixes = tuple(open_prefixes)

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        handler = await continuation(handler_call_details)
        if handler is None or handler_call_details.method.startswith(self.open_prefixes):
            return handler
        presented, once = presented_once(handler_call_details.invocation_metadata or ())
        if once and key_matches(presented, self.api_key):
            return handler
        return _refusing(handler, refusal(presented, HOW_TO_AUTHENTICATE_GRPC) if once else TWICE)


def _refusing(handler: grpc.RpcMethodHandler, detail: str) -> grpc.RpcMethodHandler:
    """The same method, answering UNAUTHENTICATED before the request message is received."""
    return refusing_before_receiving(handler, grpc.StatusCode.UNAUTHENTICATED, detail)
