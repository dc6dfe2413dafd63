"""The paper's pinhole → fisheye derivation (Datasets section, after FisheyeEX).

The fourth-order polynomial radial model ``x_d = x_o · P(r_f)``, ``y_d = y_o · P(r_f)`` with
``P(r) = 1 + k1 r² + k2 r⁴ + k3 r⁶ + k4 r⁸`` and ``r_f`` the distance of the *distorted* pixel from
the distortion centre. Because ``r_f`` is measured in the output, the backward map needed for
resampling is explicit: ``p_o = p_d / P(|p_d|)``.

Coordinates (documented because the geometry of every derived set follows from them):
- Output: a square of ``size`` px. A pixel centre ``(u, v)`` (``u = column + 0.5``) has normalised
  position ``q = ((u, v) - size/2) / (size/2)``; ``r_f = |q|``. The FoV circle is ``r_f <= 1``:
  centred, radius ``size/2`` — the release's geometry (mask 1 = blind outside it).
- Source: ``p_o = q / P(r_f)`` is scaled by ``P(1) · fov_fill · min(W, H)/2`` pixels about the source
  centre, so the FoV rim lands at ``fov_fill`` of the source's half short side and every pixel inside
  the FoV sees real data. Only the central square of a wide source is used.
- Output pixels whose source point falls outside the source image are *void*: label 255, image 0.
  With the defaults they are the far corners of the blind area (≈ 2.5 % of the frame for a 2:1
  source such as Cityscapes; ≈ 12 % of the blind area).

Varied geometry (real-photo evaluation, domain randomisation), all off by default so the release
geometry and every existing manifest stay as they were:
- ``circle_radius``, ``circle_dx``, ``circle_dy``: the FoV circle's radius and centre offset as
  fractions of ``size/2`` (radius > 1 or an offset centre gives a circle clipped by the frame, as a
  full-frame fisheye shows); ``r_f`` is then measured from that centre in units of that radius.
- ``clip_left`` … ``clip_bottom``: fractions of the side beyond the sensor's edge. Those bands are
  blind (in the mask) although the image keeps their ground truth: in the service's canvas geometry
  this is what a circle clipped by the frame looks like (zero padding beyond the image edge).

Defaults: the authors do not publish their k1..k4. The defaults are the Taylor coefficients of
``x / tan(x)`` at ``x = π/4 · r``, i.e. an equidistant fisheye whose FoV circle spans 90° of the
pinhole view (``r_o ∝ tan(45° · r_f)``); ``fov_fill = 0.9``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from functools import lru_cache

import cv2
import numpy as np

from model.errors import FishDreamerError
from model.frame import FovCircle
from model.labels import VOID

_X = math.pi / 4  # half-angle of the FoV circle in the equidistant default
DEFAULT_K: tuple[float, float, float, float] = (
    round(-(_X**2) / 3, 8),
    round(-(_X**4) / 45, 8),
    round(-2 * _X**6 / 945, 8),
    round(-(_X**8) / 4725, 8),
)
DEFAULT_SIZE = 512
DEFAULT_FOV_FILL = 0.9
IMAGE_INTERPOLATIONS = {"bilinear": cv2.INTER_LINEAR, "bicubic": cv2.INTER_CUBIC}
_CORNER_RADIUS = math.sqrt(2.0)  # normalised radius of the output square's corners


class DistortionError(FishDreamerError, ValueError):
    """The distortion parameters do not describe a usable, one-to-one fisheye mapping."""


@dataclass(frozen=True)
class FisheyeDistortion:
    """Parameters of the derivation; ``asdict`` of it is what a manifest records."""

    k1: float = DEFAULT_K[0]
    k2: float = DEFAULT_K[1]
    k3: float = DEFAULT_K[2]
    k4: float = DEFAULT_K[3]
    size: int = DEFAULT_SIZE
    fov_fill: float = DEFAULT_FOV_FILL
    interpolation: str = "bilinear"
    circle_radius: float = 1.0
    circle_dx: float = 0.0
    circle_dy: float = 0.0
    clip_left: float = 0.0
    clip_top: float = 0.0
    clip_right: float = 0.0
    clip_bottom: float = 0.0

    def __post_init__(self) -> None:
        if self.size < 16:
            raise DistortionError(f"output size {self.size} px is too small; use at least 16")
        if not 0.0 < self.fov_fill <= 4.0:
            raise DistortionError(f"fov_fill must be in (0, 4], got {self.fov_fill}")
        if self.interpolation not in IMAGE_INTERPOLATIONS:
            raise DistortionError(
                f"interpolation {self.interpolation!r} is unknown; use one of {sorted(IMAGE_INTERPOLATIONS)}"
            )
        if not 0.1 <= self.circle_radius <= 4.0:
            raise DistortionError(f"circle_radius must be in [0.1, 4], got {self.circle_radius}")
        if max(abs(self.circle_dx), abs(self.circle_dy)) > 1.0:
            raise DistortionError("circle_dx and circle_dy must be in [-1, 1] (the centre stays in the frame)")
        clips = (self.clip_left, self.clip_top, self.clip_right, self.clip_bottom)
        if min(clips) < 0 or self.clip_left + self.clip_right >= 1 or self.clip_top + self.clip_bottom >= 1:
            raise DistortionError(f"clip fractions must be >= 0 and leave part of the frame, got {clips}")
        reach = self.max_radius()
        radii = np.linspace(0.0, reach, 2049)
        poly = self.polynomial(radii)
        if np.any(poly <= 0):
            raise DistortionError(
                f"P(r) = 1 + k1 r² + … must stay positive up to the corners (r = {reach:.3g}); "
                f"k = {self.coefficients} reaches {poly.min():.3g}"
            )
        source_radius = radii / poly
        if np.any(np.diff(source_radius) <= 0):
            raise DistortionError(
                f"k = {self.coefficients} folds the image (r / P(r) is not increasing up to r = {reach:.3g}); "
                "use smaller |k|"
            )

    @property
    def coefficients(self) -> tuple[float, float, float, float]:
        return (self.k1, self.k2, self.k3, self.k4)

    def polynomial(self, radius: np.ndarray | float) -> np.ndarray:
        """P(r) = 1 + k1 r² + k2 r⁴ + k3 r⁶ + k4 r⁸."""
        r2 = np.asarray(radius, dtype=np.float64) ** 2
        return 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * (self.k3 + r2 * self.k4)))

    def fov_circle(self) -> FovCircle:
        half = self.size / 2.0
        return FovCircle(cx=half * (1 + self.circle_dx), cy=half * (1 + self.circle_dy), r=half * self.circle_radius)

    def max_radius(self) -> float:
        """Largest normalised radius r_f in the frame (its farthest corner from the circle centre)."""
        if self.circle_radius == 1.0 and self.circle_dx == 0.0 and self.circle_dy == 0.0:
            return _CORNER_RADIUS
        dx, dy = 1.0 + abs(self.circle_dx), 1.0 + abs(self.circle_dy)
        return math.hypot(dx, dy) / self.circle_radius

    def as_dict(self) -> dict[str, float | int | str]:
        """The parameters; the varied-geometry ones only when set, so default manifests are unchanged."""
        values = asdict(self)
        for name in _GEOMETRY_DEFAULTS:
            if values[name] == _GEOMETRY_DEFAULTS[name]:
                del values[name]
        return values

    def blind_mask(self) -> np.ndarray:
        """uint8 [size, size], 255 outside the FoV circle or beyond the sensor's edge (blind), 0 inside."""
        blind = _normalised_radius(self.size, self.circle_radius, self.circle_dx, self.circle_dy) > 1.0
        if any((self.clip_left, self.clip_top, self.clip_right, self.clip_bottom)):
            centres = (np.arange(self.size) + 0.5) / self.size
            outside_x = (centres < self.clip_left) | (centres > 1.0 - self.clip_right)
            outside_y = (centres < self.clip_top) | (centres > 1.0 - self.clip_bottom)
            blind = blind | outside_x[None, :] | outside_y[:, None]
        return blind.astype(np.uint8) * 255

    def source_map(self, source_width: int, source_height: int) -> tuple[np.ndarray, np.ndarray]:
        """Source coordinates (pixel-centre index convention, as ``cv2.remap``) of each output pixel."""
        return _source_map(self, source_width, source_height)

    def apply(
        self, image: np.ndarray, label: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Distort an RGB uint8 [H, W, 3] image and its trainId label map [H, W].

        Returns ``(fisheye_image, fisheye_label, mask)``: the complete fisheye image (void pixels 0),
        the complete label map (nearest neighbour, void 255) and the blind mask (255 = blind).
        """
        height, width = image.shape[:2]
        if label is not None and label.shape[:2] != (height, width):
            raise DistortionError(
                f"label map is {label.shape[1]}×{label.shape[0]} px but the image is {width}×{height} px"
            )
        map_x, map_y = self.source_map(width, height)
        valid = _nearest_valid(map_x, map_y, width, height)
        fisheye = _resample_image(image, map_x, map_y, self.size, IMAGE_INTERPOLATIONS[self.interpolation])
        fisheye[~valid] = 0
        fisheye_label = None
        if label is not None:
            fisheye_label = np.full((self.size, self.size), VOID, dtype=np.uint8)
            cols = np.floor(map_x[valid] + 0.5).astype(np.intp)
            rows = np.floor(map_y[valid] + 0.5).astype(np.intp)
            fisheye_label[valid] = label[rows, cols]
        return fisheye, fisheye_label, self.blind_mask()


_GEOMETRY_DEFAULTS = {"circle_radius": 1.0, "circle_dx": 0.0, "circle_dy": 0.0, "clip_left": 0.0,
                      "clip_top": 0.0, "clip_right": 0.0, "clip_bottom": 0.0}  # fmt: skip


def _normalised_axes(size: int, radius: float, dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre positions relative to the circle centre, in circle radii, along x and y."""
    half = size / 2.0
    base = np.arange(size, dtype=np.float64) + 0.5
    return (base - half * (1 + dx)) / (half * radius), (base - half * (1 + dy)) / (half * radius)


@lru_cache(maxsize=8)
def _normalised_radius(size: int, radius: float = 1.0, dx: float = 0.0, dy: float = 0.0) -> np.ndarray:
    xs, ys = _normalised_axes(size, radius, dx, dy)
    distance = np.hypot(xs[None, :], ys[:, None])
    distance.flags.writeable = False
    return distance


@lru_cache(maxsize=16)
def _source_map(distortion: FisheyeDistortion, source_width: int, source_height: int) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = _normalised_axes(distortion.size, distortion.circle_radius, distortion.circle_dx, distortion.circle_dy)
    qx, qy = np.meshgrid(xs, ys)
    radius = np.hypot(qx, qy)
    scale = distortion.polynomial(1.0) * distortion.fov_fill * min(source_width, source_height) / 2.0
    factor = scale / distortion.polynomial(radius)
    # continuous source position minus 0.5 = index coordinates with pixel centres on integers
    map_x = (source_width / 2.0 + qx * factor - 0.5).astype(np.float32)
    map_y = (source_height / 2.0 + qy * factor - 0.5).astype(np.float32)
    map_x.flags.writeable = False
    map_y.flags.writeable = False
    return map_x, map_y


def _nearest_valid(map_x: np.ndarray, map_y: np.ndarray, width: int, height: int) -> np.ndarray:
    cols = np.floor(map_x + 0.5)
    rows = np.floor(map_y + 0.5)
    return (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)


def _resample_image(
    image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, size: int, interpolation: int
) -> np.ndarray:
    """Remap with an area pre-shrink when the centre of the map minifies, so the output is not aliased."""
    height, width = image.shape[:2]
    centre = size // 2
    step = float(np.hypot(map_x[centre, centre + 1] - map_x[centre, centre], 0.0))  # source px per output px
    if step > 1.25:
        new_w, new_h = max(1, round(width / step)), max(1, round(height / step))
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
        map_x = (map_x + 0.5) * (new_w / width) - 0.5
        map_y = (map_y + 0.5) * (new_h / height) - 0.5
    return cv2.remap(
        np.ascontiguousarray(image), map_x, map_y, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )


def void_free_fov_fill(distortion: FisheyeDistortion, source_width: int, source_height: int) -> float:
    """The largest ``fov_fill`` for which every output pixel samples inside the source (no void).

    The source map is linear in ``fov_fill`` about the source centre, so one map at fill 1 gives it.
    """
    unit = dataclasses.replace(distortion, fov_fill=1.0)
    map_x, map_y = unit.source_map(source_width, source_height)
    reach_x = float(np.abs(map_x + 0.5 - source_width / 2.0).max())
    reach_y = float(np.abs(map_y + 0.5 - source_height / 2.0).max())
    # nearest-neighbour validity needs the rounded position inside: keep a pixel of margin
    return min((source_width / 2.0 - 1.0) / reach_x, (source_height / 2.0 - 1.0) / reach_y, 4.0)
