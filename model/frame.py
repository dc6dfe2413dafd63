"""The data that flows between pre-processing, a runtime and post-processing.

Shared by every caller (CLI, HTTP, gRPC, evaluation), so the geometry of a frame is computed once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

FovSource = Literal["given", "detected", "fallback"]  # how a frame's FoV circle was obtained


@dataclass(frozen=True)
class FovCircle:
    """The fisheye field of view in input-image pixel coordinates (x right, y down)."""

    cx: float
    cy: float
    r: float


@dataclass(frozen=True)
class FrameGeometry:
    """How the input image maps onto the square model canvas (and back).

    The canvas is the square of side ``2 * r`` centred on the FoV circle, in input pixels, cut from
    the input with zero padding where it leaves the image, then resized to ``model_size``.
    """

    input_size: tuple[int, int]  # (width, height) of the decoded, EXIF-transposed input
    fov_circle: FovCircle
    crop_box: tuple[int, int, int, int]  # (left, top, right, bottom) in input pixels; may exceed the image
    model_size: int
    fov_source: FovSource = "given"  # given by the caller, detected from the dark border, or the fallback


@dataclass
class PreparedFrame:
    """One frame ready for a runtime."""

    model_input: np.ndarray  # float32 [3, S, S], RGB in [0, 1], blind area zeroed
    blind_mask: np.ndarray  # uint8 [S, S], 1 = blind (to complete), 0 = observed
    geometry: FrameGeometry
    input_rgb: np.ndarray | None  # uint8 [H, W, 3], the decoded input (after EXIF orientation); None when
    # the caller wants no completed image, so the full-resolution pixels were never decoded
    fill: str = "none"  # a fill variant's classical fill (model.fill): model_input[:3] is then its composite


@dataclass
class Completion:
    """Post-processed result, mapped back to the input's geometry (H, W of ``input_rgb``)."""

    completed_image: np.ndarray | None  # uint8 [H, W, 3]; observed pixels identical to the input (None:
    # no input pixels, see PreparedFrame.input_rgb)
    label_map: np.ndarray  # uint8 [H, W]; Cityscapes trainIds 0-18, 255 = void
    confidence: np.ndarray  # float32 [H, W]; the model's probability of the label shown, in [0, 1]
    blind_mask: np.ndarray  # uint8 [H, W]; 1 = outside the FoV circle
    fov_circle: FovCircle
    fov_source: FovSource = "given"  # "fallback": no dark border found, the inscribed circle was assumed
    extras: dict[str, float] = field(default_factory=dict)
    source_map: np.ndarray | None = None  # uint8 [H, W]: 0 observed, 1 model, 2 classical fill (model.blend)
    _label_color: np.ndarray | None = field(default=None, repr=False)

    @property
    def label_color(self) -> np.ndarray:
        """uint8 [H, W, 3]; Cityscapes palette rendering of label_map (rendered on first use: a palette PNG
        carries the same colours without it)."""
        if self._label_color is None:
            from model.labels import colorize

            self._label_color = colorize(self.label_map)
        return self._label_color
