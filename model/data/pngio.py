"""Lossless PNG files for datasets: atomic writes (a killed run never leaves half a file) and hashes."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import cv2
import numpy as np

from model.data import DatasetError

PNG_COMPRESSION = 1  # zlib level 1: ~2× faster than OpenCV's default for a few % more bytes


def encode_png(array: np.ndarray, rgb: bool = False) -> bytes:
    """uint8 [H, W] or RGB uint8 [H, W, 3] → PNG bytes (deterministic for equal input)."""
    if rgb:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    ok, buffer = cv2.imencode(".png", array, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise DatasetError(f"could not encode a {array.shape} {array.dtype} array as PNG")
    return buffer.tobytes()


def write_atomic(path: Path, data: bytes) -> str:
    """Write bytes via a temporary file and rename; returns the sha256 of the data."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_bytes(data)
    os.replace(temporary, path)
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"cannot read image {path}: missing, unreadable or not an image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_gray(path: Path) -> np.ndarray:
    """A single-channel 8-bit PNG (label map or mask)."""
    array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise DatasetError(f"cannot read label map {path}: missing, unreadable or not an image")
    if array.ndim != 2:
        raise DatasetError(f"label map {path} has {array.shape[2]} channels; expected a single-channel PNG of ids")
    if array.dtype != np.uint8:
        if array.max() > 255:
            raise DatasetError(f"label map {path} holds values above 255; expected 8-bit ids")
        array = array.astype(np.uint8)
    return array
