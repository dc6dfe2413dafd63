"""The request lifecycle as named stages: decode → prepare → batch/infer → finish → encode.

Each stage is a plain function of its inputs (testable alone). :class:`CompletionPipeline` runs
decode+prepare and finish+encode on a thread pool and the model through the shared
:class:`~service.batcher.Batcher`, so the event loop only ever waits. Every stage is timed.
"""

from __future__ import annotations

import asyncio
import math
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from PIL import Image

from model.errors import FishDreamerError, FovError, ImageError
from model.frame import Completion, FovCircle, PreparedFrame
from model.imageio import decode_image, decode_label_png, encode_png
from service.batcher import Batcher, DeadlineExceededError, InferenceError, InferenceResult
from service.frame_metrics import TIMING_KEYS, FrameMetrics


@dataclass(frozen=True)
class OutputOptions:
    """Which encoded outputs a caller wants (encoding PNGs is a large share of the CPU cost)."""

    include_label: bool = True  # label_png and label_color_png
    include_confidence: bool = False
    include_completed: bool = True


@dataclass
class CompletionRequest:
    """One frame to complete, as bytes from any transport."""

    image: bytes
    fov_circle: FovCircle | None = None
    gt_image: bytes | None = None  # the complete (unmasked) image, same size as ``image``
    gt_label: bytes | None = None  # trainId label map PNG (255 = void), same size as ``image``
    outputs: OutputOptions = field(default_factory=OutputOptions)
    request_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    deadline: float | None = None  # ``loop.time()`` seconds


@dataclass
class DecodedRequest:
    image: Image.Image
    gt_image: np.ndarray | None
    gt_label: np.ndarray | None


@dataclass
class EncodedOutputs:
    completed_image_png: bytes | None
    label_png: bytes | None
    label_color_png: bytes | None
    confidence_png: bytes | None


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
def decode_stage(request: CompletionRequest, max_pixels: int) -> DecodedRequest:
    """Bytes → RGB image (+ ground truth), refusing unusable input with ``ImageError``."""
    image = decode_image(request.image, max_pixels)
    gt_image = gt_label = None
    if request.gt_image:
        gt_image = np.asarray(decode_image(request.gt_image, max_pixels), dtype=np.uint8)
        _check_same_size("gt_image", gt_image.shape[1], gt_image.shape[0], image)
    if request.gt_label:
        gt_label = decode_label_png(request.gt_label, max_pixels)
        _check_same_size("gt_label", gt_label.shape[1], gt_label.shape[0], image)
    return DecodedRequest(image, gt_image, gt_label)


def prepare_stage(predictor: Any, decoded: DecodedRequest, fov_circle: FovCircle | None) -> PreparedFrame:
    """Image → model canvas (FoV circle found or validated, blind area zeroed)."""
    return predictor.prepare(decoded.image, fov_circle)


def finish_stage(predictor: Any, prepared: PreparedFrame, inference: InferenceResult) -> Completion:
    """Raw network output → completion in the input's geometry (observed pixels kept)."""
    return predictor.finish(prepared, inference.image, inference.logits)


def summarize_stage(predictor: Any, completion: Completion, decoded: DecodedRequest) -> dict[str, Any]:
    """Per-frame statistics in :class:`FrameMetrics`' shape, plus quality when ground truth came along."""
    from model.postprocess import summarize

    summary = summarize(completion)
    stats = {
        "blind_fraction": summary["blind_fraction"],
        "completed_fraction": summary["completed_fraction"],
        "uncovered_fraction": summary["uncovered_fraction"],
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


def encode_stage(completion: Completion, options: OutputOptions) -> EncodedOutputs:
    """Completion arrays → the PNGs the caller asked for."""
    confidence_png = None
    if options.include_confidence:
        confidence_png = encode_png(np.clip(np.rint(completion.confidence * 255.0), 0, 255).astype(np.uint8))
    return EncodedOutputs(
        completed_image_png=encode_png(completion.completed_image) if options.include_completed else None,
        label_png=encode_png(completion.label_map) if options.include_label else None,
        label_color_png=encode_png(completion.label_color) if options.include_label else None,
        confidence_png=confidence_png,
    )


def _check_same_size(name: str, width: int, height: int, image: Image.Image) -> None:
    if (width, height) != image.size:
        raise ImageError(
            f"{name} is {width}×{height} px but the image is {image.width}×{image.height} px; "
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
            decoded = decode_stage(request, max_pixels)
            t1 = time.perf_counter()
            prepared = prepare_stage(predictor, decoded, request.fov_circle)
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
    height, width = completion.completed_image.shape[:2]
    return CompletionResult(request.request_id, width, height, completion.fov_circle, outputs, metrics)


# --- the orchestration ---------------------------------------------------------------------------
class CompletionPipeline:
    """Runs the stages for one request; CPU stages on a thread pool, inference on the batcher."""

    def __init__(self, predictor: Any, batcher: Batcher, *, max_pixels: int, threads: int) -> None:
        self.predictor = predictor
        self.batcher = batcher
        self.max_pixels = max_pixels
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="fishdreamer-stage")

    def close(self) -> None:
        self._pool.shutdown(wait=True)

    async def run(self, request: CompletionRequest) -> CompletionResult:
        loop = asyncio.get_running_loop()
        started = time.perf_counter()
        timings: dict[str, float] = {}

        decoded, prepared = await loop.run_in_executor(self._pool, self._decode_and_prepare, request, timings)
        if request.deadline is not None and loop.time() >= request.deadline:
            raise DeadlineExceededError("the deadline passed while the image was being decoded")
        inference = await self.batcher.submit(prepared.model_input, request.deadline)
        timings["queue_wait"] = inference.queue_wait_s
        timings["inference"] = inference.inference_s
        completion, summary, outputs = await loop.run_in_executor(
            self._pool, self._finish_and_encode, prepared, inference, decoded, request.outputs, timings
        )
        timings["total"] = time.perf_counter() - started
        return _result(self.predictor, request, completion, outputs, summary, timings, inference.batch_size)

    def _decode_and_prepare(
        self, request: CompletionRequest, timings: dict[str, float]
    ) -> tuple[DecodedRequest, PreparedFrame]:
        t0 = time.perf_counter()
        decoded = decode_stage(request, self.max_pixels)
        t1 = time.perf_counter()
        prepared = prepare_stage(self.predictor, decoded, request.fov_circle)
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
    ) -> tuple[Completion, dict[str, Any], EncodedOutputs]:
        t0 = time.perf_counter()
        completion = finish_stage(self.predictor, prepared, inference)
        summary = summarize_stage(self.predictor, completion, decoded)
        t1 = time.perf_counter()
        outputs = encode_stage(completion, options)
        timings["postprocess"] = t1 - t0
        timings["encode"] = time.perf_counter() - t1
        return completion, summary, outputs
