"""The per-frame metrics every front end returns, as one typed object.

HTTP serialises it as JSON (and its OpenAPI schema is generated from it), gRPC maps it onto
``fishdreamer.v1.CompletionMetrics`` and v2 sends it as response parameters. :func:`metric_names`
is the flat name list the three must agree on (a test checks them). A value that cannot be computed
(a region without pixels) is ``None``: JSON null, an unset proto3 ``optional``, an absent parameter.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

TIMING_KEYS = ("decode", "prepare", "queue_wait", "inference", "postprocess", "encode", "total")


class Timings(BaseModel):
    """Milliseconds per stage of this frame."""

    decode: float = 0.0
    prepare: float = 0.0
    queue_wait: float = 0.0
    inference: float = 0.0
    postprocess: float = 0.0
    encode: float = 0.0
    total: float = 0.0


class RegionFractions(BaseModel):
    in_fov: dict[str, float] = Field(description="Class name → fraction of the in-FoV pixels.")
    beyond_fov: dict[str, float] = Field(description="Class name → fraction of the beyond-FoV pixels.")


class RegionConfidence(BaseModel):
    in_fov: float | None = Field(description="Mean confidence in the FoV; null when the region is empty.")
    beyond_fov: float | None = Field(description="Mean confidence beyond the FoV; null when the region is empty.")


class SourceFractions(BaseModel):
    """What the completed image holds, as fractions of the frame (they sum to 1)."""

    observed: float = Field(description="Input pixels inside the FoV circle, returned as they are.")
    model: float = Field(description="Blind pixels where the model's image dominates the calibrated blend.")
    fill: float = Field(
        description="Blind pixels from the classical fill: beyond the model's canvas, or where the blend trusts it."
    )


class Quality(BaseModel):
    """Quality against the ground truth sent with the request (PSNR in dB, mIoU in %); null = not computable."""

    model_config = ConfigDict(extra="forbid")
    psnr: float | None = Field(None, description="Whole frame, from gt_image.")
    ssim: float | None = None
    psnr_blind: float | None = Field(None, description="Blind area (beyond the FoV) only.")
    ssim_blind: float | None = None
    miou: float | None = Field(None, description="Whole frame, from gt_label (19 classes, 255 ignored).")
    miou_in_fov: float | None = None
    miou_beyond_fov: float | None = None
    pixel_accuracy: float | None = None


class FrameMetrics(BaseModel):
    """What the service measured about one completed frame."""

    model_config = ConfigDict(extra="forbid")
    timings_ms: Timings
    batch_size: int = Field(description="Frames in the inference batch this frame ran in.")
    runtime: str
    device: str
    precision: str
    blind_fraction: float = Field(description="Fraction of the image outside the FoV circle.")
    completed_fraction: float = Field(
        description="Fraction of the image blind and given content (by the model or the classical fill)."
    )
    uncovered_fraction: float = Field(description="Fraction of the image blind and left without content.")
    source_fractions: SourceFractions
    fov_source: Literal["given", "detected", "fallback"] = Field(
        description="How the FoV circle was obtained: given in the request, detected from the dark border, or "
        "fallback — no border was found and the inscribed circle was assumed (a plain photo, a blank frame)."
    )
    class_fractions: RegionFractions
    mean_confidence: RegionConfidence
    quality: Quality | None = Field(None, description="Only when ground truth came with the request.")


def flat_metrics(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested metric objects flattened to ``a_b`` names; maps keyed by class name stay one value."""
    flat: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and name not in MAP_VALUED:
            flat.update(flat_metrics(value, f"{name}_"))
        else:
            flat[name] = value
    return flat


MAP_VALUED = frozenset({"class_fractions_in_fov", "class_fractions_beyond_fov", "quality"})


def metric_names() -> set[str]:
    """The flat metric names every transport exposes (quality is one map of its own names)."""

    def walk(model: type[BaseModel], prefix: str) -> set[str]:
        names: set[str] = set()
        for key, info in model.model_fields.items():
            name = f"{prefix}{key}"
            nested = info.annotation if isinstance(info.annotation, type) else None
            if nested is not None and issubclass(nested, BaseModel) and name not in MAP_VALUED:
                names |= walk(nested, f"{name}_")
            else:
                names.add(name)
        return names

    return walk(FrameMetrics, "")
