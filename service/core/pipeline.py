"""The request lifecycle as named stages: decode → prepare → batch/infer → finish → encode.

Each stage is a plain function of its inputs (testable alone). :class:`CompletionPipeline` runs
decode+prepare and finish+encode on a thread pool and the model through the shared
:class:`~service.core.batcher.Batcher`, so the event loop only ever waits. Every stage is timed.
"""

from __future__ import annotations

import asyncio
import math
import time
import unicodedata
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from model.encode import check_format, encode_grey_png, encode_image, encode_palette_png
from model.errors import FishDreamerError, FovError, FovNotFoundError, ImageError
from model.frame import Completion, FovCircle, PreparedFrame
from model.frame_decode import DecodedFrame, decode_frame
from model.imageio import decode_image, decode_label_png
from model.labels import NUM_CLASSES, VOID
from model.spare import SpareCores, beside
from service.core.batcher import Batcher, DeadlineExceededError, InferenceError, InferenceResult
from service.core.frame_metrics import TIMING_KEYS, FrameMetrics

COMPLETED_FORMATS = ("png", "jpeg", "webp", "raw")  # raw: the uint8 RGB bytes, row-major [H, W, 3]
# What each label_format returns: the error for an unknown one lists them, so a caller need not look them up.
LABEL_FORMAT_MEANINGS = {
    "png": "trainId label_png + RGB label_color_png (the default)",
    "palette": "one 8-bit palette PNG in label_png that is both",
    "gray": "label_png only",
    "color": "label_color_png only",
    "none": "no labels",
}
LABEL_FORMATS = tuple(LABEL_FORMAT_MEANINGS)


class UnknownCameraError(FishDreamerError):
    """A reset was asked for a camera whose FoV circle is not cached."""


class OutputFormatError(FishDreamerError):
    """An output format or quality the service cannot produce."""


class CameraIdError(FishDreamerError):
    """A camera_id that could not be named back: control or invisible format characters in it."""


_UNNAMEABLE = {"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"}  # control, format (e.g. RTL override), unassigned…


def check_camera_id(camera_id: str | None) -> None:
    """Refuse a camera_id that logs, metrics and ``GET /v1/cameras/{id}`` could not show as it was sent."""
    if camera_id is None:
        return
    bad = next((c for c in camera_id if unicodedata.category(c) in _UNNAMEABLE or c == "\ufffd"), None)
    if bad == "\ufffd":  # what a decoder puts for bytes that were not UTF-8: two such cameras would be one
        raise CameraIdError("camera_id holds U+FFFD, which stands in for bytes that are not UTF-8; send it as UTF-8")
    if bad is not None:
        raise CameraIdError(
            f"camera_id holds the character U+{ord(bad):04X} ({unicodedata.category(bad)}); use visible "
            "characters, e.g. letters, digits and . _ - : /"
        )
    if camera_id != camera_id.strip():  # "cam 1" and "cam 1 " would be two cameras that read the same
        raise CameraIdError(f"camera_id {camera_id[:40]!r} starts or ends with white space; send it trimmed")


@dataclass(frozen=True)
class OutputOptions:
    """Which outputs a caller wants, and in which form (encoding is a large share of the CPU cost)."""

    include_label: bool = True  # False = label_format "none" (the older switch)
    include_confidence: bool = False
    include_source: bool = False  # the source map: 0 observed, 1 model, 2 classical fill (model.blend)
    include_completed: bool = True
    include_label_color: bool = True  # with include_label: lets a caller take the label map without its rendering
    raw: frozenset[str] = frozenset()  # of OUTPUT_NAMES: returned as uint8 arrays instead of encoded
    image_format: str = "png"  # the completed image: one of COMPLETED_FORMATS
    image_quality: int | None = None  # jpeg / webp, 1-100; None = the encoder's default
    label_format: str = "png"  # one of LABEL_FORMATS

    def __post_init__(self) -> None:
        if self.image_format not in COMPLETED_FORMATS:
            raise OutputFormatError(
                f"completed image format {self.image_format!r} is not supported; use one of "
                f"{', '.join(COMPLETED_FORMATS)}"
            )
        if self.image_quality is not None and not (
            self.image_format in ("jpeg", "webp") and 1 <= self.image_quality <= 100
        ):
            raise OutputFormatError(
                f"image_quality={self.image_quality}: a quality is 1..100 and applies to jpeg and webp only"
            )
        if self.label_format not in LABEL_FORMATS:
            raise OutputFormatError(
                f"label format {self.label_format!r} is not supported; use "
                + "; ".join(f"{name} ({meaning})" for name, meaning in LABEL_FORMAT_MEANINGS.items())
            )

    @property
    def labels(self) -> str:
        return self.label_format if self.include_label else "none"


OUTPUT_NAMES = ("completed_image", "label", "label_color", "confidence", "source")


@dataclass
class CompletionRequest:
    """One frame to complete, as bytes from any transport."""

    image: bytes
    fov_circle: FovCircle | None = None
    gt_image: bytes | None = None  # the complete (unmasked) image, same size as ``image``
    gt_label: bytes | None = None  # trainId label map PNG (255 = void), same size as ``image``
    outputs: OutputOptions = field(default_factory=OutputOptions)
    camera_id: str | None = None  # frames of one camera (or stream) share one detected FoV circle
    reset_camera: bool = False  # forget camera_id's circle first (the lens moved); unknown id = error
    require_fov: bool | None = None  # refuse a frame with no FoV border (fallback); None = the server's setting
    request_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    deadline: float | None = None  # ``loop.time()`` seconds
    # Given a stage still running on a pool thread after the caller stopped waiting (deadline, cancel):
    # the request's admission stays held until it ends, so its memory stays accounted.
    linger: Callable[[asyncio.Future[Any]], None] | None = None
    trace: Any = None  # a service.core.tracing.RequestTrace: the stages become its child spans

    def __post_init__(self) -> None:
        check_camera_id(self.camera_id)


@dataclass
class DecodedRequest:
    frame: DecodedFrame
    gt_image: np.ndarray | None
    gt_label: np.ndarray | None


@dataclass
class EncodedOutputs:
    completed_image_png: bytes | None  # in ``completed_image_format`` (the name is the wire field's)
    label_png: bytes | None
    label_color_png: bytes | None
    confidence_png: bytes | None
    completed_image_format: str = "png"
    source_png: bytes | None = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict)  # the outputs asked for raw, by OUTPUT_NAMES


@dataclass
class CompletionResult:
    """What every front end turns into its wire format (JSON or protobuf)."""

    request_id: str
    width: int
    height: int
    fov_circle: FovCircle
    outputs: EncodedOutputs
    metrics: FrameMetrics


def checked_fov_circle(cx: float, cy: float, r: float) -> FovCircle:
    """A caller's FoV circle, refused early (before decoding) when it cannot be valid for any image."""
    for name, value in (("cx", cx), ("cy", cy), ("r", r)):
        if not math.isfinite(value):
            raise FovError(f"FoV circle {name}={value} must be a finite number of pixels")
    if r <= 0:
        raise FovError(f"FoV circle radius r={r} must be positive (pixels)")
    return FovCircle(float(cx), float(cy), float(r))


# --- the stages ----------------------------------------------------------------------------------
def reset_camera_stage(predictor: Any, request: CompletionRequest) -> None:
    """Forget the camera's cached FoV circle when asked (before any decoding); unknown ids are refused."""
    if not request.reset_camera:
        return
    if request.camera_id is None:
        raise UnknownCameraError("reset_camera needs a camera_id: name the camera whose FoV circle to forget")
    if not predictor.fov_cache.reset(request.camera_id):
        raise UnknownCameraError(
            f"camera_id {request.camera_id!r} has no cached FoV circle to reset; send the frame without reset "
            "(its circle is detected and cached)"
        )


def _check_train_ids(labels: np.ndarray) -> None:
    """Refuse a ground-truth map that is not trainIds: its quality metrics would be silently empty or wrong."""
    counts = np.bincount(labels.ravel(), minlength=256)
    stray = np.flatnonzero(counts[NUM_CLASSES:VOID]) + NUM_CLASSES
    if stray.size:
        raise ImageError(
            f"gt_label holds values {', '.join(map(str, stray[:5]))}{'…' if stray.size > 5 else ''}, which are no "
            f"trainId: send Cityscapes trainIds 0..{NUM_CLASSES - 1} with {VOID} for void (a labelIds map needs "
            "converting first)"
        )


def decode_stage(request: CompletionRequest, max_pixels: int, model_size: int | None = None) -> DecodedRequest:
    """Bytes → RGB frame (+ ground truth), refusing unusable input with ``ImageError``.

    With ``model_size``, large JPEGs are also decoded at reduced scale for the model, and their full
    resolution only when pixels go back to the caller (the completed image) or ground truth came along.
    """
    wants_pixels = request.outputs.include_completed or bool(request.gt_image)
    frame = decode_frame(request.image, max_pixels, model_size=model_size, full_resolution=wants_pixels)
    gt_image = gt_label = None
    if request.gt_image:
        gt_image = np.asarray(decode_image(request.gt_image, max_pixels), dtype=np.uint8)
        _check_same_size("gt_image", gt_image.shape[1], gt_image.shape[0], frame)
    if request.gt_label:
        gt_label = decode_label_png(request.gt_label, max_pixels)
        _check_same_size("gt_label", gt_label.shape[1], gt_label.shape[0], frame)
        _check_train_ids(gt_label)
    return DecodedRequest(frame, gt_image, gt_label)


def prepare_stage(
    predictor: Any,
    decoded: DecodedRequest,
    fov_circle: FovCircle | None,
    camera_id: str | None = None,
    require_fov: bool | None = False,
) -> PreparedFrame:
    """Frame → model canvas (FoV circle given, cached for the camera, or found; blind area zeroed)."""
    prepared = predictor.prepare(decoded.frame, fov_circle, camera=camera_id)
    if require_fov and prepared.geometry.fov_source == "fallback":
        raise FovNotFoundError(
            "no fisheye border was found in this image (a plain photo or a blank frame?) and require_fov is set; "
            "send a fisheye camera's frame, give its FoV circle (cx, cy, r), or leave require_fov off to have the "
            "inscribed circle assumed"
        )
    return prepared


def finish_stage(
    predictor: Any, prepared: PreparedFrame, inference: InferenceResult, spare: SpareCores | None = None
) -> Completion:
    """Raw network output → completion in the input's geometry (observed pixels kept); ``spare``: see model.spare."""
    if spare is None:
        return predictor.finish(prepared, inference.image, inference.logits)
    return predictor.finish(prepared, inference.image, inference.logits, spare)


def summarize_stage(predictor: Any, completion: Completion, decoded: DecodedRequest) -> dict[str, Any]:
    """Per-frame statistics in :class:`FrameMetrics`' shape, plus quality when ground truth came along."""
    from model.postprocess import summarize

    summary = summarize(completion)
    stats = {
        "fov_source": summary["fov_source"],  # "fallback": no border found, the inscribed circle assumed
        "blind_fraction": summary["blind_fraction"],
        "completed_fraction": summary["completed_fraction"],
        "uncovered_fraction": summary["uncovered_fraction"],
        "source_fractions": summary["source_fractions"],
        "class_fractions": {
            "in_fov": summary["class_fractions_in_fov"],
            "beyond_fov": summary["class_fractions_beyond_fov"],
        },
        "mean_confidence": {
            "in_fov": summary["mean_confidence_in_fov"],
            "beyond_fov": summary["mean_confidence_beyond_fov"],
        },
        "quality": None,
    }
    if decoded.gt_image is not None or decoded.gt_label is not None:
        stats["quality"] = quality_stage(completion, decoded)
    return stats


def quality_stage(completion: Completion, decoded: DecodedRequest) -> dict[str, float | None]:
    """Quality against ground truth, with ``model.metrics``' conventions (PSNR in dB, mIoU in %).

    From ``gt_image``: psnr, ssim (whole frame) and psnr_blind, ssim_blind (the blind area). From
    ``gt_label``: miou, miou_in_fov, miou_beyond_fov and pixel_accuracy. None where not computable.
    """
    from model.metrics import combined, fov_confusions, image_scores

    quality: dict[str, float | None] = {}
    if decoded.gt_image is not None:
        quality.update(image_scores(decoded.gt_image, completion.completed_image, completion.blind_mask))
    if decoded.gt_label is not None:
        in_fov, beyond_fov = fov_confusions(decoded.gt_label, completion.label_map, completion.blind_mask)
        whole = combined(in_fov, beyond_fov)
        for name, confusion in (("miou", whole), ("miou_in_fov", in_fov), ("miou_beyond_fov", beyond_fov)):
            quality[name] = _percent(confusion.miou())
        quality["pixel_accuracy"] = _percent(whole.pixel_accuracy())
    return quality


def _percent(fraction: float) -> float | None:
    return None if math.isnan(fraction) else 100.0 * fraction


def _encode_completed(completion: Completion, options: OutputOptions) -> bytes | None:
    if not options.include_completed or completion.completed_image is None:
        return None
    if options.image_format == "raw":
        return completion.completed_image.tobytes()  # row-major uint8 [H, W, 3]: no codec at either end
    return encode_image(completion.completed_image, check_format(options.image_format), options.image_quality)


def encode_stage(completion: Completion, options: OutputOptions, spare: SpareCores | None = None) -> EncodedOutputs:
    """Completion arrays → the outputs the caller asked for: encoded, or uint8 arrays for those in ``options.raw``.

    ``spare``: the small outputs are encoded there while this thread encodes the completed image.
    """
    small = beside(spare, _encode_small, completion, options)
    image, arrays = None, {}
    if "completed_image" not in options.raw:
        image = _encode_completed(completion, options)
    elif options.include_completed and completion.completed_image is not None:
        arrays["completed_image"] = completion.completed_image
    encoded, small_arrays = small.result()
    arrays.update(small_arrays)
    return EncodedOutputs(
        completed_image_png=image,
        label_png=encoded.get("label"),
        label_color_png=encoded.get("label_color"),
        confidence_png=encoded.get("confidence"),
        completed_image_format=options.image_format,
        arrays=arrays,
        source_png=encoded.get("source"),
    )


def _encode_small(completion: Completion, options: OutputOptions) -> tuple[dict[str, bytes], dict[str, np.ndarray]]:
    """Every wanted output but the completed image: (encoded, raw arrays)."""
    labels = options.labels
    wanted = {
        "label": labels in ("png", "gray", "palette"),
        "label_color": labels in ("png", "color") and options.include_label_color,
        "confidence": options.include_confidence,
        "source": options.include_source and completion.source_map is not None,
    }
    encoded: dict[str, bytes] = {}
    arrays: dict[str, np.ndarray] = {}
    for name, want in wanted.items():
        if not want:
            continue
        if name in options.raw:
            arrays[name] = _output_array(completion, name)
        elif name == "label":
            encoder = encode_palette_png if labels == "palette" else encode_grey_png
            encoded[name] = encoder(completion.label_map)
        elif name == "label_color":
            encoded[name] = encode_image(completion.label_color, "png")
        else:
            encoded[name] = encode_grey_png(_output_array(completion, name))
    return encoded, arrays


def _output_array(completion: Completion, name: str) -> np.ndarray:
    if name == "completed_image":
        return completion.completed_image
    if name == "label":
        return completion.label_map
    if name == "label_color":
        return completion.label_color
    if name == "source":
        return completion.source_map
    return np.clip(np.rint(completion.confidence * 255.0), 0, 255).astype(np.uint8)


def _check_same_size(name: str, width: int, height: int, frame: DecodedFrame) -> None:
    if (width, height) != (frame.width, frame.height):
        raise ImageError(
            f"{name} is {width}×{height} px but the image is {frame.width}×{frame.height} px; "
            "ground truth must match the image pixel for pixel"
        )


def complete_now(predictor: Any, request: CompletionRequest, max_pixels: int) -> CompletionResult:
    """All stages in the calling thread, batch of one (the in-process CLI path; no server)."""
    result = complete_batch_now(predictor, [request], max_pixels)[0]
    if isinstance(result, Exception):
        raise result
    return result


def complete_batch_now(
    predictor: Any, requests: list[CompletionRequest], max_pixels: int
) -> list[CompletionResult | Exception]:
    """All stages in the calling thread, the frames that decode in one model batch (batch engines, CLI).

    A frame that fails (undecodable, bad FoV circle, or its batch's inference) gets its exception in
    its place; the others still complete.
    """
    results: list[CompletionResult | Exception | None] = [None] * len(requests)
    started = [time.perf_counter()] * len(requests)
    timings: list[dict[str, float]] = [{} for _ in requests]
    ready: list[tuple[int, DecodedRequest, PreparedFrame]] = []
    for index, request in enumerate(requests):
        started[index] = t0 = time.perf_counter()
        try:
            reset_camera_stage(predictor, request)
            decoded = decode_stage(request, max_pixels, predictor.spec.input_size)
            t1 = time.perf_counter()
            prepared = prepare_stage(predictor, decoded, request.fov_circle, request.camera_id, request.require_fov)
        except FishDreamerError as exc:
            results[index] = exc
            continue
        timings[index].update(decode=t1 - t0, prepare=time.perf_counter() - t1)
        ready.append((index, decoded, prepared))
    if ready:
        t0 = time.perf_counter()
        try:
            images, logits = predictor.run_batch(np.stack([prepared.model_input for _, _, prepared in ready]))
        except Exception as exc:  # the batch's failure is each of its frames' failure, never the caller's
            for index, _, _ in ready:
                results[index] = InferenceError(f"inference failed: {exc}")
            ready = []
        inference_s = time.perf_counter() - t0
    for position, (index, decoded, prepared) in enumerate(ready):
        inference = InferenceResult(images[position], logits[position], len(ready), 0.0, inference_s)
        timings[index]["inference"] = inference_s
        t0 = time.perf_counter()
        completion = finish_stage(predictor, prepared, inference)
        summary = summarize_stage(predictor, completion, decoded)
        t1 = time.perf_counter()
        outputs = encode_stage(completion, requests[index].outputs)
        timings[index].update(postprocess=t1 - t0, encode=time.perf_counter() - t1)
        timings[index]["total"] = time.perf_counter() - started[index]
        results[index] = _result(predictor, requests[index], completion, outputs, summary, timings[index], len(ready))
    assert all(result is not None for result in results)
    return results  # type: ignore[return-value]


def _result(
    predictor: Any,
    request: CompletionRequest,
    completion: Completion,
    outputs: EncodedOutputs,
    summary: dict[str, Any],
    timings: dict[str, float],
    batch_size: int,
) -> CompletionResult:
    spec = predictor.spec
    metrics = FrameMetrics.model_validate(
        {
            "timings_ms": {key: round(timings.get(key, 0.0) * 1000.0, 3) for key in TIMING_KEYS},
            "batch_size": batch_size,
            "runtime": spec.runtime,
            "device": spec.device,
            "precision": spec.precision,
            **summary,
        }
    )
    height, width = completion.label_map.shape[:2]
    return CompletionResult(request.request_id, width, height, completion.fov_circle, outputs, metrics)


# --- the orchestration ---------------------------------------------------------------------------
class CompletionPipeline:
    """Runs the stages for one request; CPU stages on a thread pool, inference on the batcher."""

    def __init__(
        self, predictor: Any, batcher: Batcher, *, max_pixels: int, threads: int, spare_threads: int = 0
    ) -> None:
        self.predictor = predictor
        self.batcher = batcher
        self.max_pixels = max_pixels
        self._threads = threads
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="fishdreamer-stage")
        self._spare = SpareCores(spare_threads) if spare_threads else None
        self._in_flight = 0  # requests between arrival and answer (the event loop's thread alone counts them)
        # The stage threads are the parallelism: OpenCV's own worker pool inside each stage would put
        # threads × cores runnable threads on the cores the model needs.
        cv2.setNumThreads(1)

    def close(self) -> None:
        """Drop the stages not started, wait for the running ones (callers bound the wait: core.close)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self._spare is not None:
            self._spare.close()

    async def run(self, request: CompletionRequest) -> CompletionResult:
        self._in_flight += 1
        try:
            return await self._run(request)
        finally:
            self._in_flight -= 1

    def _spare_now(self) -> SpareCores | None:
        """The spare pool while a stage thread would otherwise idle; under load every core has a request's work."""
        return self._spare if self._in_flight < self._threads else None

    async def _run(self, request: CompletionRequest) -> CompletionResult:
        started = time.perf_counter()
        timings: dict[str, float] = {}

        with self.batcher.arriving():  # a batch may wait for this frame while it is decoded
            decoded, prepared = await self._stage(request, "decoded", self._decode_and_prepare, request, timings)
        submitted = time.perf_counter()
        link = None if request.trace is None else request.trace.span_context
        inference = await self.batcher.submit(prepared.model_input, request.deadline, link=link)
        timings["queue_wait"] = inference.queue_wait_s
        timings["inference"] = inference.inference_s
        completion, summary, outputs = await self._stage(
            request,
            "finished and encoded",
            self._finish_and_encode,
            prepared,
            inference,
            decoded,
            request.outputs,
            timings,
            self._spare_now(),
        )
        timings["total"] = time.perf_counter() - started
        if request.trace is not None:
            request.trace.stages(timings, submitted)
        return _result(self.predictor, request, completion, outputs, summary, timings, inference.batch_size)

    async def _stage(self, request: CompletionRequest, what: str, work: Callable[..., Any], *args: Any) -> Any:
        """``work(*args)`` on the stage pool, answered no later than the request's deadline."""
        loop = asyncio.get_running_loop()
        remaining = None if request.deadline is None else request.deadline - loop.time()
        if remaining is not None and remaining <= 0:  # no work started for a caller already answered
            raise DeadlineExceededError(f"the deadline passed before the image could be {what}; retry later")
        future = loop.run_in_executor(self._pool, work, *args)
        try:
            # shield: a thread cannot be stopped; the caller is answered, the thread runs to its end
            return await asyncio.wait_for(asyncio.shield(future), remaining)
        except asyncio.TimeoutError:  # TimeoutError itself only from 3.11; we support 3.10
            if request.linger is not None:
                request.linger(future)
            raise DeadlineExceededError(
                f"the deadline passed while the image was being {what}; retry later or with a smaller image"
            ) from None
        except asyncio.CancelledError:
            if request.linger is not None and not future.done():
                request.linger(future)
            raise

    def _decode_and_prepare(
        self, request: CompletionRequest, timings: dict[str, float]
    ) -> tuple[DecodedRequest, PreparedFrame]:
        t0 = time.perf_counter()
        reset_camera_stage(self.predictor, request)
        decoded = decode_stage(request, self.max_pixels, self.predictor.spec.input_size)
        t1 = time.perf_counter()
        prepared = prepare_stage(self.predictor, decoded, request.fov_circle, request.camera_id, request.require_fov)
        timings["decode_at"] = t0  # where the stage began, for its trace span
        timings["decode"] = t1 - t0
        timings["prepare"] = time.perf_counter() - t1
        return decoded, prepared

    def _finish_and_encode(
        self,
        prepared: PreparedFrame,
        inference: InferenceResult,
        decoded: DecodedRequest,
        options: OutputOptions,
        timings: dict[str, float],
        spare: SpareCores | None,
    ) -> tuple[Completion, dict[str, Any], EncodedOutputs]:
        t0 = time.perf_counter()
        completion = finish_stage(self.predictor, prepared, inference, spare)
        if spare is None:
            summary = summarize_stage(self.predictor, completion, decoded)
            t1 = time.perf_counter()
            outputs = encode_stage(completion, options)
        else:  # the summary beside the encoding
            summarizing = beside(spare, summarize_stage, self.predictor, completion, decoded)
            t1 = time.perf_counter()
            outputs = encode_stage(completion, options, spare)
            summary = summarizing.result()
        timings["postprocess_at"] = t0  # where the stage began, for its trace span
        timings["postprocess"] = t1 - t0
        timings["encode"] = time.perf_counter() - t1
        return completion, summary, outputs
