"""Projection and painting for SynthStreet: a pinhole camera over a flat ground plane and a canvas
that paints every polygon into the RGB image and the trainId label map with the same call, so the
labels are pixel-exact by construction.

World coordinates: X right, Y up (metres above the ground), Z forward (depth). The camera sits at
``(0, camera_height, 0)`` looking down +Z; the road centre line runs at ``X = road_offset + curve·Z²``.
Scene code positions things by ``u`` (lateral metres from the road centre line) and ``z`` (depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_SHIFT = 4  # fixed-point bits for cv2 polygon vertices: 1/16 px precision
_SCALE = float(1 << _SHIFT)
MIN_DEPTH = 0.5  # metres; nothing is painted closer, so projections stay finite


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    focal: float  # px
    centre_x: float  # px, x of the vanishing point of the road direction
    horizon_y: float  # px
    camera_height: float  # m above the ground
    road_offset: float  # m, X of the road centre line at the camera
    curve: float  # 1/m, the road bends by curve·Z² metres at depth Z

    def road_x(self, u: np.ndarray | float, z: np.ndarray | float) -> np.ndarray:
        """World X of lateral road coordinate ``u`` at depth ``z``."""
        z = np.asarray(z, dtype=np.float64)
        return self.road_offset + np.asarray(u, dtype=np.float64) + self.curve * z * z

    def project(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """World points → pixel coordinates [N, 2] (x right, y down)."""
        z = np.maximum(np.asarray(z, dtype=np.float64), MIN_DEPTH)
        px = self.centre_x + self.focal * np.asarray(x, dtype=np.float64) / z
        py = self.horizon_y + self.focal * (self.camera_height - np.asarray(y, dtype=np.float64)) / z
        return np.stack([px, py], axis=-1)

    def ground_y(self, z: float) -> float:
        """Image row of the ground at depth ``z``."""
        return self.horizon_y + self.focal * self.camera_height / max(z, MIN_DEPTH)

    def near_ground_depth(self) -> float:
        """Depth at which the ground leaves the bottom of the image."""
        return self.focal * self.camera_height / max(self.height - self.horizon_y, 1.0)

    def pixels_per_metre(self, z: float) -> float:
        return self.focal / max(z, MIN_DEPTH)

    # --- shapes in road coordinates -------------------------------------------------------------
    def ground_band(self, u0: float, u1: float, z0: float, z1: float, steps: int = 24) -> np.ndarray:
        """A strip of ground between lateral u0..u1 and depths z0..z1, following the curve."""
        depths = np.geomspace(max(z0, MIN_DEPTH), z1, steps)
        left = self.project(self.road_x(u0, depths), np.zeros_like(depths), depths)
        right = self.project(self.road_x(u1, depths[::-1]), np.zeros_like(depths), depths[::-1])
        return np.concatenate([left, right])

    def side_quad(self, u: float, z0: float, z1: float, y0: float, y1: float) -> np.ndarray:
        """A vertical plane parallel to the road (a facade, a wall) at lateral u."""
        zs = np.array([z0, z0, z1, z1])
        ys = np.array([y0, y1, y1, y0])
        return self.project(self.road_x(u, zs), ys, zs)

    def plane_point(self, u: float, z0: float, z1: float, z: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Points on the flat side plane through (u, z0) and (u, z1), so details stay inside its quad."""
        x0, x1 = float(self.road_x(u, z0)), float(self.road_x(u, z1))
        z = np.asarray(z, dtype=np.float64)
        x = x0 + (x1 - x0) * (z - z0) / max(z1 - z0, 1e-6)
        return self.project(x, y, z)

    def front_quad(self, u0: float, u1: float, z: float, y0: float, y1: float, anchor_u: float) -> np.ndarray:
        """A rectangle facing the camera at depth z; lateral extent relative to the road at anchor_u."""
        base = float(self.road_x(anchor_u, z))
        xs = base + np.array([u0, u1, u1, u0]) - anchor_u
        ys = np.array([y0, y0, y1, y1])
        return self.project(xs, ys, np.full(4, z))

    def billboard(self, u: float, z: float, local_xy: np.ndarray) -> np.ndarray:
        """A flat shape facing the camera, given in metres about its foot point (x right, y up)."""
        local_xy = np.asarray(local_xy, dtype=np.float64)
        base = float(self.road_x(u, z))
        return self.project(base + local_xy[:, 0], local_xy[:, 1], np.full(len(local_xy), z))


class Canvas:
    """RGB uint8 image + uint8 trainId map painted together (painter's algorithm, far to near)."""

    def __init__(self, width: int, height: int, fill_label: int) -> None:
        self.image = np.zeros((height, width, 3), dtype=np.uint8)
        self.label = np.full((height, width), fill_label, dtype=np.uint8)
        self.width, self.height = width, height

    @staticmethod
    def _fixed(points: np.ndarray) -> np.ndarray:
        clipped = np.clip(points, -16000.0, 16000.0)  # keep fixed-point vertices inside int32
        return np.round(clipped * _SCALE).astype(np.int32).reshape(-1, 1, 2)

    def _visible(self, points: np.ndarray) -> bool:
        return not (
            points[:, 0].max() < 0
            or points[:, 1].max() < 0
            or points[:, 0].min() > self.width
            or points[:, 1].min() > self.height
        )

    def polygon(self, points: np.ndarray, colour: tuple[float, ...], label: int | None) -> None:
        """Fill one simple polygon; ``label=None`` paints the image only (markings, windows)."""
        if len(points) < 3 or not self._visible(points):
            return
        fixed = [self._fixed(points)]
        cv2.fillPoly(self.image, fixed, _rgb(colour), cv2.LINE_8, _SHIFT)
        if label is not None:
            cv2.fillPoly(self.label, fixed, int(label), cv2.LINE_8, _SHIFT)

    def polygons(self, shapes: list[np.ndarray], colour: tuple[float, ...], label: int | None) -> None:
        """Fill several polygons that do not overlap each other, in one call."""
        fixed = [self._fixed(p) for p in shapes if len(p) >= 3 and self._visible(p)]
        if not fixed:
            return
        cv2.fillPoly(self.image, fixed, _rgb(colour), cv2.LINE_8, _SHIFT)
        if label is not None:
            cv2.fillPoly(self.label, fixed, int(label), cv2.LINE_8, _SHIFT)

    def ellipse(
        self,
        centre: tuple[float, float],
        axes: tuple[float, float],
        colour: tuple[float, ...],
        label: int | None,
        thickness: int = -1,
        angle: float = 0.0,
    ) -> None:
        cx, cy = centre
        ax, ay = max(axes[0], 0.5), max(axes[1], 0.5)
        if cx + ax < 0 or cy + ay < 0 or cx - ax > self.width or cy - ay > self.height:
            return
        args = (
            (round(cx * _SCALE), round(cy * _SCALE)),
            (round(ax * _SCALE), round(ay * _SCALE)),
            angle,
            0,
            360,
        )
        cv2.ellipse(self.image, *args, _rgb(colour), thickness, cv2.LINE_8, _SHIFT)
        if label is not None:
            cv2.ellipse(self.label, *args, int(label), thickness, cv2.LINE_8, _SHIFT)

    def line(
        self, p0: np.ndarray, p1: np.ndarray, colour: tuple[float, ...], label: int | None, thickness: int
    ) -> None:
        a = tuple(int(v) for v in np.round(np.clip(p0, -16000, 16000) * _SCALE))
        b = tuple(int(v) for v in np.round(np.clip(p1, -16000, 16000) * _SCALE))
        thickness = max(1, int(thickness))
        cv2.line(self.image, a, b, _rgb(colour), thickness, cv2.LINE_8, _SHIFT)
        if label is not None:
            cv2.line(self.label, a, b, int(label), thickness, cv2.LINE_8, _SHIFT)


def _rgb(colour: tuple[float, ...]) -> tuple[int, int, int]:
    return tuple(int(min(255, max(0, round(c)))) for c in colour[:3])  # type: ignore[return-value]


def smooth_noise(rng: np.random.Generator, height: int, width: int, cell: int) -> np.ndarray:
    """Zero-mean, unit-ish noise varying over ``cell`` px: a coarse random grid upsampled bicubically."""
    gh, gw = max(2, height // cell + 2), max(2, width // cell + 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
