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

Defaults: the authors do not publish their k1..k4. The defaults are the Taylor coefficients of
``x / tan(x)`` at ``x = π/4 · r``, i.e. an equidistant fisheye whose FoV circle spans 90° of the
pinhole view (``r_o ∝ tan(45° · r_f)``); ``fov_fill = 0.9``.
"""

from __future__ import annotations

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

    def __post_init__(self) -> None:
        if self.size < 16:
            raise DistortionError(f"output size {self.size} px is too small; use at least 16")
        if not 0.0 < self.fov_fill <= 4.0:
            raise DistortionError(f"fov_fill must be in (0, 4], got {self.fov_fill}")
        if self.interpolation not in IMAGE_INTERPOLATIONS:
            raise DistortionError(
                f"interpolation {self.interpolation!r} is unknown; use one of {sorted(IMAGE_INTERPOLATIONS)}"
            )
        radii = np.linspace(0.0, _CORNER_RADIUS, 2049)
        poly = self.polynomial(radii)
        if np.any(poly <= 0):
            raise DistortionError(
                f"P(r) = 1 + k1 r² + … must stay positive up to the corners (r = √2); "
                f"k = {self.coefficients} reaches {poly.min():.3g}"
            )
        source_radius = radii / poly
        if np.any(np.diff(source_radius) <= 0):
            raise DistortionError(
                f"k = {self.coefficients} folds the image (r / P(r) is not increasing up to r = √2); use smaller |k|"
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
        return FovCircle(cx=half, cy=half, r=half)

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)

    def blind_mask(self) -> np.ndarray:
        """uint8 [size, size], 255 outside the FoV circle (blind), 0 inside."""
        return (_normalised_radius(self.size) > 1.0).astype(np.uint8) * 255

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


@lru_cache(maxsize=8)
def _normalised_radius(size: int) -> np.ndarray:
    centres = (np.arange(size, dtype=np.float64) + 0.5 - size / 2.0) / (size / 2.0)
    radius = np.hypot(centres[None, :], centres[:, None])
    radius.flags.writeable = False
    return radius


@lru_cache(maxsize=16)
def _source_map(distortion: FisheyeDistortion, source_width: int, source_height: int) -> tuple[np.ndarray, np.ndarray]:
    size = distortion.size
    centres = (np.arange(size, dtype=np.float64) + 0.5 - size / 2.0) / (size / 2.0)
    qx, qy = np.meshgrid(centres, centres)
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
