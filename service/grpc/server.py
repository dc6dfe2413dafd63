"""gRPC front end (grpc.aio): ``fishdreamer.v1.FishDreamer`` plus standard health and reflection.

Thin translation onto :class:`ServingCore`; each request runs in :meth:`ServingCore.handling` and
its :class:`~service.core.errors.ErrorCode` becomes a status through :data:`GRPC_STATUS`.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import AsyncIterator
from typing import Any

import grpc
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from fishdreamer_client.grpc_gen import grpc_service_pb2, grpc_service_pb2_grpc, model_config_pb2
from google.protobuf import descriptor_pool
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection, reflection_pb2

from service.core.errors import ErrorCode, ServiceError
from service.core.frame_metrics import FrameMetrics
from service.core.pipeline import CompletionRequest, CompletionResult, OutputOptions, checked_fov_circle
from service.core.serving import CoreState, NotReadyError, ServingCore, classify
from service.core.tracing import TRACE_RESPONSE_HEADER
from service.grpc.auth import GrpcApiKeyInterceptor
from service.grpc.cameras import camera_health_list
from service.grpc.limits import CallLimiter, ProbeLimiter
from service.grpc.status import GRPC_STATUS, abort_with, grpc_status_of
from service.grpc.v2 import SERVICE_NAME as V2_SERVICE_NAME
from service.grpc.v2 import InferenceServicer

log = logging.getLogger(__name__)

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["FishDreamer"].full_name  # "fishdreamer.v1.FishDreamer"
METHOD_COMPLETE = f"/{SERVICE_NAME}/Complete"
METHOD_STREAM = f"/{SERVICE_NAME}/CompleteStream"
METHOD_MODEL_INFO = f"/{SERVICE_NAME}/GetModelInfo"
# Responses carry up to four PNGs of the input's size, so they may be larger than the request.
MAX_SEND_MESSAGE_BYTES = 256 * 1024 * 1024
FOV_SOURCE_METADATA = "fishdreamer-fov-source"  # trailing metadata of Complete; "fallback": no FoV border found
CLIENT_OPTIONS = [("grpc.max_receive_message_length", MAX_SEND_MESSAGE_BYTES), ("grpc.max_send_message_length", -1)]


# --- translation ---------------------------------------------------------------------------------
MAX_CAMERA_ID = 128  # characters


def to_output_options(message: pb.CompleteRequest) -> OutputOptions:
    """The message's output fields; ``OutputFormatError`` (INVALID_ARGUMENT) names what is supported."""
    return OutputOptions(
        include_label=not message.omit_label,
        include_confidence=message.include_confidence,
        include_source=message.include_source,
        include_completed=not message.omit_completed,
        image_format=(message.image_format or "png").lower(),
        image_quality=message.image_quality or None,
        label_format=(message.label_format or "png").lower(),
    )


def to_completion_request(message: pb.CompleteRequest, deadline: float) -> CompletionRequest:
    if not message.image:
        raise ServiceError(ErrorCode.EMPTY_BODY, "CompleteRequest.image is empty; send the encoded image bytes")
    fov_circle = None
    if message.HasField("fov_circle"):
        circle = message.fov_circle
        fov_circle = checked_fov_circle(circle.cx, circle.cy, circle.r)
    if len(message.camera_id) > MAX_CAMERA_ID:
        raise ServiceError(
            ErrorCode.INVALID_REQUEST, f"camera_id is {len(message.camera_id)} characters; at most {MAX_CAMERA_ID}"
        )
    return CompletionRequest(
        image=message.image,
        fov_circle=fov_circle,
        gt_image=message.gt_image or None,
        gt_label=message.gt_label or None,
        outputs=to_output_options(message),
        camera_id=message.camera_id or None,
        reset_camera=message.reset_camera,
        require_fov=message.require_fov if message.HasField("require_fov") else None,
        deadline=deadline,
    )


def to_completion_metrics(metrics: FrameMetrics) -> pb.CompletionMetrics:
    quality = {
        k: float(v) for k, v in (metrics.quality.model_dump() if metrics.quality else {}).items() if v is not None
    }
    return pb.CompletionMetrics(
        timings_ms=pb.Timings(**metrics.timings_ms.model_dump()),
        batch_size=metrics.batch_size,
        runtime=metrics.runtime,
        device=metrics.device,
        precision=metrics.precision,
        blind_fraction=metrics.blind_fraction,
        completed_fraction=metrics.completed_fraction,
        uncovered_fraction=metrics.uncovered_fraction,
        fov_source=metrics.fov_source,
        source_fractions=pb.SourceFractions(**metrics.source_fractions.model_dump()),
        class_fractions=pb.RegionValues(
            in_fov=metrics.class_fractions.in_fov, beyond_fov=metrics.class_fractions.beyond_fov
        ),
        mean_confidence_in_fov=metrics.mean_confidence.in_fov,  # None leaves the optional field unset
        mean_confidence_beyond_fov=metrics.mean_confidence.beyond_fov,
        quality=quality,
    )


def to_complete_response(result: CompletionResult) -> pb.CompleteResponse:
    outputs = result.outputs
    return pb.CompleteResponse(
        request_id=result.request_id,
        width=result.width,
        height=result.height,
        fov_circle=pb.FovCircle(cx=result.fov_circle.cx, cy=result.fov_circle.cy, r=result.fov_circle.r),
        completed_image_png=(outputs.completed_image_png or b"") if outputs.completed_image_format == "png" else b"",
        completed_image=(outputs.completed_image_png or b"") if outputs.completed_image_format != "png" else b"",
        completed_image_format=outputs.completed_image_format,
        label_png=outputs.label_png or b"",
        label_color_png=outputs.label_color_png or b"",
        confidence_png=outputs.confidence_png or b"",
        source_png=outputs.source_png or b"",
        metrics=to_completion_metrics(result.metrics),
    )


def to_model_info(info: dict[str, Any]) -> pb.ModelInfo:
    provenance = {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True) for k, v in info["provenance"].items()}
    return pb.ModelInfo(
        variant=info["variant"],
        input_size=info["input_size"],
        num_classes=info["num_classes"],
        classes=[pb.ClassInfo(train_id=c["train_id"], name=c["name"], color=c["color"]) for c in info["classes"]],
        runtime=info["runtime"],
        device=info["device"],
        precision=info["precision"],
        provenance=provenance,
        max_batch_size=info["batching"]["max_batch_size"],
        max_batch_delay_ms=info["batching"]["max_batch_delay_ms"],
        max_queue=info["batching"]["max_queue"],
        batch_wait=info["batching"]["batch_wait"],
        runtime_detail=info.get("runtime_detail", ""),
        runtime_selection=info.get("runtime_selection", ""),
    )


def to_frame_error(error: ServiceError) -> pb.FrameError:
    status = GRPC_STATUS[error.code]
    return pb.FrameError(
        code=status.value[0],
        code_name=status.name,
        error=error.code.value,
        detail=error.detail,
        retry_after_s=error.retry_after_s or 0.0,
    )


# --- the servicer --------------------------------------------------------------------------------
def stream_window(settings: Any) -> int:
    """Frames one CompleteStream may have in flight: never more than the server holds at once (max queue),
    or a lone stream would be refused its own frames (queue_full) by admission."""
    return min(settings.stream_max_in_flight, settings.max_queue)


class FishDreamerServicer(pb_grpc.FishDreamerServicer):
    def __init__(self, core: ServingCore) -> None:
        self.core = core
        self.stream_window = stream_window(core.settings)

    def _deadline(self, context: grpc.aio.ServicerContext) -> float:
        return self.core.deadline_after(context.time_remaining())

    async def _abort(
        self, context: grpc.aio.ServicerContext, error: ServiceError, request_id: str | None = None
    ) -> None:
        await abort_with(context, error, request_id)

    async def Complete(self, request: pb.CompleteRequest, context: grpc.aio.ServicerContext) -> pb.CompleteResponse:
        try:
            with self.core.handling(
                transport="grpc",
                route=METHOD_COMPLETE,
                request_id=request.request_id,
                status_of=grpc_status_of,
                trace_carrier=self.core.tracing and dict(context.invocation_metadata() or ()),
            ) as handled:
                # the slot lasts until the answer message is built
                result = await handled.complete(to_completion_request(request, self._deadline(context)))
                trailing = [(FOV_SOURCE_METADATA, result.metrics.fov_source)]
                if handled.trace is not None:
                    trailing.append((TRACE_RESPONSE_HEADER, handled.trace.traceresponse))
                context.set_trailing_metadata(tuple(trailing))
                return to_complete_response(result)
        except ServiceError as error:
            await self._abort(context, error, error.request_id)
            raise  # unreachable: abort raises

    async def CompleteStream(
        self, request_iterator: AsyncIterator[pb.StreamFrame], context: grpc.aio.ServicerContext
    ) -> AsyncIterator[pb.StreamResult]:
        try:
            self.core.check_ready()
        except NotReadyError as exc:
            await self._abort(context, classify(exc))
        results: asyncio.Queue[pb.StreamResult | BaseException | CoreState | None] = asyncio.Queue()
        in_flight = asyncio.Semaphore(self.stream_window)
        tasks: set[asyncio.Task[None]] = set()
        frames_taken = 0

        async def complete_frame(frame: pb.StreamFrame) -> None:
            try:
                # Readiness was checked when the stream opened: frames it already took are served while draining.
                with self.core.handling(
                    transport="grpc",
                    route=METHOD_STREAM,
                    request_id=frame.request.request_id,
                    status_of=grpc_status_of,
                    check_ready=False,
                    trace_carrier=self.core.tracing and dict(context.invocation_metadata() or ()),
                ) as handled:
                    result = await handled.complete(to_completion_request(frame.request, self._deadline(context)))
                    message = pb.StreamResult(frame_id=frame.frame_id, result=to_complete_response(result))
            except ServiceError as error:
                message = pb.StreamResult(frame_id=frame.frame_id, error=to_frame_error(error))
            except BaseException:
                in_flight.release()
                raise
            await results.put(message)  # its window place is given back once the answer was sent

        async def read_frames() -> None:
            nonlocal frames_taken
            try:
                drained = False
                async for frame in _until(request_iterator, self.core.draining):
                    if frame is None:  # shutdown began: no new frames, finish the ones taken
                        drained = True
                        break
                    await in_flight.acquire()  # back-pressure: stop reading while the window is full
                    frames_taken += 1
                    task = asyncio.create_task(complete_frame(frame))
                    tasks.add(task)
                    task.add_done_callback(tasks.discard)
                while tasks:
                    await asyncio.gather(*tasks)
                await results.put(CoreState.DRAINING if drained else None)
            except BaseException as exc:
                await results.put(exc)
                raise

        reader = asyncio.create_task(read_frames())
        try:
            while True:
                item = await results.get()
                if item is None:
                    return
                if isinstance(item, BaseException):
                    raise item
                if item is CoreState.DRAINING:  # every frame taken was answered; the rest go elsewhere
                    log.info("%s ended by shutdown after %d frames", METHOD_STREAM, frames_taken)
                    refusal = classify(NotReadyError(CoreState.DRAINING))
                    detail = (
                        f"{refusal.detail}: {frames_taken} frames were answered on this stream; "
                        "frames without a result were not taken"
                    )
                    await self._abort(context, ServiceError(refusal.code, detail, refusal.retry_after_s))
                # Returns once grpc took the answer, which waits on the client's flow-control window: a
                # client that does not read stops the stream taking frames (at most a window of answers wait).
                yield item
                in_flight.release()
        finally:
            reader.cancel()
            for task in list(tasks):
                task.cancel()

    async def GetModelInfo(self, request: pb.GetModelInfoRequest, context: grpc.aio.ServicerContext) -> pb.ModelInfo:
        try:
            return to_model_info(self.core.model_info())
        except Exception as exc:
            await self._abort(context, classify(exc))
            raise

    async def GetCameraHealth(
        self, request: pb.GetCameraHealthRequest, context: grpc.aio.ServicerContext
    ) -> pb.CameraHealthList:
        try:
            return camera_health_list(self.core.cameras, request)
        except ServiceError as error:
            await self._abort(context, error)
            raise


def _retrieve(future: asyncio.Future[Any]) -> None:
    """Mark the future's exception as seen: its caller (a reset or ended stream) no longer asks for it."""
    if not future.cancelled():
        future.exception()


async def _until(frames: AsyncIterator[pb.StreamFrame], stop: asyncio.Event) -> AsyncIterator[pb.StreamFrame | None]:
    """The stream's frames until it ends, or one ``None`` as soon as ``stop`` is set (even mid-read)."""
    iterator = aiter(frames)
    stopped = asyncio.ensure_future(stop.wait())
    frame: asyncio.Future[pb.StreamFrame] | None = None
    try:
        while True:
            frame = asyncio.ensure_future(anext(iterator))
            frame.add_done_callback(_retrieve)  # a read that fails after we stopped waiting must not log an ERROR
            await asyncio.wait({frame, stopped}, return_when=asyncio.FIRST_COMPLETED)
            if not frame.done():  # a client idling between frames must not hold the shutdown
                frame.cancel()
                yield None
                return
            try:
                yield frame.result()
            except StopAsyncIteration:
                return
            if stopped.done():
                yield None
                return
    finally:
        stopped.cancel()
        if frame is not None and not frame.done():  # the consumer went away mid-read: stop reading too
            frame.cancel()


# --- request parsing -----------------------------------------------------------------------------
class _Unparsable:
    """Stands in for a request message whose bytes did not parse."""

    def __init__(self, reason: str) -> None:
        self.reason = reason


class _UnparsableFrame(Exception):
    """Raised by a stream's request iterator; the handler's own task turns it into the status."""


class MessageGuard(grpc.aio.ServerInterceptor):
    """Bytes that do not parse as the method's request message get INVALID_ARGUMENT with the reason.

    (grpcio itself answers UNKNOWN "Unexpected DecodeError", which reads like a server bug.)
    """

    async def intercept_service(self, continuation: Any, handler_call_details: grpc.HandlerCallDetails) -> Any:
        handler = await continuation(handler_call_details)
        if (
            handler is None
            or handler.request_deserializer is None
            or (
                handler.request_streaming != handler.response_streaming  # no such methods here
            )
        ):
            return handler
        parse, method = handler.request_deserializer, handler_call_details.method

        def guarded_parse(data: bytes) -> Any:
            try:
                return parse(data)
            except Exception as exc:
                return _Unparsable(f"the bytes sent to {method} are not its request message ({exc})")

        if handler.request_streaming:
            behaviour = handler.stream_stream

            async def stream(requests: AsyncIterator[Any], context: grpc.aio.ServicerContext) -> AsyncIterator[Any]:
                async def parsed() -> AsyncIterator[Any]:
                    async for message in requests:
                        if isinstance(message, _Unparsable):
                            # Not context.abort() here: the iterator runs in the servicer's reader task,
                            # and a status sent from there races the handler's own writes.
                            raise _UnparsableFrame(message.reason)
                        yield message

                try:
                    async for response in behaviour(parsed(), context):
                        yield response
                except _UnparsableFrame as exc:
                    await context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(exc))

            return handler._replace(request_deserializer=guarded_parse, stream_stream=stream)
        behaviour = handler.unary_unary

        async def unary(request: Any, context: grpc.aio.ServicerContext) -> Any:
            if isinstance(request, _Unparsable):
                await context.abort(grpc.StatusCode.INVALID_ARGUMENT, request.reason)
            return await behaviour(request, context)

        return handler._replace(request_deserializer=guarded_parse, unary_unary=unary)


# --- the server ----------------------------------------------------------------------------------
def reflection_pool() -> descriptor_pool.DescriptorPool:
    """One pool holding every served file: inference.* lives outside the default pool (see grpc_gen)."""
    pool = descriptor_pool.DescriptorPool()
    for module in (health_pb2, reflection_pb2, pb, model_config_pb2, grpc_service_pb2):
        pool.AddSerializedFile(module.DESCRIPTOR.serialized_pb)
    return pool


class EndedCallLogFilter(logging.Filter):
    """grpc's own ERROR with a traceback for a send on a call that grpc core had already ended, as one WARNING line.

    grpc core ends a call itself when its client cancels it, goes away, or sends a message over
    ``max_body_bytes`` (RESOURCE_EXHAUSTED); the handler learns of it late, and an answer or the final status it
    sends meanwhile fails with ``ExecuteBatchError``, which grpc.aio logs as ``ERROR … Traceback``. On a
    CompleteStream whose first message was over the limit the request stream simply ends early, so the handler
    finishes normally and its status send fails in about a third of such calls. That is the client's doing, not
    the server's: no traceback.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        failed = record.exc_info[0] if record.exc_info else None
        if record.levelno >= logging.ERROR and failed is not None and failed.__name__ == "ExecuteBatchError":
            said = record.getMessage()  # "ExecuteBatchError raised in core by servicer method [/pkg.Service/Method]"
            method = said[said.find("[") + 1 : said.rfind("]")] if "[" in said and said.endswith("]") else "a call"
            record.msg = (
                "%s: the call had ended in grpc core (its client cancelled it, went away or sent a message over "
                "the size limit) before the server's answer or status was sent"
            )
            record.args = (method,)
            record.levelno, record.levelname = logging.WARNING, logging.getLevelName(logging.WARNING)
            record.exc_info, record.exc_text = None, None
        return True


GRPC_AIO_LOGGER = "grpc._cython.cygrpc"  # where grpc.aio logs what a servicer method raised
ENDED_CALL_LOG_FILTER = EndedCallLogFilter()


# Probes and tooling need no key; every other service (fishdreamer.v1, inference, ...) does.
OPEN_GRPC_PREFIXES = ("/grpc.health.v1.Health/", f"/{reflection.SERVICE_NAME}/")


def connection_options(settings: Any) -> list[tuple[str, int]]:
    """grpc core's own guards against hostile connections (channel args; measured in README Reliability)."""
    return [
        # Per connection: every call our limiters could admit, no more. With grpc's default overload protection a
        # reset stream still counts until its handler is done, which bounds an HTTP/2 rapid reset (CVE-2023-44487).
        ("grpc.max_concurrent_streams", settings.grpc_max_concurrent_calls + settings.grpc_max_probe_calls),
        ("grpc.max_allowed_incoming_connections", settings.grpc_max_connections),
        ("grpc.max_connection_idle_ms", round(settings.grpc_connection_idle_s * 1000)),
    ]


class GrpcFrontEnd:
    """The grpc.aio server with the FishDreamer, KServe v2 inference, health and reflection services."""

    def __init__(self, core: ServingCore) -> None:
        self.core = core
        settings = core.settings
        logging.getLogger(GRPC_AIO_LOGGER).addFilter(ENDED_CALL_LOG_FILTER)  # once: the same filter is not added twice
        if stream_window(settings) < settings.stream_max_in_flight:
            log.warning(
                "stream max in flight %d > max queue %d: each CompleteStream keeps at most %d frames in "
                "flight; raise --max-queue or lower --stream-max-in-flight to silence this",
                settings.stream_max_in_flight,
                settings.max_queue,
                stream_window(settings),
            )
        # Outermost: calls in flight are capped before anything else, then the key; neither reads the message.
        interceptors: list[grpc.aio.ServerInterceptor] = [
            ProbeLimiter(settings.grpc_max_probe_calls, OPEN_GRPC_PREFIXES, settings.http_header_timeout_s),
            CallLimiter(settings.grpc_max_concurrent_calls, OPEN_GRPC_PREFIXES),
        ]
        if settings.api_key is not None:  # an unauthenticated caller learns nothing else
            interceptors.append(GrpcApiKeyInterceptor(settings.api_key.get_secret_value(), OPEN_GRPC_PREFIXES))
        interceptors.append(MessageGuard())
        self.server = grpc.aio.server(
            interceptors=interceptors,
            options=[
                ("grpc.max_receive_message_length", settings.max_body_bytes),
                ("grpc.max_send_message_length", MAX_SEND_MESSAGE_BYTES),
                ("grpc.so_reuseport", 0),
                *connection_options(settings),
            ],
        )
        pb_grpc.add_FishDreamerServicer_to_server(FishDreamerServicer(core), self.server)
        grpc_service_pb2_grpc.add_GRPCInferenceServiceServicer_to_server(InferenceServicer(core), self.server)
        self.health = health.aio.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        health_name = health_pb2.DESCRIPTOR.services_by_name["Health"].full_name
        reflection.enable_server_reflection(
            (SERVICE_NAME, V2_SERVICE_NAME, health_name, reflection.SERVICE_NAME), self.server, reflection_pool()
        )
        self.address = f"{settings.grpc_host}:{settings.grpc_port}"
        self.tls = settings.grpc_tls_cert is not None and settings.grpc_tls_key is not None
        if settings.grpc_tls_cert is not None and settings.grpc_tls_key is not None:
            credentials = grpc.ssl_server_credentials(
                [(settings.grpc_tls_key.read_bytes(), settings.grpc_tls_cert.read_bytes())]
            )
            self.port = self.server.add_secure_port(self.address, credentials)
        else:
            self.port = self.server.add_insecure_port(self.address)
        if self.port == 0:
            raise OSError(f"cannot bind gRPC to {self.address}")
        self._health_updates: set[asyncio.Task[None]] = set()
        core.on_state_change(self._follow_state)

    async def start(self) -> None:
        await self._set_health(self.core.state)
        await self.server.start()
        log.info("gRPC listening on %s:%d%s", self.core.settings.grpc_host, self.port, " (TLS)" if self.tls else "")

    def _follow_state(self, state: CoreState) -> None:
        task = asyncio.get_running_loop().create_task(self._set_health(state))
        self._health_updates.add(task)  # keep a reference until it ran
        task.add_done_callback(self._health_updates.discard)

    async def _set_health(self, state: CoreState) -> None:
        serving = (
            health_pb2.HealthCheckResponse.SERVING
            if state is CoreState.READY
            else (health_pb2.HealthCheckResponse.NOT_SERVING)
        )
        for name in ("", SERVICE_NAME, V2_SERVICE_NAME):
            await self.health.set(name, serving)

    async def stop(self, grace_s: float) -> None:
        """Refuse new RPCs, let the running ones finish for up to ``grace_s``."""
        await self.health.enter_graceful_shutdown()
        await self.server.stop(grace_s)
