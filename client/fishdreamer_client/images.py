"""What a caller may pass as a frame: encoded bytes, a file path, a NumPy array or a PIL image."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

ImageInput = bytes | bytearray | memoryview | str | Path | np.ndarray | Any  # Any: a PIL.Image.Image


def encoded_image(image: ImageInput) -> bytes:
    """The bytes to send: files are read, arrays and PIL images encoded as lossless PNG."""
    if isinstance(image, (bytes, bytearray, memoryview)):
        return bytes(image)
    if isinstance(image, (str, Path)):
        return Path(image).read_bytes()
    from PIL import Image

    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8:
            raise TypeError(f"an image array must be uint8 (RGB, RGBA or gray), got {image.dtype}")
        image = Image.fromarray(image)
    if isinstance(image, Image.Image):
        buffer = io.BytesIO()
        image.save(buffer, format="PNG")
        return buffer.getvalue()
    raise TypeError(f"cannot send {type(image).__name__} as an image: give bytes, a path, a uint8 array or a PIL image")
