"""Classical baselines, so a model's numbers always stand next to something.

A baseline is an *image completer* paired with a *segmenter* (``NAME = IMAGE[+SEGMENTER]``):

Image completers fill the blind area only; observed pixels are kept as they are.
- ``telea``: OpenCV's Telea fast-marching inpainting (radius 5 px) of the blind area.
- ``navier-stokes``: OpenCV's Navier-Stokes inpainting (radius 5 px) of the blind area.
- ``radial``: radial edge extension: each blind pixel copies the last observed pixel on its ray
  from the FoV centre (sampled bilinearly 1.5 px inside the FoV rim).

Segmenters label the whole frame (in-FoV and beyond). None of the image completers segments, so
every image completer is paired with one of these (default ``ring-majority``):
- ``ring-majority``: the majority trainId of each ring of normalised radius ρ = d / r_FoV
  (16 rings over ρ ∈ [0, √2]), fitted on the training split; void is never the majority.
- ``polar-majority``: the same per polar cell (8 rings × 16 angular sectors), which also captures
  "road below, sky above".
A segmenter name alone (``ring-majority``) pairs it with ``radial``. Fitted tables are JSON files.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from model.errors import FishDreamerError
from model.frame import FovCircle
from model.labels import CLASS_NAMES, NUM_CLASSES, VOID

INPAINT_RADIUS = 5
EDGE_MARGIN = 1.5  # px inside the FoV rim, so bilinear sampling never reads the zeroed blind area
MAX_RADIUS = math.sqrt(2.0)  # normalised radius of the corners of a square frame around the FoV
SEGMENTERS = {"ring-majority": (16, 1), "polar-majority": (8, 16)}  # (rings, sectors)
IMAGE_COMPLETERS = ("telea", "navier-stokes", "radial")
TABLE_FORMAT = "fishdreamer-polar-majority/1"


class BaselineError(FishDreamerError, ValueError):
    """An unknown baseline name or an unusable fitted table."""


# --- image completers ----------------------------------------------------------------------------
def inpaint_opencv(image: np.ndarray, blind_mask: np.ndarray, method: str) -> np.ndarray:
    """Telea or Navier-Stokes inpainting of the blind area of an RGB uint8 [H, W, 3] image."""
    flags = {"telea": cv2.INPAINT_TELEA, "navier-stokes": cv2.INPAINT_NS}
    if method not in flags:
        raise BaselineError(f"OpenCV inpainting method {method!r} is unknown; use telea or navier-stokes")
    blind = np.asarray(blind_mask).astype(bool)
    observed = np.where(blind[..., None], 0, image).astype(np.uint8)
    filled = cv2.inpaint(observed, blind.astype(np.uint8) * 255, INPAINT_RADIUS, flags[method])
    return np.where(blind[..., None], filled, image).astype(np.uint8)


def radial_extension(image: np.ndarray, blind_mask: np.ndarray, fov_circle: FovCircle) -> np.ndarray:
    """Each blind pixel takes the colour just inside the FoV rim on its own ray from the centre."""
    height, width = image.shape[:2]
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    dx, dy = xs - fov_circle.cx, ys - fov_circle.cy
    distance = np.maximum(np.hypot(dx, dy), 1e-9)
    reach = max(fov_circle.r - EDGE_MARGIN, 0.0)
    map_x = (fov_circle.cx + dx / distance * reach - 0.5).astype(np.float32)
    map_y = (fov_circle.cy + dy / distance * reach - 0.5).astype(np.float32)
    edge = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    blind = np.asarray(blind_mask).astype(bool)
    return np.where(blind[..., None], edge, image).astype(np.uint8)


def complete_image(name: str, image: np.ndarray, blind_mask: np.ndarray, fov_circle: FovCircle) -> np.ndarray:
    if name == "radial":
        return radial_extension(image, blind_mask, fov_circle)
    return inpaint_opencv(image, blind_mask, name)


# --- segmenters ----------------------------------------------------------------------------------
@lru_cache(maxsize=8)
def polar_cells(height: int, width: int, fov_circle: FovCircle, rings: int, sectors: int) -> np.ndarray:
    """Cell index (ring · sectors + sector) of every pixel; ρ beyond √2 falls in the last ring (read-only)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    dx, dy = xs - fov_circle.cx, ys - fov_circle.cy
    rho = np.hypot(dx, dy) / fov_circle.r
    ring = np.minimum((rho / MAX_RADIUS * rings).astype(np.int64), rings - 1)
    angle = np.arctan2(dy, dx) + math.pi  # [0, 2π]
    sector = np.minimum((angle / (2 * math.pi) * sectors).astype(np.int64), sectors - 1)
    cells = ring * sectors + sector
    cells.flags.writeable = False  # cached: shared by every frame with this geometry
    return cells


@dataclass
class PolarMajority:
    """Majority trainId per polar cell (rings of normalised radius × angular sectors)."""

    rings: int
    sectors: int
    counts: np.ndarray  # int64 [rings · sectors, 19] label pixels seen per cell and class

    @classmethod
    def empty(cls, rings: int, sectors: int) -> PolarMajority:
        if rings < 1 or sectors < 1:
            raise BaselineError(f"rings and sectors must be at least 1, got {rings} and {sectors}")
        return cls(rings, sectors, np.zeros((rings * sectors, NUM_CLASSES), dtype=np.int64))

    @classmethod
    def fit(cls, samples: Iterable[tuple[np.ndarray, FovCircle]], rings: int, sectors: int) -> PolarMajority:
        """Fit from (trainId map [H, W], FoV circle) pairs; void pixels are not counted."""
        table = cls.empty(rings, sectors)
        for label, circle in samples:
            table.add(label, circle)
        if table.counts.sum() == 0:
            raise BaselineError("no labelled pixels to fit the majority table on")
        return table

    def add(self, label: np.ndarray, fov_circle: FovCircle) -> None:
        cells = polar_cells(label.shape[0], label.shape[1], fov_circle, self.rings, self.sectors)
        valid = label < NUM_CLASSES
        index = cells[valid] * NUM_CLASSES + label[valid].astype(np.int64)
        self.counts += np.bincount(index, minlength=self.counts.size).reshape(self.counts.shape)

    def majority(self) -> np.ndarray:
        """uint8 [cells]: the majority class per cell; 255 where the cell saw no labelled pixel."""
        best = self.counts.argmax(axis=1).astype(np.uint8)
        return np.where(self.counts.sum(axis=1) > 0, best, VOID).astype(np.uint8)

    def predict(self, height: int, width: int, fov_circle: FovCircle) -> np.ndarray:
        """uint8 [H, W] trainIds for a frame with this FoV circle."""
        return self.majority()[polar_cells(height, width, fov_circle, self.rings, self.sectors)]

    def to_json(self) -> dict[str, object]:
        return {
            "format": TABLE_FORMAT,
            "rings": self.rings,
            "sectors": self.sectors,
            "max_radius": MAX_RADIUS,
            "class_names": list(CLASS_NAMES),
            "majority": self.majority().tolist(),
            "counts": self.counts.tolist(),
        }

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json()) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> PolarMajority:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise BaselineError(f"cannot read the majority table {path}: {exc}") from exc
        if not isinstance(data, dict) or data.get("format") != TABLE_FORMAT:
            raise BaselineError(f"{path} is not a majority table (format {TABLE_FORMAT} expected)")
        counts = np.asarray(data["counts"], dtype=np.int64)
        rings, sectors = int(data["rings"]), int(data["sectors"])
        if counts.shape != (rings * sectors, NUM_CLASSES):
            raise BaselineError(f"{path}: counts are {counts.shape}, expected ({rings * sectors}, {NUM_CLASSES})")
        return cls(rings, sectors, counts)


# --- names ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaselineSpec:
    image: str  # one of IMAGE_COMPLETERS
    segmenter: str  # one of SEGMENTERS

    @property
    def name(self) -> str:
        return f"{self.image}+{self.segmenter}"

    @property
    def cells(self) -> tuple[int, int]:
        return SEGMENTERS[self.segmenter]


def parse_baseline(name: str) -> BaselineSpec:
    """``telea``, ``radial+polar-majority``, ``ring-majority`` (= ``radial+ring-majority``), …"""
    parts = [p.strip().lower() for p in name.split("+")]
    valid = f"image completers {', '.join(IMAGE_COMPLETERS)}, segmenters {', '.join(SEGMENTERS)}"
    if len(parts) == 1 and parts[0] in SEGMENTERS:
        return BaselineSpec("radial", parts[0])
    if len(parts) == 1 and parts[0] in IMAGE_COMPLETERS:
        return BaselineSpec(parts[0], "ring-majority")
    if len(parts) == 2 and parts[0] in IMAGE_COMPLETERS and parts[1] in SEGMENTERS:
        return BaselineSpec(parts[0], parts[1])
    raise BaselineError(f"baseline {name!r} is unknown; use IMAGE[+SEGMENTER] with {valid}")
