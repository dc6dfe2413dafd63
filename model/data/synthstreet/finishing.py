"""Whole-frame photometry once everything is painted: texture by class, colour grade, vignette, lens
blur and sensor noise."""

from __future__ import annotations

import math

import cv2
import numpy as np

from model.data.street_canvas import smooth_noise
from model.data.synthstreet.classes import (
    BICYCLE,
    BUILDING,
    BUS,
    CAR,
    FENCE,
    LIGHT,
    PERSON,
    POLE,
    RIDER,
    ROAD,
    SIDEWALK,
    SIGN,
    SKY,
    TERRAIN,
    TRUCK,
    VEGETATION,
    WALL,
)

# Per-class texture amplitudes (grey levels): fine grain, mid-scale blotches, large-scale variation.
_TEXTURE = {
    ROAD: (7.0, 5.0, 9.0),
    SIDEWALK: (6.0, 6.0, 7.0),
    BUILDING: (4.0, 6.0, 9.0),
    WALL: (6.0, 7.0, 6.0),
    FENCE: (5.0, 3.0, 3.0),
    POLE: (2.0, 2.0, 2.0),
    LIGHT: (2.0, 1.0, 1.0),
    SIGN: (2.0, 1.0, 1.0),
    VEGETATION: (14.0, 18.0, 10.0),
    TERRAIN: (10.0, 12.0, 10.0),
    SKY: (0.8, 1.0, 5.0),
    PERSON: (3.0, 3.0, 2.0),
    RIDER: (3.0, 3.0, 2.0),
    CAR: (2.0, 2.0, 3.0),
    TRUCK: (3.0, 3.0, 3.0),
    BUS: (3.0, 3.0, 3.0),
    BICYCLE: (2.0, 1.0, 1.0),
}


def _texture_luts() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    luts = np.zeros((3, 256), dtype=np.float32)
    for label, amps in _TEXTURE.items():
        luts[:, label] = amps
    return luts[0], luts[1], luts[2]


_FINE_LUT, _MID_LUT, _LARGE_LUT = _texture_luts()


def finish(rng: np.random.Generator, image: np.ndarray, label: np.ndarray) -> np.ndarray:
    """Texture by class, colour grade, vignette, lens blur and sensor noise (cheap whole-frame ops)."""
    h, w = label.shape
    fine = _unit_noise(rng, h, w)
    mid = smooth_noise(rng, h, w, 5)
    large = smooth_noise(rng, h, w, 48)
    texture = fine * np.take(_FINE_LUT, label) + mid * np.take(_MID_LUT, label)
    texture += large * np.take(_LARGE_LUT, label)
    image = cv2.add(image.astype(np.float32), cv2.merge((texture, texture, texture)))
    gains = np.array([rng.uniform(0.92, 1.08), 1.0, rng.uniform(0.92, 1.08)], dtype=np.float32)
    exposure = float(rng.uniform(0.75, 1.2))
    contrast = float(rng.uniform(0.85, 1.15))
    mean = float(image.mean())
    scale = contrast * exposure * gains
    offset = mean * (1.0 - contrast) * exposure * gains
    grade = np.concatenate([np.diag(scale), offset[:, None]], axis=1).astype(np.float32)
    image = cv2.transform(image, grade)
    ys = (np.arange(h, dtype=np.float32) - h / 2) / (h / 2)
    xs = (np.arange(w, dtype=np.float32) - w / 2) / (w / 2)
    strength = float(rng.uniform(0.0, 0.25))
    vignette = 1.0 - strength * 0.5 * (xs[None, :] ** 2 + ys[:, None] ** 2)
    image = cv2.multiply(image, cv2.merge((vignette, vignette, vignette)))
    image = cv2.GaussianBlur(image, (0, 0), float(rng.uniform(0.4, 1.0)))
    sensor = _unit_noise(rng, h, w) * float(rng.uniform(0.5, 3.0)) + 0.5
    image = cv2.add(image, cv2.merge((sensor, sensor, sensor)))
    return np.clip(image, 0, 255).astype(np.uint8)


def _unit_noise(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Zero-mean, unit-variance uniform noise: 8× cheaper than Gaussian, looks the same as grain."""
    noise = rng.random((height, width), dtype=np.float32)
    noise -= 0.5
    noise *= math.sqrt(12.0)
    return noise
