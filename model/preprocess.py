"""Turn an input frame into the model's canvas: FoV circle → square crop/pad → resize → blind mask.

The canvas is the square of side ≈ 2r centred on the FoV circle, cut out of the input with zero
padding where it leaves the image, so the circle becomes the canvas' inscribed circle — the
geometry of the released training data (centred circle, radius = half the side). It is resized to
``model_size`` (area averaging when shrinking, bilinear when enlarging).

Blind mask at model size (1 = to complete): a model pixel is blind when its centre lies outside the
circle, or when it is not entirely covered by input pixels (canvas padding beyond the image edge,
e.g. the clipped parts of a full-frame fisheye circle). The blind area is zeroed in the input.

EXIF orientation is the decoder's job (``model.imageio.decode_image``); a PIL image handed in
directly is used as it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
from PIL import Image

from model.fov import detect_fov, inside_circle_mask, scaled_circle, validate_fov_circle
from model.frame import FovCircle, FovSource, FrameGeometry, PreparedFrame
from model.frame_decode import DecodedFrame
from model.imageio import rgb_array

MODEL_SIZE_MULTIPLE = 32  # the generator's input side must be a multiple of this


def _check_model_size(model_size: int) -> None:
    if model_size <= 0 or model_size % MODEL_SIZE_MULTIPLE:
        raise ValueError(f"model_size must be a positive multiple of {MODEL_SIZE_MULTIPLE}, got {model_size}")


def canvas_box(circle: FovCircle, model_size: int) -> tuple[tuple[int, int, int, int], int]:
    """Integer crop box (left, top, right, bottom) of the square canvas, and its area-reduction step.

    The box holds every pixel whose centre is inside the circle; its side is ``round(2r)`` (or the
    circle's pixel span, if larger) grown to a multiple of the step ``k`` (≥ 1), so a canvas over 4×
    the model size is first shrunk by k×k block averages without materialising it (then
    area-resized from 2-4× the model size, which matches one direct area resize except within a
    pixel of sharp edges). Growing by < k px moves the circle by < 0.25 model px.
    """
    # Pixel index spans of the circle: centres i + 0.5 strictly within (c - r, c + r).
    first_x, last_x = math.floor(circle.cx - circle.r - 0.5) + 1, math.ceil(circle.cx + circle.r - 0.5) - 1
    first_y, last_y = math.floor(circle.cy - circle.r - 0.5) + 1, math.ceil(circle.cy + circle.r - 0.5) - 1
    span_x, span_y = last_x - first_x + 1, last_y - first_y + 1
    side = max(1, round(2.0 * circle.r), span_x, span_y)
    step = max(1, side // (2 * model_size))
    side = math.ceil(side / step) * step
    left = first_x - (side - span_x) // 2
    top = first_y - (side - span_y) // 2
    return (left, top, left + side, top + side), step


def _overlap(box: tuple[int, int, int, int], width: int, height: int) -> tuple[int, int, int, int]:
    """The part of the crop box inside the image, in input pixels (x0, y0, x1, y1)."""
    left, top, right, bottom = box
    return max(left, 0), max(top, 0), min(right, width), min(bottom, height)


def _reduced_canvas(rgb: np.ndarray, box: tuple[int, int, int, int], step: int) -> np.ndarray:
    """The canvas (uint8, side / step), zero outside the image, block-averaged by ``step``."""
    height, width = rgb.shape[:2]
    left, top, right, _ = box
    side = right - left
    x0, y0, x1, y1 = _overlap(box, width, height)
    canvas = np.zeros((side // step, side // step, 3), dtype=np.uint8)
    if x1 <= x0 or y1 <= y0:
        return canvas
    # Canvas coordinates of the overlap, widened to whole step×step blocks (the extra is padding).
    bx0, by0 = (x0 - left) // step * step, (y0 - top) // step * step
    bx1, by1 = -(-(x1 - left) // step) * step, -(-(y1 - top) // step) * step
    if step == 1:
        canvas[by0:by1, bx0:bx1] = rgb[y0:y1, x0:x1]
        return canvas
    blocks = np.zeros((by1 - by0, bx1 - bx0, 3), dtype=np.uint8)
    blocks[y0 - top - by0 : y1 - top - by0, x0 - left - bx0 : x1 - left - bx0] = rgb[y0:y1, x0:x1]
    reduced = cv2.resize(blocks, ((bx1 - bx0) // step, (by1 - by0) // step), interpolation=cv2.INTER_AREA)
    canvas[by0 // step : by1 // step, bx0 // step : bx1 // step] = reduced
    return canvas


def _covered_axis(start: int, stop: int, canvas_side: int, model_size: int) -> np.ndarray:
    """bool [S]: model pixels whose whole footprint lies in canvas coordinates [start, stop)."""
    scale = canvas_side / model_size
    edges = np.arange(model_size + 1, dtype=np.float64) * scale
    eps = 1e-9 * canvas_side
    return (edges[:-1] >= start - eps) & (edges[1:] <= stop + eps)


def model_blind_mask(geometry: FrameGeometry) -> np.ndarray:
    """uint8 [S, S] blind mask of a frame's canvas (see the module docstring for the rule)."""
    size = geometry.model_size
    left, top, right, _ = geometry.crop_box
    side = right - left
    scale = size / side
    circle = geometry.fov_circle
    model_circle = FovCircle(cx=(circle.cx - left) * scale, cy=(circle.cy - top) * scale, r=circle.r * scale)
    inside = inside_circle_mask(model_circle, size, size)
    width, height = geometry.input_size
    x0, y0, x1, y1 = _overlap(geometry.crop_box, width, height)
    covered_x = _covered_axis(x0 - left, x1 - left, side, size)
    covered_y = _covered_axis(y0 - top, y1 - top, side, size)
    observed = inside & covered_y[:, None] & covered_x[None, :]
    return (~observed).astype(np.uint8)


def _to_model_input(canvas: np.ndarray, model_size: int, blind_mask: np.ndarray) -> np.ndarray:
    side = canvas.shape[0]
    if side > model_size:
        # Shrinking in uint8 reads 4× less memory; rounding the area average costs ≤ 0.5/255.
        canvas_f = cv2.resize(canvas, (model_size, model_size), interpolation=cv2.INTER_AREA).astype(np.float32)
    elif side < model_size:
        canvas_f = cv2.resize(canvas.astype(np.float32), (model_size, model_size), interpolation=cv2.INTER_LINEAR)
    else:
        canvas_f = canvas.astype(np.float32)
    canvas_f *= ((1 - blind_mask) * np.float32(1.0 / 255.0))[:, :, None]  # to [0, 1], blind area zeroed
    return np.ascontiguousarray(canvas_f.transpose(2, 0, 1))


def prepare_array(
    rgb: np.ndarray, model_size: int, fov_circle: FovCircle | None = None, fov_source: FovSource | None = None
) -> PreparedFrame:
    """RGB uint8 [H, W, 3] → ``PreparedFrame``; the circle is detected when not given (``fov_source`` says
    how a given circle was found, when the caller detected it itself)."""
    _check_model_size(model_size)
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"prepare_array needs RGB uint8 [H, W, 3], got shape {rgb.shape}")
    height, width = rgb.shape[:2]
    circle, source = (fov_circle, fov_source or "given") if fov_circle is not None else detect_fov(rgb)
    validate_fov_circle(circle, width, height)
    box, step = canvas_box(circle, model_size)
    geometry = FrameGeometry(
        input_size=(width, height), fov_circle=circle, crop_box=box, model_size=model_size, fov_source=source
    )
    blind_mask = model_blind_mask(geometry)
    model_input = _to_model_input(_reduced_canvas(rgb, box, step), model_size, blind_mask)
    return PreparedFrame(model_input=model_input, blind_mask=blind_mask, geometry=geometry, input_rgb=rgb)


def detect_decoded(frame: DecodedFrame) -> tuple[FovCircle, FovSource]:
    """The FoV circle of a decoded frame in its full-resolution pixels: found on them when they were decoded
    (as cheap as the reduced copy plus a full-resolution rim, and the rim is the served frame's), else on the
    reduced copy (``detect_fov``'s ``pixel_scale``)."""
    if frame.rgb is not None:
        return detect_fov(frame.rgb)
    source, factor = frame.model_source
    return detect_fov(source, pixel_scale=factor)


def prepare_decoded(
    frame: DecodedFrame,
    model_size: int,
    fov_circle: FovCircle | None = None,
    *,
    find_circle: Callable[[DecodedFrame], tuple[FovCircle, FovSource]] | None = None,
) -> PreparedFrame:
    """A ``DecodedFrame`` → ``PreparedFrame``; the canvas comes from its reduced copy when it has one.

    ``find_circle(frame)`` replaces ``detect_decoded`` when no circle is given (the FoV cache); it returns
    the circle in full-resolution pixels and how it was found.
    """
    _check_model_size(model_size)
    source, factor = frame.model_source
    fov_source: FovSource = "given"
    if fov_circle is None:
        fov_circle, fov_source = (find_circle or detect_decoded)(frame)
    validate_fov_circle(fov_circle, frame.width, frame.height)
    if factor == 1:
        prepared = prepare_array(source, model_size, fov_circle, fov_source)
        prepared.input_rgb = frame.rgb
        return prepared
    reduced_box, step = canvas_box(scaled_circle(fov_circle, 1.0 / factor), model_size)
    box = tuple(v * factor for v in reduced_box)  # the same canvas in full-resolution pixels
    geometry = FrameGeometry(
        input_size=(frame.width, frame.height),
        fov_circle=fov_circle,
        crop_box=box,
        model_size=model_size,
        fov_source=fov_source,
    )
    blind_mask = model_blind_mask(geometry)
    model_input = _to_model_input(_reduced_canvas(source, reduced_box, step), model_size, blind_mask)
    return PreparedFrame(model_input=model_input, blind_mask=blind_mask, geometry=geometry, input_rgb=frame.rgb)


def prepare_frame(image: Image.Image, model_size: int, fov_circle: FovCircle | None = None) -> PreparedFrame:
    """A decoded PIL image (any supported mode) → ``PreparedFrame`` ready for a runtime."""
    return prepare_array(rgb_array(image), model_size, fov_circle)


def prepare_square_sample(rgb: np.ndarray, model_size: int, blind_mask: np.ndarray | None = None) -> PreparedFrame:
    """A dataset sample already in the release's geometry (square, FoV = inscribed circle).

    ``blind_mask`` (uint8 [N, N], 1 = blind), when given, is used as the model-size mask verbatim
    if N == ``model_size`` and resized by nearest neighbour otherwise; without it the inscribed
    circle's mask is used. No FoV detection runs.
    """
    _check_model_size(model_size)
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] != rgb.shape[1]:
        raise ValueError(f"prepare_square_sample needs a square RGB uint8 [N, N, 3], got shape {rgb.shape}")
    side = rgb.shape[0]
    circle = FovCircle(cx=side / 2.0, cy=side / 2.0, r=side / 2.0)
    geometry = FrameGeometry(
        input_size=(side, side), fov_circle=circle, crop_box=(0, 0, side, side), model_size=model_size
    )
    if blind_mask is None:
        mask = model_blind_mask(geometry)
    else:
        mask = np.asarray(blind_mask)
        if mask.shape != (side, side):
            raise ValueError(f"blind_mask shape {mask.shape} does not match the sample's {(side, side)}")
        mask = (mask != 0).astype(np.uint8)
        if side != model_size:
            mask = cv2.resize(mask, (model_size, model_size), interpolation=cv2.INTER_NEAREST)
    model_input = _to_model_input(rgb, model_size, mask)
    return PreparedFrame(model_input=model_input, blind_mask=mask, geometry=geometry, input_rgb=rgb)
