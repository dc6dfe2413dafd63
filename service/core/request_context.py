"""The request a log line was written under: its request id and trace id, on every line of that request.

:meth:`ServingCore.handling` enters :func:`request_scope`; :class:`RequestContextFilter` (installed
by :func:`service.core.logging.configure_logging`) copies the ids onto each record logged in that task,
so the text format shows them and the JSON format has them as fields.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from contextvars import ContextVar

_request_id: ContextVar[str | None] = ContextVar("fishdreamer_request_id", default=None)
_trace_id: ContextVar[str | None] = ContextVar("fishdreamer_trace_id", default=None)


@contextlib.contextmanager
def request_scope(request_id: str, trace_id: str | None = None) -> Iterator[None]:
    """Log lines written inside (in this task and the tasks it starts) carry these ids."""
    tokens = enter_request(request_id, trace_id)
    try:
        yield
    finally:
        leave_request(tokens)


def current_request_id() -> str | None:
    return _request_id.get()


class RequestContextFilter(logging.Filter):
    """Adds ``request_id`` / ``trace_id`` to a record (unless it names its own) and ``_context`` for text lines."""

    def filter(self, record: logging.LogRecord) -> bool:
        request_id = getattr(record, "request_id", None) or _request_id.get()
        trace_id = getattr(record, "trace_id", None) or _trace_id.get()
        context = ""
        if request_id is not None:
            record.request_id = request_id
            context += f" request_id={request_id}"
        if trace_id is not None:
            record.trace_id = trace_id
            context += f" trace_id={trace_id}"
        record._context = context  # the leading underscore keeps it out of the JSON fields
        return True


RequestTokens = tuple[object, object]


def enter_request(request_id: str, trace_id: str | None = None) -> RequestTokens:
    """:func:`request_scope` for code that cannot nest a ``with`` (give the tokens to :func:`leave_request`)."""
    return _request_id.set(request_id), _trace_id.set(trace_id)


def leave_request(tokens: RequestTokens) -> None:
    request_token, trace_token = tokens
    _trace_id.reset(trace_token)  # type: ignore[arg-type]
    _request_id.reset(request_token)  # type: ignore[arg-type]
