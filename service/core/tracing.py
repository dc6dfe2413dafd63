"""OpenTelemetry traces of every request: one server span, a child span per pipeline stage, batch spans.

Off by default, and then nothing of OpenTelemetry is imported and no request pays for it. The
standard environment turns it on (:func:`Tracing.from_environment`):

- ``OTEL_SDK_DISABLED=true`` or ``OTEL_TRACES_EXPORTER=none``: off, whatever else is set;
- ``OTEL_TRACES_EXPORTER=otlp`` (OTLP/HTTP protobuf) or ``console``, or an OTLP endpoint
  (``OTEL_EXPORTER_OTLP_ENDPOINT`` / ``OTEL_EXPORTER_OTLP_TRACES_ENDPOINT``): on;
- nothing of those set: off (the SDK's own default would export to localhost:4318 and log errors).

The rest is the SDK's: ``OTEL_SERVICE_NAME``, ``OTEL_RESOURCE_ATTRIBUTES``, ``OTEL_TRACES_SAMPLER``
(``parentbased_always_on`` unless set), ``OTEL_BSP_*``, ``OTEL_EXPORTER_OTLP_*``.

Stage spans are written after the fact from the pipeline's own stage clocks (``perf_counter``),
so a stage on a pool thread needs no context hand-over and tracing adds no work inside a stage.
A batch runs once for many requests: its span roots its own trace and links every request in it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

SERVICE_NAME = "fishdreamer-serving"
TRACE_RESPONSE_HEADER = "traceresponse"  # W3C Trace Context level 2: the server span's id, for the caller
_ON_EXPORTERS = ("otlp", "console")
# perf_counter (the pipeline's stage clock) → epoch nanoseconds (span timestamps)
_EPOCH_OFFSET_NS = time.time_ns() - time.perf_counter_ns()


def epoch_ns(perf_s: float) -> int:
    return int(perf_s * 1e9) + _EPOCH_OFFSET_NS


def tracing_wanted(environ: Mapping[str, str]) -> str | None:
    """The exporter the environment asks for ("otlp" / "console"), or None when tracing stays off."""
    if environ.get("OTEL_SDK_DISABLED", "").strip().lower() == "true":
        return None
    exporters = [e.strip().lower() for e in environ.get("OTEL_TRACES_EXPORTER", "").split(",") if e.strip()]
    if "none" in exporters:
        return None
    for exporter in exporters:
        if exporter not in _ON_EXPORTERS:
            raise ValueError(
                f"OTEL_TRACES_EXPORTER={exporter!r} is not supported here; use otlp (OTLP/HTTP), console or none"
            )
    if exporters:
        return exporters[0]
    if environ.get("OTEL_EXPORTER_OTLP_TRACES_ENDPOINT") or environ.get("OTEL_EXPORTER_OTLP_ENDPOINT"):
        return "otlp"
    return None


class Tracing:
    """A tracer provider of this process's own (no global state): server, stage and batch spans."""

    def __init__(self, exporter: Any, *, batch_export: bool = True) -> None:
        from opentelemetry import trace
        from opentelemetry.sdk.resources import Resource
        from opentelemetry.sdk.trace import TracerProvider
        from opentelemetry.sdk.trace.export import BatchSpanProcessor, SimpleSpanProcessor
        from opentelemetry.trace.propagation.tracecontext import TraceContextTextMapPropagator

        named = os.environ.get("OTEL_SERVICE_NAME") or "service.name=" in os.environ.get("OTEL_RESOURCE_ATTRIBUTES", "")
        resource = Resource.create({} if named else {"service.name": SERVICE_NAME})  # the SDK reads OTEL_* itself
        self.provider = TracerProvider(resource=resource)
        # batch: export off the request path (a thread); simple: at span end, for tests that read at once
        processor = BatchSpanProcessor(exporter) if batch_export else SimpleSpanProcessor(exporter)
        self.provider.add_span_processor(processor)
        self.tracer = self.provider.get_tracer("service.core.tracing")
        self._propagator = TraceContextTextMapPropagator()
        self._trace = trace
        self._server = trace.SpanKind.SERVER
        self._internal = trace.SpanKind.INTERNAL
        self._error = trace.Status(trace.StatusCode.ERROR)

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None) -> Tracing | None:
        """Tracing as the ``OTEL_*`` environment asks (see the module docstring), or None (off)."""
        wanted = tracing_wanted(os.environ if environ is None else environ)
        if wanted is None:
            return None
        if wanted == "console":
            from opentelemetry.sdk.trace.export import ConsoleSpanExporter

            return cls(ConsoleSpanExporter())
        from opentelemetry.exporter.otlp.proto.http.trace_exporter import OTLPSpanExporter

        return cls(OTLPSpanExporter())

    def request(self, transport: str, route: str, carrier: Mapping[str, Any] | None) -> RequestTrace:
        """The server span of one request, a child of the caller's W3C ``traceparent`` when it sent one."""
        parent = self._propagator.extract(carrier) if carrier else None
        attributes: dict[str, Any] = {"fishdreamer.transport": transport, "fishdreamer.route": route}
        if transport == "grpc":
            attributes["rpc.system"] = "grpc"
            attributes["rpc.method"] = route
        else:
            method, _, path = route.partition(" ")
            attributes["http.request.method"] = method
            attributes["http.route"] = path
        span = self.tracer.start_span(route, context=parent, kind=self._server, attributes=attributes)
        return RequestTrace(self, span, grpc=transport == "grpc")

    def batch(self, links: Sequence[Any], started_perf_s: float, inference_s: float, batch_size: int) -> None:
        """One inference batch: its own span, linked to the server span of every request it ran."""
        span = self.tracer.start_span(
            "batch inference",
            kind=self._internal,
            links=[self._trace.Link(context) for context in links],
            attributes={"fishdreamer.batch_size": batch_size},
            start_time=epoch_ns(started_perf_s),
        )
        span.end(end_time=epoch_ns(started_perf_s + inference_s))

    def shutdown(self) -> None:
        """Export what is still buffered, then stop the export thread."""
        self.provider.shutdown()


class RequestTrace:
    """One request's server span and the stage spans under it."""

    def __init__(self, tracing: Tracing, span: Any, *, grpc: bool = False) -> None:
        self.tracing = tracing
        self.span = span
        self._status_key = "rpc.grpc.status_code" if grpc else "http.response.status_code"
        self.span_context = span.get_span_context()
        self._parent = tracing._trace.set_span_in_context(span)

    @property
    def trace_id(self) -> str:
        return format(self.span_context.trace_id, "032x")

    @property
    def traceresponse(self) -> str:
        """``00-<trace id>-<server span id>-<flags>``: where the caller finds this request in its trace."""
        context = self.span_context
        return f"00-{context.trace_id:032x}-{context.span_id:016x}-{int(context.trace_flags):02x}"

    def stage(self, name: str, started_perf_s: float, seconds: float, **attributes: Any) -> None:
        """A finished stage as a child span: it began at ``started_perf_s`` and ran ``seconds`` (attributes
        are prefixed ``fishdreamer.``)."""
        if seconds <= 0 and not attributes:
            return  # a stage that did not run (no body to receive, no ground truth)
        named = {f"fishdreamer.{key}": value for key, value in attributes.items()} if attributes else None
        span = self.tracing.tracer.start_span(
            name, context=self._parent, attributes=named, start_time=epoch_ns(started_perf_s)
        )
        span.end(end_time=epoch_ns(started_perf_s + seconds))

    def stages(self, timings: Mapping[str, float], submitted_perf_s: float) -> None:
        """The pipeline's stages from its clocks (``timings``: seconds, ``*_at``: perf_counter starts)."""
        decode_at = timings.get("decode_at")
        if decode_at is not None:
            self.stage("decode", decode_at, timings.get("decode", 0.0))
            self.stage("prepare", decode_at + timings.get("decode", 0.0), timings.get("prepare", 0.0))
        queue_wait = timings.get("queue_wait", 0.0)
        self.stage("queue wait", submitted_perf_s, queue_wait)
        self.stage("inference", submitted_perf_s + queue_wait, timings.get("inference", 0.0))
        finish_at = timings.get("postprocess_at")
        if finish_at is not None:
            self.stage("finish", finish_at, timings.get("postprocess", 0.0))
            self.stage("encode", finish_at + timings.get("postprocess", 0.0), timings.get("encode", 0.0))

    def set(self, **attributes: Any) -> None:
        """Attributes of the request span (``fishdreamer.`` is prefixed; None values are left out)."""
        self.span.set_attributes({f"fishdreamer.{k}": v for k, v in attributes.items() if v is not None})

    def end(self, status: str | int, error_code: str | None) -> None:
        self.span.set_attribute(self._status_key, status if isinstance(status, int) else str(status))
        if error_code is not None:
            self.span.set_attribute("fishdreamer.error_code", error_code)
            self.span.set_attribute("error.type", error_code)
            self.span.set_status(self.tracing._error)
        self.span.end()
