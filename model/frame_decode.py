"""Decode an input frame for serving: the model's view at reduced scale, the full frame only when needed.

A JPEG whose short side is at least 1.5× the model input after scaling is also decoded at 1/2, 1/4 or 1/8 scale
in the DCT domain (Pillow's ``draft``, 3-4× cheaper than a full decode); FoV detection and the model
canvas use that copy. The full-resolution decode is still made when the caller wants the completed
image (observed pixels are composited from it, exactly) or sends ground truth, and skipped when not.
Other formats, and JPEGs with an EXIF rotation, are decoded once at full resolution. Every decode
goes through ``model.imageio`` (limits before decoding, modes, EXIF orientation, error messages).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np
from PIL import Image

from model.errors import ImageError
from model.imageio import MIN_SIDE as _MIN_SIDE
from model.imageio import _check_size, _load_pixels, _open_lazily, decode_image, rgb_array

_EXIF_ORIENTATION = 0x0112
_REDUCTIONS = (8, 4, 2)  # the scales libjpeg decodes to directly
_OVERSAMPLING = 1.5  # the reduced frame's short side stays ≥ this × the model input (the canvas still shrinks)


@dataclass
class DecodedFrame:
    """One decoded input frame; coordinates are always those of the full-resolution frame."""

    width: int
    height: int
    rgb: np.ndarray | None  # uint8 [H, W, 3] full resolution; None when nobody needs the pixels back
    reduced: np.ndarray | None = None  # uint8 RGB at 1 / reduction scale, for detection and the canvas
    reduction: int = 1

    @property
    def model_source(self) -> tuple[np.ndarray, int]:
        """(pixels to build the model's canvas from, their scale-down factor)."""
        if self.reduced is not None:
            return self.reduced, self.reduction
        assert self.rgb is not None, "a frame without a reduced copy always has its full pixels"
        return self.rgb, 1


def jpeg_reduction(width: int, height: int, model_size: int) -> int:
    """Largest libjpeg scale-down keeping the short side ≥ ``_OVERSAMPLING`` × the model input (1 = none)."""
    for factor in _REDUCTIONS:
        if min(width, height) / factor >= _OVERSAMPLING * model_size:
            return factor
    return 1


def _orientation(image: Image.Image) -> int:
    try:
        return int(image.getexif().get(_EXIF_ORIENTATION, 1))
    except Exception:  # a malformed EXIF block: the full decoder decides what to do with it
        return 0


def _draft_decode(data: bytes, width: int, height: int, factor: int) -> tuple[np.ndarray, int] | None:
    """The JPEG decoded at 1/factor (DCT scaling), or None when libjpeg picked another scale."""
    image = Image.open(io.BytesIO(data))
    image.draft(image.mode, (math.ceil(width / factor), math.ceil(height / factor)))
    _load_pixels(image)
    if image.size != (math.ceil(width / factor), math.ceil(height / factor)):
        return None
    return rgb_array(image), factor


def decode_frame(
    data: bytes,
    max_pixels: int,
    max_side: int | None = None,
    *,
    model_size: int | None = None,
    full_resolution: bool = True,
    min_side: int = _MIN_SIDE,
) -> DecodedFrame:
    """Decode untrusted bytes (``ImageError`` when unusable; limits checked before any pixel is decoded).

    With ``model_size``, a large JPEG also gets a reduced copy (see the module docstring); with
    ``full_resolution=False`` the full decode is skipped whenever such a copy exists.
    """
    data = bytes(data) if not isinstance(data, bytes) else data
    header = _open_lazily(data, max_pixels)
    width, height = header.size
    _check_size(width, height, max_pixels, max_side, min_side)
    reduced = None
    factor = 1
    if model_size and header.format == "JPEG" and header.mode in ("RGB", "L") and _orientation(header) == 1:
        factor = jpeg_reduction(width, height, model_size)
        if factor > 1:
            drafted = _draft_decode(data, width, height, factor)
            reduced, factor = drafted if drafted is not None else (None, 1)
    rgb = None
    if full_resolution or reduced is None:
        rgb = rgb_array(decode_image(data, max_pixels, max_side, min_side=min_side))
        if reduced is None:
            height, width = rgb.shape[:2]  # after EXIF orientation
        elif rgb.shape[:2] != (height, width):
            raise ImageError("JPEG decoded to a different size than its header states; re-encode it")
    return DecodedFrame(width=width, height=height, rgb=rgb, reduced=reduced, reduction=factor)
