"""The state one scene is painted into, and the helpers every painter shares: colour draws and
shading, the far-to-near queue of object painters, and the ground-shadow mask."""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from model.data.street_canvas import Canvas
from model.data.synthstreet.classes import SKY
from model.data.synthstreet.layout import sample_camera, sample_layout, sample_lighting
from model.data.synthstreet.palette import Colour


class Scene:
    """One seed's scene. Every random draw comes from ``rng``, so painters must draw in a fixed order."""

    def __init__(self, rng: np.random.Generator, width: int, height: int) -> None:
        self.rng = rng
        self.width, self.height = width, height
        self.lighting = sample_lighting(rng)
        self.layout = sample_layout(rng)
        self.camera = sample_camera(rng, self.layout, width, height)
        self.canvas = Canvas(width, height, fill_label=SKY)
        self.shadow = np.zeros((height, width), dtype=np.uint8)
        self.objects: list[tuple[float, Callable[[], None]]] = []  # (depth, painter) for far-to-near
        self.far = 2000.0
        self.crosswalk: tuple[float, float] | None = None  # (z0, z1), set by the road markings

    # --- colour helpers -------------------------------------------------------------------------
    def tint(self, colour: Colour, depth: float, face: str = "front") -> Colour:
        """Face shading, then aerial haze toward the horizon colour with depth."""
        shade = self.lighting.shade.get(face, 1.0)
        mix = 1.0 - math.exp(-max(depth, 0.0) / self.lighting.haze_distance)
        haze = self.lighting.sky_horizon
        return tuple(c * shade * (1 - mix) + hz * mix for c, hz in zip(colour, haze, strict=True))  # type: ignore[return-value]

    def jitter(self, colour: Colour, amount: float) -> Colour:
        brightness = self.rng.uniform(1 - amount, 1 + amount)
        return tuple(float(np.clip(c * brightness + self.rng.uniform(-8, 8), 0, 255)) for c in colour)  # type: ignore[return-value]

    def pick(self, palette: tuple[Colour, ...]) -> Colour:
        return palette[int(self.rng.integers(0, len(palette)))]

    def side_face(self, side: int) -> str:
        """Which way a roadside facade on ``side`` faces: toward the road."""
        return "right" if side < 0 else "left"

    # --- objects and shadows --------------------------------------------------------------------
    def add(self, depth: float, painter: Callable[[], None]) -> None:
        """Queue a painter; ``paint_objects`` runs the queue farthest first."""
        self.objects.append((depth, painter))

    def paint_objects(self) -> None:
        for _, paint in sorted(self.objects, key=lambda item: -item[0]):
            paint()

    def shadow_polygon(self, points: np.ndarray) -> None:
        """Mark ground pixels in shadow; ``apply_shadow`` darkens them once the ground is painted."""
        fixed = np.round(np.clip(points, -16000, 16000) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(self.shadow, [fixed], 1, cv2.LINE_8, 4)

    def apply_shadow(self) -> None:
        if self.shadow.any():
            factor = 0.55 if self.lighting.sun_side else 0.8
            dark = self.shadow.astype(bool)
            self.canvas.image[dark] = (self.canvas.image[dark] * factor).astype(np.uint8)
