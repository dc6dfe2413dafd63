"""Encode a completion's arrays for the wire: the completed image as PNG / JPEG / WebP, label maps as PNG.

Settings, measured by ``bench/bench_prepost.py`` on a 1280×960 SynthStreet camera frame (CPU ms, one core,
shared machine):
- Photos as PNG: zlib level 1, run-length strategy, the "up" filter: 37 ms / 1.63 MB, against 42 ms /
  1.62 MB with libpng's adaptive filters (the previous setting), 30 ms / 2.36 MB unfiltered and 60 ms /
  1.48 MB at level 3 with the default strategy. With RLE, levels 1-6 give the same size, so level 1.
- Label maps (single channel, large flat regions): level 1, RLE, "up" filter: 3.0 ms.
- The colour rendering: rendered + RGB PNG (level 1, RLE, up) 13.8 ms, against ~24 ms before; as an
  8-bit palette PNG (palette = the Cityscapes colours, pixel values = the trainIds) 2.9 ms, and that one
  file is also the label map when read as palette indices (opt-in: ``label_format=palette``).
- JPEG (OpenCV, libjpeg-turbo) quality 90: 4.7 ms; WebP (Pillow, method 0) quality 80: 34 ms.
"""

from __future__ import annotations

import io
import zlib

import cv2
import numpy as np
from PIL import Image

from model.labels import TRAINID_TO_COLOR

IMAGE_FORMATS = ("png", "jpeg", "webp")  # what the completed image can be encoded as
MEDIA_TYPES = {"png": "image/png", "jpeg": "image/jpeg", "webp": "image/webp"}
DEFAULT_QUALITY = {"jpeg": 90, "webp": 80}  # lossy formats only
PNG_COMPRESS_LEVEL = 1
_PNG_PARAMS = [
    cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESS_LEVEL,
    cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
    cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP,
]  # fmt: skip
_PALETTE = TRAINID_TO_COLOR.ravel().tolist()  # 256 RGB entries; void (255) and unused values are black


class UnsupportedFormatError(ValueError):
    """An output format or quality this module cannot produce."""


def _check_uint8(array: np.ndarray, channels: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(array)
    if array.dtype != np.uint8:
        raise ValueError(f"encoding needs uint8, got {array.dtype}")
    shape_ok = (array.ndim == 2 and 1 in channels) or (array.ndim == 3 and array.shape[2] in channels)
    if not shape_ok:
        raise ValueError(f"encoding needs {channels}-channel [H, W(, C)] data, got shape {array.shape}")
    return np.ascontiguousarray(array)


def _imencode(extension: str, array: np.ndarray, params: list[int]) -> bytes:
    ok, encoded = cv2.imencode(extension, array, params)
    if not ok:
        raise ValueError(f"{extension} encoding failed for an array of shape {array.shape}")
    return encoded.tobytes()


def check_format(fmt: str, quality: int | None = None) -> str:
    """The normalised format name; ``UnsupportedFormatError`` saying what is supported otherwise."""
    name = {"jpg": "jpeg"}.get(fmt.lower(), fmt.lower())
    if name not in IMAGE_FORMATS:
        raise UnsupportedFormatError(f"image format {fmt!r} is not supported; use one of {', '.join(IMAGE_FORMATS)}")
    if quality is not None and not 1 <= quality <= 100:
        raise UnsupportedFormatError(f"quality must be 1..100, got {quality}")
    return name


def encode_image(rgb: np.ndarray, fmt: str = "png", quality: int | None = None) -> bytes:
    """RGB uint8 [H, W, 3] → PNG (lossless), JPEG or WebP bytes; ``quality`` (1-100) for the lossy two."""
    fmt = check_format(fmt, quality)
    rgb = _check_uint8(rgb, (3,))
    if fmt == "webp":  # Pillow's method 0 is 3× faster than OpenCV's WebP at the same quality
        buffer = io.BytesIO()
        Image.fromarray(rgb, mode="RGB").save(buffer, format="WEBP", method=0, quality=quality or DEFAULT_QUALITY[fmt])
        return buffer.getvalue()
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        return _imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality or DEFAULT_QUALITY[fmt]])
    return _imencode(".png", bgr, _PNG_PARAMS)


def encode_grey_png(values: np.ndarray) -> bytes:
    """uint8 [H, W] (a label map of trainIds, a confidence map) → single-channel PNG."""
    return _imencode(".png", _check_uint8(values, (1,)), _PNG_PARAMS)


def encode_palette_png(label_map: np.ndarray) -> bytes:
    """trainId map uint8 [H, W] → 8-bit palette PNG: indices = the labels, palette = their colours.

    One file is both outputs: read as indices (Pillow mode P, ``decode_label_png``) it is the label map,
    decoded to RGB it is the colour rendering pixel for pixel.
    """
    image = Image.fromarray(_check_uint8(label_map, (1,)), mode="L")
    image.putpalette(_PALETTE)
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", compress_level=PNG_COMPRESS_LEVEL, compress_type=zlib.Z_RLE)
    return buffer.getvalue()
