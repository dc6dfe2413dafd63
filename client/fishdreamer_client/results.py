"""What the service answers, as typed objects: one shape whichever transport carried it."""

from __future__ import annotations

import base64
import io
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

OUTPUT_FIELDS = ("completed_image_png", "label_png", "label_color_png", "confidence_png", "source_png")


@dataclass(frozen=True)
class FovCircle:
    """The fisheye field of view in input-image pixels (x right, y down)."""

    cx: float
    cy: float
    r: float


@dataclass(frozen=True)
class Timings:
    """Milliseconds per stage of one frame, as the server measured them."""

    decode: float = 0.0
    prepare: float = 0.0
    queue_wait: float = 0.0
    inference: float = 0.0
    postprocess: float = 0.0
    encode: float = 0.0
    total: float = 0.0


@dataclass(frozen=True)
class SourceFractions:
    """What the completed image holds, as fractions of the frame: observed, the model's, the classical fill."""

    observed: float = 0.0
    model: float = 0.0
    fill: float = 0.0


@dataclass(frozen=True)
class FrameMetrics:
    """What the service measured about one completed frame."""

    timings_ms: Timings
    batch_size: int
    runtime: str
    device: str
    precision: str
    blind_fraction: float
    completed_fraction: float
    uncovered_fraction: float
    source_fractions: SourceFractions
    fov_source: str  # "given", "detected" or "fallback" (no fisheye border found: the inscribed circle assumed)
    class_fractions_in_fov: dict[str, float]
    class_fractions_beyond_fov: dict[str, float]
    mean_confidence_in_fov: float | None
    mean_confidence_beyond_fov: float | None
    quality: dict[str, float | None]  # only with ground truth: psnr, ssim, miou, …

    @classmethod
    def from_json(cls, metrics: Mapping[str, Any]) -> FrameMetrics:
        confidence = metrics.get("mean_confidence") or {}
        fractions = metrics.get("class_fractions") or {}
        return cls(
            timings_ms=Timings(**{k: float(v) for k, v in (metrics.get("timings_ms") or {}).items()}),
            batch_size=int(metrics["batch_size"]),
            runtime=metrics["runtime"],
            device=metrics["device"],
            precision=metrics["precision"],
            blind_fraction=float(metrics["blind_fraction"]),
            completed_fraction=float(metrics.get("completed_fraction", 0.0)),
            uncovered_fraction=float(metrics.get("uncovered_fraction", 0.0)),
            source_fractions=SourceFractions(**(metrics.get("source_fractions") or {})),
            fov_source=metrics.get("fov_source", ""),
            class_fractions_in_fov=dict(fractions.get("in_fov") or {}),
            class_fractions_beyond_fov=dict(fractions.get("beyond_fov") or {}),
            mean_confidence_in_fov=confidence.get("in_fov"),
            mean_confidence_beyond_fov=confidence.get("beyond_fov"),
            quality=dict(metrics.get("quality") or {}),
        )

    @classmethod
    def from_proto(cls, metrics: Any) -> FrameMetrics:
        timings = metrics.timings_ms
        sources = metrics.source_fractions
        return cls(
            timings_ms=Timings(*(getattr(timings, name) for name in Timings.__dataclass_fields__)),
            batch_size=metrics.batch_size,
            runtime=metrics.runtime,
            device=metrics.device,
            precision=metrics.precision,
            blind_fraction=metrics.blind_fraction,
            completed_fraction=metrics.completed_fraction,
            uncovered_fraction=metrics.uncovered_fraction,
            source_fractions=SourceFractions(sources.observed, sources.model, sources.fill),
            fov_source=metrics.fov_source,
            class_fractions_in_fov=dict(metrics.class_fractions.in_fov),
            class_fractions_beyond_fov=dict(metrics.class_fractions.beyond_fov),
            mean_confidence_in_fov=_optional(metrics, "mean_confidence_in_fov"),
            mean_confidence_beyond_fov=_optional(metrics, "mean_confidence_beyond_fov"),
            quality=dict(metrics.quality),
        )


@dataclass(frozen=True)
class Completion:
    """One completed frame: the encoded outputs the server sent, decoded to arrays on first use."""

    request_id: str
    width: int
    height: int
    fov_circle: FovCircle
    metrics: FrameMetrics
    completed_image_format: str  # "png", "jpeg", "webp" or "raw" (uint8 RGB, gRPC only)
    completed_image_bytes: bytes  # empty when not asked for (include_completed=False)
    label_png: bytes = b""  # uint8 Cityscapes trainIds, 255 = void
    label_color_png: bytes = b""
    confidence_png: bytes = b""  # uint8 confidence × 255; only with include_confidence
    source_png: bytes = b""  # 0 observed, 1 model, 2 classical fill; only with include_source
    # The answer as the server sent it, image bytes left out (what `fishdreamer complete` writes as metrics JSON).
    wire: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @cached_property
    def completed_image(self) -> np.ndarray | None:
        """The completed frame, uint8 RGB [height, width, 3]; observed pixels as sent."""
        if not self.completed_image_bytes:
            return None
        if self.completed_image_format == "raw":
            return np.frombuffer(self.completed_image_bytes, np.uint8).reshape(self.height, self.width, 3)
        return decode_image(self.completed_image_bytes)

    @cached_property
    def labels(self) -> np.ndarray | None:
        """Cityscapes trainIds per pixel, uint8 [height, width], 255 = void."""
        return decode_image(self.label_png) if self.label_png else None

    @cached_property
    def label_colors(self) -> np.ndarray | None:
        """The labels in the Cityscapes palette, uint8 RGB."""
        return decode_image(self.label_color_png) if self.label_color_png else None

    @cached_property
    def confidence(self) -> np.ndarray | None:
        """Per-pixel confidence in [0, 1], float32 (only with include_confidence)."""
        return decode_image(self.confidence_png).astype(np.float32) / 255.0 if self.confidence_png else None

    @cached_property
    def source_map(self) -> np.ndarray | None:
        """Per pixel 0 observed, 1 the model's image, 2 the classical fill (only with include_source)."""
        return decode_image(self.source_png) if self.source_png else None

    def files(self) -> dict[str, bytes]:
        """The encoded outputs the server sent, by their wire names (``completed_image_png``, ``label_png``…)."""
        found = {name: getattr(self, name) for name in OUTPUT_FIELDS[1:]}
        found["completed_image_png"] = self.completed_image_bytes if self.completed_image_format == "png" else b""
        return {name: data for name, data in found.items() if data}

    @classmethod
    def from_json(cls, body: Mapping[str, Any]) -> Completion:
        """POST /complete's JSON answer (base64 images)."""
        image_format = body.get("completed_image_format") or "png"
        completed = body.get("completed_image_png") if image_format == "png" else body.get("completed_image")
        return cls(
            request_id=body["request_id"],
            width=int(body["width"]),
            height=int(body["height"]),
            fov_circle=FovCircle(**body["fov_circle"]),
            metrics=FrameMetrics.from_json(body["metrics"]),
            completed_image_format=image_format,
            completed_image_bytes=_b64(completed),
            label_png=_b64(body.get("label_png")),
            label_color_png=_b64(body.get("label_color_png")),
            confidence_png=_b64(body.get("confidence_png")),
            source_png=_b64(body.get("source_png")),
            wire={k: v for k, v in body.items() if k not in (*OUTPUT_FIELDS, "completed_image")},
        )

    @classmethod
    def from_proto(cls, response: Any) -> Completion:
        """A ``fishdreamer.v1.CompleteResponse``."""
        from google.protobuf.json_format import MessageToDict

        image_format = response.completed_image_format or "png"
        wire = MessageToDict(response, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)
        for name in (*OUTPUT_FIELDS, "completed_image"):
            wire.pop(name, None)
        circle = response.fov_circle
        return cls(
            request_id=response.request_id,
            width=response.width,
            height=response.height,
            fov_circle=FovCircle(circle.cx, circle.cy, circle.r),
            metrics=FrameMetrics.from_proto(response.metrics),
            completed_image_format=image_format,
            completed_image_bytes=response.completed_image_png if image_format == "png" else response.completed_image,
            label_png=response.label_png,
            label_color_png=response.label_color_png,
            confidence_png=response.confidence_png,
            source_png=response.source_png,
            wire=wire,
        )


@dataclass(frozen=True)
class ClassInfo:
    train_id: int  # as in label_png; void is 255
    name: str
    color: tuple[int, int, int]


@dataclass(frozen=True)
class ModelInfo:
    """The served model: variant, input size, classes and palette, runtime, device, precision, provenance."""

    variant: str
    input_size: int
    num_classes: int
    classes: tuple[ClassInfo, ...]
    runtime: str
    device: str
    precision: str
    runtime_detail: str = ""
    runtime_selection: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, body: Mapping[str, Any]) -> ModelInfo:
        return cls(
            variant=body["variant"],
            input_size=int(body["input_size"]),
            num_classes=int(body["num_classes"]),
            classes=tuple(ClassInfo(int(c["train_id"]), c["name"], tuple(c["color"])) for c in body["classes"]),
            runtime=body["runtime"],
            device=body["device"],
            precision=body["precision"],
            runtime_detail=body.get("runtime_detail", ""),
            runtime_selection=body.get("runtime_selection", ""),
            provenance=dict(body.get("provenance") or {}),
        )

    @classmethod
    def from_proto(cls, info: Any) -> ModelInfo:
        import json

        def value(text: str) -> Any:  # the proto map's values are JSON-encoded when not strings
            try:
                return json.loads(text)
            except ValueError:
                return text

        return cls(
            variant=info.variant,
            input_size=info.input_size,
            num_classes=info.num_classes,
            classes=tuple(ClassInfo(c.train_id, c.name, tuple(c.color)) for c in info.classes),
            runtime=info.runtime,
            device=info.device,
            precision=info.precision,
            runtime_detail=info.runtime_detail,
            runtime_selection=info.runtime_selection,
            provenance={k: value(v) for k, v in info.provenance.items()},
        )


@dataclass(frozen=True)
class Health:
    """Liveness (the process answers) and readiness (warmed up and accepting frames)."""

    live: bool
    ready: bool
    state: str = ""  # the server's lifecycle state over HTTP (e.g. "ready", "warming_up")


@dataclass(frozen=True)
class StreamResult:
    """One frame's outcome on a stream: a completion or the error it ended with, after ``attempts`` tries."""

    frame_id: str
    completion: Completion | None
    error: Exception | None  # a FishDreamerError, or OSError when the frame's file could not be read
    attempts: int
    latency_ms: float  # from the last send to the answer

    @property
    def ok(self) -> bool:
        return self.completion is not None


def decode_image(data: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as image:
        return np.asarray(image)


def _b64(value: str | None) -> bytes:
    return base64.b64decode(value) if value else b""


def _optional(message: Any, name: str) -> float | None:
    return getattr(message, name) if message.HasField(name) else None
