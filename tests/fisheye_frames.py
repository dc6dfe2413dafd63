"""Synthetic fisheye frames for the pre/post-processing tests: a textured disc on a dark border."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image


def fisheye_frame(
    width: int,
    height: int,
    cx: float,
    cy: float,
    r: float,
    *,
    noise: float = 2.0,
    seed: int = 0,
    border_level: float = 0.0,
) -> np.ndarray:
    """RGB uint8 [H, W, 3]: smooth colourful texture where the pixel centre is inside the circle."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    scene = np.stack(
        [
            130 + 60 * np.sin(xx / 17.0) + 40 * np.cos(yy / 23.0),
            110 + 50 * np.cos(xx / 11.0 + yy / 31.0),
            100 + 45 * np.sin(yy / 13.0),
        ],
        axis=-1,
    )
    inside = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    frame = np.where(inside[..., None], scene, border_level)
    frame = frame + rng.normal(0.0, noise, frame.shape)
    return np.clip(np.rint(frame), 0, 255).astype(np.uint8)


def random_rgb(width: int, height: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def encoded(image: Image.Image, fmt: str = "PNG", **params) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=fmt, **params)
    return buffer.getvalue()


def lens_rim_frame(width: int, height: int, cx: float, cy: float, r: float, soft: float) -> tuple[np.ndarray, ...]:
    """A frame whose disc darkens linearly to black over its last ``soft`` px (4×4 supersampled), and that lens."""
    scene = fisheye_frame(width, height, cx, cy, 10 * max(width, height), noise=0).astype(np.float64)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    lens = np.zeros((height, width))
    for oy in (np.arange(4) + 0.5) / 4:
        for ox in (np.arange(4) + 0.5) / 4:
            lens += np.clip((r - np.hypot(xx + ox - cx, yy + oy - cy)) / soft, 0, 1) / 16
    return np.rint(scene * lens[..., None]).astype(np.uint8), lens
