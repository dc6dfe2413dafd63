"""Seeded per-sample lens geometry: varied k1…k4, FoV radius, centre and clipped circles.

One ``LensVariation`` plus a sample's stem gives that sample's ``FisheyeDistortion``, the same in
every process and on every machine (the draw is seeded by the seed and a CRC of the stem), so a set
derived with it is regenerable bit for bit and any sample can be re-derived alone.

Two geometries:
- ``frame``: as a user's photograph arrives: the circle's radius and centre vary in the frame,
  including circles larger than the frame (clipped by it). With ``void_free`` the FoV fill is fitted
  so every output pixel samples the source (real photographs have nothing beyond their edges, and
  the blind area must have ground truth everywhere to be scored). With ``cover_frame`` the circle's
  bounding square (the service's canvas) always covers the frame: the service completes the canvas
  only and leaves frame pixels beyond it as they are, which would score the crop, not the model.
- ``canvas``: as the model sees a frame after the service's crop (the circle inscribed in the
  canvas): k1…k4 and the FoV fill vary, and sometimes bands beyond the sensor's edge are blind
  although their ground truth is kept (a clipped circle, seen from the canvas).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass

import numpy as np

from model.data.distortion import DistortionError, FisheyeDistortion, void_free_fov_fill

GEOMETRIES = ("frame", "canvas")
_MAX_TRIES = 32


def equidistant_k(half_angle: float) -> tuple[float, float, float, float]:
    """k1…k4 of the Taylor series of x / tan(x) at x = half_angle · r (the derivation's default family)."""
    x = half_angle
    return (-(x**2) / 3, -(x**4) / 45, -2 * x**6 / 945, -(x**8) / 4725)


@dataclass(frozen=True)
class LensVariation:
    seed: int
    geometry: str = "frame"
    half_angle_deg: tuple[float, float] = (30.0, 55.0)  # FoV half-angle of the equidistant family
    k_jitter: float = 0.3  # each k_i scaled by 1 ± this
    radius: tuple[float, float] = (0.8, 1.35)  # frame: circle radius / (size/2); > 1 is clipped by the frame
    offset: float = 0.08  # frame: centre offset / (size/2)
    inscribed_probability: float = 0.0  # frame: share of draws with the release's centred, inscribed circle
    cover_frame: bool = False  # frame: radius at least 1 + |offset| (the canvas covers the frame)
    fov_fill: tuple[float, float] = (0.8, 1.0)  # frame + void_free: × the fitted fill; canvas: the fill itself
    clip_probability: float = 0.3  # canvas: share of samples with a band beyond the sensor's edge
    clip_max: float = 0.18  # canvas: widest band, as a fraction of the side
    void_free: bool = True

    def __post_init__(self) -> None:
        if self.geometry not in GEOMETRIES:
            raise DistortionError(f"lens geometry {self.geometry!r} is unknown; use one of {GEOMETRIES}")

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)

    def rng(self, stem: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(stem.encode())])

    def draw(self, base: FisheyeDistortion, stem: str, source_width: int, source_height: int) -> FisheyeDistortion:
        """This sample's distortion; draws again (same stream) until the polynomial is usable."""
        rng = self.rng(stem)
        for _ in range(_MAX_TRIES):
            try:
                return self._draw_once(rng, base, source_width, source_height)
            except DistortionError:
                continue
        return base  # pragma: no cover - only with ranges no draw can satisfy

    def _draw_once(
        self, rng: np.random.Generator, base: FisheyeDistortion, source_width: int, source_height: int
    ) -> FisheyeDistortion:
        angle = math.radians(float(rng.uniform(*self.half_angle_deg)))
        k = [c * float(rng.uniform(1 - self.k_jitter, 1 + self.k_jitter)) for c in equidistant_k(angle)]
        k = [round(c, 8) for c in k]
        if self.geometry == "frame":
            radius = float(rng.uniform(*self.radius))
            dx, dy = (float(v) for v in rng.uniform(-self.offset, self.offset, 2))
            if rng.random() < self.inscribed_probability:
                radius, dx, dy = 1.0, 0.0, 0.0
            elif self.cover_frame:
                radius = max(radius, 1.0 + max(abs(dx), abs(dy)))
            candidate = dataclasses.replace(
                base, k1=k[0], k2=k[1], k3=k[2], k4=k[3], circle_radius=round(radius, 6),
                circle_dx=round(dx, 6), circle_dy=round(dy, 6),
            )  # fmt: skip
            fill = float(rng.uniform(*self.fov_fill))
            if self.void_free:
                fill *= void_free_fov_fill(candidate, source_width, source_height)
            return dataclasses.replace(candidate, fov_fill=round(fill, 6))
        clips = [0.0, 0.0, 0.0, 0.0]
        if rng.random() < self.clip_probability:
            for side in rng.choice(4, size=int(rng.integers(1, 3)), replace=False):
                clips[int(side)] = round(float(rng.uniform(0.03, self.clip_max)), 6)
        fill = round(float(rng.uniform(*self.fov_fill)), 6)
        return dataclasses.replace(
            base, k1=k[0], k2=k[1], k3=k[2], k4=k[3], fov_fill=fill, clip_left=clips[0], clip_top=clips[1],
            clip_right=clips[2], clip_bottom=clips[3],
        )  # fmt: skip
