"""uvicorn's h11 protocol with the two guards it lacks: a request-head timeout and a connection cap.

uvicorn (0.57, h11) arms its keep-alive timer only after a response, so a connection that never
sends a request, or sends its head a byte at a time, is held forever; and ``limit_concurrency``
answers 503 per request but still accepts and keeps every connection. Both are enforced here,
where the bytes arrive:

- ``header_timeout_s``: from accept (or from the first byte of a keep-alive connection's next
  request) until the request head is complete. Past it the connection is closed; with a 408 when
  part of a head had arrived (a slow sender), silently when nothing had (an idle socket).
- ``max_connections``: a connection beyond the cap is answered 503 and closed at accept, so an
  idle flood cannot hold file descriptors beyond it.
- ``body_timeout_s``: a route answered without reading its body (a probe, 401, 404, 405) leaves the
  rest of that body to arrive within this long of the answer, else the connection is closed (uvicorn
  discards such bytes, and each one would restart its keep-alive timer: a trickle held it forever).
"""

from __future__ import annotations

import asyncio
import logging

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)


def _raw_response(status: int, reason: str, detail: str, extra: str = "") -> bytes:
    body = f'{{"error": "{reason.lower().replace(" ", "_")}", "detail": "{detail}"}}'.encode()
    head = (
        f"HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\ncontent-length: {len(body)}\r\n"
        f"{extra}connection: close\r\n\r\n"
    )
    return head.encode("ascii") + body


REQUEST_TIMEOUT = _raw_response(408, "Request Timeout", "the request head did not arrive in time; send it at once")
OVER_CAPACITY = _raw_response(
    503,
    "Service Unavailable",
    "the server holds its maximum number of connections; retry shortly or reuse a connection",
    "retry-after: 1\r\n",
)


def guarded_h11_protocol(
    header_timeout_s: float, max_connections: int, body_timeout_s: float | None = None
) -> type[H11Protocol]:
    """The protocol class to give ``uvicorn.Config(http=...)``."""
    unread_body_timeout_s = header_timeout_s if body_timeout_s is None else body_timeout_s

    class GuardedH11Protocol(H11Protocol):
        _header_timer: asyncio.TimerHandle | None = None
        _unread_body_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            if len(self.connections) > max_connections:
                log.warning("refused a connection: %d open, the cap is %d", len(self.connections) - 1, max_connections)
                transport.write(OVER_CAPACITY)
                transport.close()
                return
            self._arm_header_timer()

        def data_received(self, data: bytes) -> None:
            if self._header_timer is None and self.conn.their_state is h11.IDLE:
                self._arm_header_timer()  # a keep-alive connection's next request has begun
            super().data_received(data)
            if self.conn.their_state is not h11.IDLE:
                self._disarm_header_timer()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm_header_timer()
            self._disarm_unread_body_timer()
            super().connection_lost(exc)

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if self.conn.their_state is h11.SEND_BODY and not self.transport.is_closing():
                self._disarm_unread_body_timer()  # answered before its body was read: the rest has a deadline
                self._unread_body_timer = self.loop.call_later(
                    unread_body_timeout_s, self._unread_body_timed_out, self.cycle
                )

        def _disarm_unread_body_timer(self) -> None:
            if self._unread_body_timer is not None:
                self._unread_body_timer.cancel()
                self._unread_body_timer = None

        def _unread_body_timed_out(self, cycle: object) -> None:
            self._unread_body_timer = None
            # still that request's body (a later request's body has its own timer)
            if not self.transport.is_closing() and self.cycle is cycle and self.conn.their_state is h11.SEND_BODY:
                log.info("closed a connection whose unread request body did not end in %g s", unread_body_timeout_s)
                self.transport.close()

        def _arm_header_timer(self) -> None:
            self._header_timer = self.loop.call_later(header_timeout_s, self._header_timed_out)

        def _disarm_header_timer(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _header_timed_out(self) -> None:
            self._header_timer = None
            if self.transport.is_closing() or self.conn.their_state is not h11.IDLE:
                return
            if self.conn.trailing_data[0]:  # part of a head arrived: tell the slow sender why
                self.transport.write(REQUEST_TIMEOUT)
            self.transport.close()

    return GuardedH11Protocol
