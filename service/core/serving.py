"""The serving core every front end shares: model, batcher, pipeline, metrics and readiness.

Front ends are thin translators: each request goes through :meth:`ServingCore.handling` (ready
check → admission → complete → classify → observe); errors are classified once here
(:func:`classify`) into the transport-neutral :class:`~service.core.errors.ErrorCode` each front end
maps onto its own status table.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from enum import Enum
from typing import Any

import numpy as np

from model.errors import FishDreamerError, FovError, FovNotFoundError, ImageError, ImageTooLargeError, WeightsError
from model.labels import NUM_CLASSES, VOID, VOID_COLOR
from service.core import cameras, faults
from service.core.batcher import (
    Batcher,
    BatcherClosedError,
    DeadlineExceededError,
    InferenceError,
    QueueFullError,
)
from service.core.errors import ErrorCode, ServiceError
from service.core.memory import MIB, MemoryAccount, declared_pixels, mib, request_footprint
from service.core.metrics import ServiceMetrics
from service.core.pipeline import CompletionPipeline, CompletionRequest, CompletionResult
from service.core.request_context import enter_request, leave_request
from service.core.settings import AUTO_BATCH_SIZE_CPU, AUTO_BATCH_SIZE_CUDA, ServiceSettings
from service.core.tracing import RequestTrace, Tracing

log = logging.getLogger(__name__)


class CoreState(str, Enum):
    STARTING = "starting"  # loading weights / warming up
    READY = "ready"
    STALLED = "stalled"  # a batch has run past stall_timeout_s: a stuck device takes no new traffic
    DRAINING = "draining"  # shutting down: finishing in-flight requests
    FAILED = "failed"  # the model could not be loaded


class NotReadyError(Exception):
    def __init__(self, state: CoreState) -> None:
        reason = {
            CoreState.STARTING: "the model is still loading and warming up; retry in a few seconds",
            CoreState.DRAINING: "the server is shutting down; send the request to another instance",
            CoreState.STALLED: "inference is stalled (a batch has run longer than the stall timeout); send the "
            "request to another instance or retry later",
            CoreState.FAILED: "the model failed to load; see the server log",
        }.get(state, "the server is not ready")
        super().__init__(reason)
        self.state = state


def classify(exc: BaseException) -> ServiceError:
    """Map any exception from the core onto the one error vocabulary of the service."""
    if isinstance(exc, ServiceError):
        return exc
    if isinstance(exc, FovNotFoundError):
        return ServiceError(ErrorCode.FOV_NOT_FOUND, str(exc))
    if isinstance(exc, FovError):
        return ServiceError(ErrorCode.INVALID_FOV_CIRCLE, str(exc))
    if isinstance(exc, ImageTooLargeError):
        return ServiceError(ErrorCode.IMAGE_TOO_LARGE, str(exc))
    if isinstance(exc, ImageError):
        return ServiceError(ErrorCode.INVALID_IMAGE, str(exc))
    if isinstance(exc, QueueFullError):
        return ServiceError(ErrorCode.QUEUE_FULL, str(exc), exc.retry_after_s)
    if isinstance(exc, DeadlineExceededError):
        return ServiceError(ErrorCode.DEADLINE_EXCEEDED, str(exc))
    if isinstance(exc, NotReadyError | BatcherClosedError):
        return ServiceError(ErrorCode.NOT_READY, str(exc), 1.0)
    if isinstance(exc, FishDreamerError):
        return ServiceError(ErrorCode.BAD_REQUEST, str(exc))
    if isinstance(exc, InferenceError):
        return ServiceError(ErrorCode.INFERENCE_FAILED, str(exc))
    log.error("unexpected error", exc_info=exc)
    return ServiceError(ErrorCode.INTERNAL, "internal error; see the server log")


REQUEST_ID_PATTERN = re.compile(r"[A-Za-z0-9._:-]{1,128}")  # safe in logs, HTTP headers and gRPC metadata


def sanitized_request_id(given: str | None) -> str:
    """The caller's request id when it is a sane token (it reaches logs and headers), else a fresh id."""
    return given if given and REQUEST_ID_PATTERN.fullmatch(given) else uuid.uuid4().hex


StatusOf = Callable[[ErrorCode | None], "str | int"]  # a front end's status table (None = success)


class MemoryFullError(QueueFullError):
    """The requests in progress hold so much of the request memory that this image does not fit now."""

    def __init__(self, need_bytes: int, account: MemoryAccount, retry_after_s: float) -> None:
        super().__init__(
            0,
            retry_after_s,
            f"the requests in progress hold {mib(account.held_bytes)} of the {mib(account.budget_bytes)} request "
            f"memory; this image needs {mib(need_bytes)}; retry in {retry_after_s:.0f} s",
        )


class Admission:
    """One request's slot and memory charge, given back once the request is done *and* no stage of it
    still runs on a pool thread (a stage the caller stopped waiting for keeps its memory)."""

    def __init__(self, release: Callable[[], None]) -> None:
        self._release: Callable[[], None] | None = release
        self._running: set[asyncio.Future[Any]] = set()
        self._left = False

    def linger(self, stage: asyncio.Future[Any]) -> None:
        self._running.add(stage)
        stage.add_done_callback(self._stage_done)

    def _stage_done(self, stage: asyncio.Future[Any]) -> None:
        self._running.discard(stage)
        if self._left and not self._running:
            self._give_back()

    def leave(self) -> None:
        self._left = True
        if not self._running:
            self._give_back()

    def _give_back(self) -> None:
        if self._release is not None:
            self._release, release = None, self._release
            release()


class RequestHandling:
    """One request inside :meth:`ServingCore.handling`: its id, and the core's ``complete`` under it."""

    def __init__(self, core: ServingCore, request_id: str) -> None:
        self.core = core
        self.request_id = request_id
        self.batch_sizes: list[int] = []
        self.trace: RequestTrace | None = None  # the request's server span, when tracing is on
        self.admissions = contextlib.ExitStack()  # left when the handling ends: the answer is built by then

    def admit_frames(self, frames: int) -> None:
        """A request that turned out to carry ``frames`` frames: each takes its own admission in
        :meth:`complete`; refuse at once when they cannot all be admitted now."""
        self.core.check_room(frames)

    async def complete(
        self, request: CompletionRequest, *, admitted: Callable[[], None] | None = None
    ) -> CompletionResult:
        """Admit ``request`` by its footprint (``admitted()`` is called once it is), then run it."""
        request.request_id = self.request_id
        request.trace = self.trace
        ticket = self.admissions.enter_context(self.core.admission(self.core.footprint_of(request)))
        request.linger = ticket.linger
        if admitted is not None:
            admitted()
        result = await self.core.complete(request)
        self.batch_sizes.append(result.metrics.batch_size)
        return result


def load_predictor(settings: ServiceSettings) -> Any:
    """The model the settings name (embedded default weights when none is given)."""
    from model.predictor import Predictor

    predictor = Predictor.load(
        weights_path=settings.weights,
        runtime=settings.runtime,
        device=settings.device,
        precision=settings.precision,
        threads=settings.inference_threads,
    )
    if settings.blend != "weights":
        predictor.set_blend_mode(settings.blend)
    return predictor


def check_weights(settings: ServiceSettings) -> None:
    """Fail fast (before binding any port) when the weights cannot be found or read."""
    from model.weights import EMBEDDED_DEFAULT, TENSORS_FILE, read_weights_info

    if settings.weights is None and not (EMBEDDED_DEFAULT / TENSORS_FILE).exists():
        raise WeightsError(
            f"the embedded default weights are missing from {EMBEDDED_DEFAULT}; pass --weights DIR "
            "(or FISHDREAMER_WEIGHTS) pointing at a weights directory"
        )
    read_weights_info(settings.weights or EMBEDDED_DEFAULT)


class ServingCore:
    """One model instance behind one batcher; the state machine starting → ready → draining."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.metrics = ServiceMetrics(settings.max_batch_size or max(AUTO_BATCH_SIZE_CPU, AUTO_BATCH_SIZE_CUDA))
        self.max_batch_size = settings.max_batch_size  # resolved on the loaded model's device in start()
        self.state = CoreState.STARTING
        self.predictor: Any = None
        self.batcher: Batcher | None = None
        self.pipeline: CompletionPipeline | None = None
        self.started_at = time.time()
        self._ready_listeners: list[Any] = []
        self._in_flight = 0  # requests holding an admission slot: decoding, queued, in the model, encoding
        self.body_buffer = MemoryAccount("body buffer", settings.max_body_buffer_mib * MIB)
        self.request_memory = MemoryAccount("request memory", settings.max_request_memory_mib * MIB)
        self.metrics.track_accounts((self.body_buffer, self.request_memory))
        self.model_size = 0  # the model's input side, known once it is loaded
        self.draining = asyncio.Event()  # set once shutdown begins: open streams stop reading frames
        self._watchdog: asyncio.Task[None] | None = None
        self.tracing: Tracing | None = Tracing.from_environment()  # None unless OTEL_* turns traces on
        self.cameras = cameras.CameraHealth(
            settings.camera_health_max_cameras,
            drift_px=settings.camera_drift_px,
            redetect_every=settings.camera_redetect_every,
            registry=self.metrics.registry,
        )

    @property
    def ready(self) -> bool:
        return self.state is CoreState.READY

    def on_state_change(self, listener: Any) -> None:
        """``listener(state)`` is called on every state change (gRPC health follows readiness)."""
        self._ready_listeners.append(listener)

    def _set_state(self, state: CoreState) -> None:
        self.state = state
        if state is CoreState.DRAINING:
            self.draining.set()
        self.metrics.ready.set(1.0 if state is CoreState.READY else 0.0)
        for listener in self._ready_listeners:
            listener(state)

    async def start(self, predictor: Any | None = None) -> None:
        """Load the model (unless given), start the batcher, warm up, then report ready."""
        try:
            self.predictor = predictor or await asyncio.to_thread(load_predictor, self.settings)
            settings = self.settings
            self.max_batch_size = settings.batch_size_for(self.predictor.spec.device)
            if settings.max_queue < self.max_batch_size:
                log.warning(
                    "max queue %d < max batch %d: batches never fill; raise --max-queue to at least %d or "
                    "lower --max-batch-size",
                    settings.max_queue,
                    self.max_batch_size,
                    self.max_batch_size,
                )
            self.model_size = int(self.predictor.spec.input_size)
            largest = request_footprint(settings.max_body_bytes, settings.max_pixels, self.model_size)
            if largest > self.request_memory.budget_bytes:
                raise ValueError(
                    f"an image of max_pixels ({settings.max_pixels}) needs {mib(largest)} of request memory, more "
                    f"than max_request_memory_mib ({settings.max_request_memory_mib}): it could never be served; "
                    f"raise --max-request-memory-mib to at least {-(-largest // MIB)} or lower --max-pixels"
                )
            injector = faults.from_environment(self.predictor.run_batch)  # None unless a fault test asks
            self.batcher = Batcher(
                injector or self.predictor.run_batch,
                max_batch_size=self.max_batch_size,
                max_delay_s=settings.max_batch_delay_s,
                max_queue=settings.max_queue,
                wait=settings.batch_wait,
                on_batch=self.metrics.observe_batch,
                on_drop=self.metrics.observe_drop,
            )
            self.metrics.track_queue_depth(lambda: self.batcher.queue_depth if self.batcher else 0)
            if self.tracing is not None:
                self.batcher.on_batch_links = self.tracing.batch
            self.batcher.start()
            shape = (self.predictor.spec.input_channels, self.predictor.spec.input_size, self.predictor.spec.input_size)
            await self.batcher.warm_up(np.zeros(shape, dtype=np.float32), settings.warmup_batches)
            self.settings, notes = settings.fitted_to_batch(self.batcher.last_batch_s)
            for note in notes:
                log.warning("timeouts for this model's speed: %s", note)
            if injector is not None:
                self.predictor.finish = injector.wrap_finish(self.predictor.finish)
                injector.arm()  # warm-up batches are never faulted
            self.pipeline = CompletionPipeline(
                self.predictor,
                self.batcher,
                max_pixels=settings.max_pixels,
                threads=settings.stage_threads,
                spare_threads=settings.spare_threads,
            )
        except Exception:
            self._set_state(CoreState.FAILED)
            raise
        self._set_state(CoreState.READY)
        self._watchdog = asyncio.get_running_loop().create_task(self._watch_for_stalls(), name="fishdreamer-watchdog")
        spec = self.predictor.spec
        log.info(
            "ready: %s %d px on %s/%s/%s (%s; %s), max batch %d, max delay %.1f ms (wait: %s), queue %d, "
            "%d stage threads, request timeout %g s, stall timeout %g s",
            spec.variant,
            spec.input_size,
            spec.runtime,
            spec.device,
            spec.precision,
            spec.runtime_selection,
            spec.runtime_detail,
            self.max_batch_size,
            settings.max_batch_delay_ms,
            settings.batch_wait,
            settings.max_queue,
            settings.stage_threads,
            self.settings.request_timeout_s,
            self.settings.stall_timeout_s,
        )

    async def _watch_for_stalls(self) -> None:
        """READY ⇄ STALLED as the running batch passes the stall timeout and later finishes."""
        limit = self.settings.stall_timeout_s
        while self.batcher is not None:
            await asyncio.sleep(min(1.0, max(0.05, limit / 4)))
            running = self.batcher.running_for_s()
            if self.state is CoreState.READY and running > limit:
                log.error(
                    "inference stalled: a batch has run for %.1f s (stall timeout %.1f s); not ready", running, limit
                )
                self._set_state(CoreState.STALLED)
            elif self.state is CoreState.STALLED and running <= limit:
                log.warning("inference recovered: the stalled batch finished; ready again")
                self._set_state(CoreState.READY)

    def begin_drain(self) -> None:
        """Readiness goes false; requests already inside keep being served."""
        if self.state in (CoreState.READY, CoreState.STARTING, CoreState.STALLED):
            self._set_state(CoreState.DRAINING)

    async def close(self, timeout_s: float | None = None) -> bool:
        """After the transports finished their in-flight requests: finish the queue, stop threads.

        False when the model thread or a stage thread did not finish within ``timeout_s`` (a stuck
        device, a stuck decode): the caller should exit without waiting for it.
        """
        self.begin_drain()
        if self._watchdog is not None:
            self._watchdog.cancel()
        loop = asyncio.get_running_loop()
        deadline = None if timeout_s is None else loop.time() + timeout_s
        try:
            if self.batcher is not None:
                await asyncio.wait_for(self.batcher.close(), timeout_s)
            if self.pipeline is not None:
                # a stage stuck on a pool thread (a slow decode) is bounded by the same grace as the model
                left = None if deadline is None else max(0.0, deadline - loop.time())
                await asyncio.wait_for(asyncio.to_thread(self.pipeline.close), left)
        except asyncio.TimeoutError:  # TimeoutError itself only from 3.11; we support 3.10
            return False
        finally:
            if self.tracing is not None:
                await asyncio.to_thread(self.tracing.shutdown)  # the last spans leave before the process does
        return True

    @property
    def capacity(self) -> int:
        """Requests the core holds at once, wherever they are: decoding, queued, in the model, encoding."""
        return self.settings.max_queue

    def _retry_after_s(self) -> float:
        return self.batcher.retry_after_s() if self.batcher else 1.0

    def check_room(self, frames: int = 1) -> None:
        """``QueueFullError`` unless ``frames`` slots are free now: a full server refuses before it reads a body."""
        if self._in_flight + frames > self.capacity:
            raise QueueFullError(self._in_flight, self._retry_after_s())

    def footprint_of(self, request: CompletionRequest) -> int:
        """The request memory ``request`` needs, from its encoded sizes and the pixels its headers declare."""
        pixels = 0
        for data in (request.image, request.gt_image, request.gt_label):
            declared = declared_pixels(data)
            pixels += declared if declared <= self.settings.max_pixels else 0  # refused from its header
        encoded = sum(len(data) for data in (request.image, request.gt_image, request.gt_label) if data)
        return request_footprint(encoded, pixels, self.model_size)

    @contextlib.contextmanager
    def admission(self, footprint_bytes: int = 0) -> Iterator[Admission]:
        """Hold one of the ``max_queue`` slots and ``footprint_bytes`` of request memory until the request is
        done; ``QueueFullError`` at once if either is short.

        A slot spans decoding, the queue, the model and encoding, so at most ``max_queue`` requests are
        there, and together they account for at most ``max_request_memory_mib`` — peak memory is at
        most the idle footprint plus that and the body buffer, whatever the frames' sizes.
        """
        self.check_room()
        if not self.request_memory.try_charge(footprint_bytes):
            raise MemoryFullError(footprint_bytes, self.request_memory, self._retry_after_s())
        self._in_flight += 1

        def release() -> None:
            self._in_flight -= 1
            self.request_memory.release(footprint_bytes)

        ticket = Admission(release)
        try:
            yield ticket
        finally:
            ticket.leave()

    async def complete(self, request: CompletionRequest) -> CompletionResult:
        """Run one admitted request (the caller holds an :meth:`admission` slot)."""
        # While draining, requests that already reached a handler are still served (none is lost);
        # the transports stop taking new ones.
        if self.pipeline is None or self.state not in (CoreState.READY, CoreState.DRAINING):
            raise NotReadyError(self.state)
        if request.require_fov is None:  # the request did not say: the server's setting decides
            request.require_fov = self.settings.require_fov
        cameras.before_frame(
            self.cameras, self.predictor, request.camera_id, request.fov_circle is not None, request.reset_camera
        )
        try:
            result = await self.pipeline.run(request)
        except FovNotFoundError:  # require_fov refused it: for the camera's health, a fallback
            cameras.after_frame(self.cameras, request.camera_id, None)
            raise
        cameras.after_frame(self.cameras, request.camera_id, result)
        self.metrics.queue_wait.observe(result.metrics.timings_ms.queue_wait / 1000.0)
        self.metrics.fov_circles.labels(source=result.metrics.fov_source).inc()
        if request.trace is not None:
            request.trace.set(
                frame_bytes=len(request.image),
                frame_width=result.width,
                frame_height=result.height,
                batch_size=result.metrics.batch_size,
                runtime=result.metrics.runtime,
                fov_source=result.metrics.fov_source,
                camera_id=request.camera_id,
            )
        return result

    def check_ready(self) -> None:
        if not self.ready:
            raise NotReadyError(self.state)

    @contextlib.contextmanager
    def handling(
        self,
        *,
        transport: str,
        route: str,
        request_id: str | None,
        status_of: StatusOf,
        check_ready: bool = True,
        trace_carrier: Mapping[str, Any] | None = None,
    ) -> Iterator[RequestHandling]:
        """Every front end's request lifecycle: ready check → room check → (body read by the front end) →
        admission → complete → classify → observe.

        A full server refuses before the body runs; :meth:`RequestHandling.complete` takes the
        admission (slot + memory) once the request's bytes are in, and it lasts until the body of
        this ``with`` has built the answer. Any exception leaves as a classified
        :class:`ServiceError` (cancellation stays a cancellation), and the outcome is counted under
        ``route`` with the front end's status (``status_of``) and logged with the request id.
        With tracing on, it is one server span (a child of ``trace_carrier``'s W3C ``traceparent``).
        """
        started = time.perf_counter()
        handling = RequestHandling(self, sanitized_request_id(request_id))
        if self.tracing is not None:
            handling.trace = self.tracing.request(transport, route, trace_carrier)
        log_ids = enter_request(handling.request_id, handling.trace.trace_id if handling.trace else None)
        outcome: ErrorCode | None = None
        try:
            if check_ready:
                self.check_ready()
            self.check_room()
            with handling.admissions:
                yield handling
        except asyncio.CancelledError:
            outcome = ErrorCode.CLIENT_DISCONNECTED
            raise
        except Exception as exc:
            error = classify(exc)
            error.request_id = handling.request_id
            outcome = error.code
            if error.server_fault:  # the server's fault: log it under the id the caller is given
                log.error(
                    "request %s failed: %s",
                    handling.request_id,
                    error.detail,
                    extra={"request_id": handling.request_id},
                )
            if error is exc:
                raise
            raise error from None
        finally:
            elapsed = time.perf_counter() - started
            status = status_of(outcome)
            self.metrics.observe_request(route, status, elapsed)
            log.info(
                "%s %s %.1f ms",
                route,
                status,
                elapsed * 1000,
                extra={
                    "transport": transport,
                    "route": route,
                    "status": status,
                    "latency_ms": round(elapsed * 1000, 2),
                    "request_id": handling.request_id,
                },
            )
            if handling.trace is not None:
                handling.trace.end(status, outcome.value if outcome else None)
            leave_request(log_ids)

    def deadline_after(self, seconds: float | None) -> float:
        """Loop-time deadline: the caller's budget capped by the configured request timeout."""
        budget = self.settings.request_timeout_s if seconds is None else min(seconds, self.settings.request_timeout_s)
        return asyncio.get_running_loop().time() + budget

    def model_info(self) -> dict[str, Any]:
        if self.predictor is None:
            raise NotReadyError(self.state)
        spec = self.predictor.spec
        palette = [list(map(int, color)) for color in spec.palette]
        classes = [
            {
                # void is the model's channel 19 but 255 in every label PNG: give the value a client reads
                "train_id": VOID if index >= NUM_CLASSES else index,
                "name": name,
                "color": palette[index] if index < len(palette) else list(VOID_COLOR),
            }
            for index, name in enumerate(spec.class_names)
        ]
        return {
            "variant": spec.variant,
            "input_size": int(spec.input_size),
            "num_classes": int(spec.num_classes),
            "classes": classes,
            "palette": [entry["color"] for entry in classes],  # palette[i] is classes[i]'s colour
            "runtime": spec.runtime,
            "device": spec.device,
            "precision": spec.precision,
            "blend": self.predictor.blend.mode,
            "runtime_detail": spec.runtime_detail,
            "runtime_selection": spec.runtime_selection,
            "provenance": {str(k): v for k, v in dict(spec.provenance or {}).items()},
            "batching": {
                "max_batch_size": self.max_batch_size,
                "max_batch_delay_ms": self.settings.max_batch_delay_ms,
                "batch_wait": self.settings.batch_wait,
                "max_queue": self.settings.max_queue,
            },
            "limits": {"max_body_bytes": self.settings.max_body_bytes, "max_pixels": self.settings.max_pixels},
        }
