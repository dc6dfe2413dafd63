"""How the served completion combines the model with a classical fill: every blind pixel of the frame.

The model sees the FoV circle's bounding square only, and on scenes unlike its training data its
image is worse than a classical fill. So the completed image is, per blind pixel,

    completed = fill + w · (model − fill)

- ``fill``: OpenCV's Navier-Stokes inpainting of the whole frame's blind area, computed at reduced
  resolution (long side ``fill_long_side``) and upsampled: it covers the frame beyond the square
  (the side bands of a 4:3 / 16:9 camera frame, clipped circles) and is the floor the model must beat.
  With ``fill_smoothing`` k > 0 each filled pixel is then blurred by a Gaussian of σ = k × its distance
  from the observed area: Navier-Stokes streaks isophotes outwards, and the farther a pixel lies from
  what was seen the less of that structure is knowable, so the squared-error-optimal guess there is a
  local mean. k is chosen by ``fishdreamer calibrate-blend`` on the calibration sets. With
  ``fill_blur_rim`` b > 0 that blur averages only the filled pixels and the observed ones within b px of
  them (a normalised convolution): a wide σ then cannot carry colour from deep inside the circle out
  into the blind area, as it does on a bright subject ringed by a dark background.
- ``w``: the model's share, read from a table indexed by the model's own confidence (softmax max)
  and the pixel's normalised radius ρ = distance / r_FoV; 0 beyond the canvas. The table is
  calibrated (``fishdreamer calibrate-blend``) as the per-cell least-squares weight
  Σ(g − f)(m − f) / Σ(m − f)² on frames disjoint from every evaluation set, so a cell where the model
  does not beat the fill gets w ≈ 0 and the completion falls back to the fill there.

Modes: ``blend`` (the table), ``model`` (w = 1 in the canvas: the model alone, fill beyond it), and
``fill`` (w = 0: the classical floor) — evaluation reports all three. ``source_map`` says per pixel
what the completed image holds: observed, model (w ≥ ½) or fill.

The table lives beside the weights in ``blend.json``; weights without one get mode ``model``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from model.errors import FishDreamerError

BLEND_FILE = "blend.json"
BLEND_FORMAT = "fishdreamer-blend/1"
MODES = ("blend", "model", "fill")
SOURCE_OBSERVED, SOURCE_MODEL, SOURCE_FILL = 0, 1, 2
DEFAULT_FILL_LONG_SIDE = 320  # NS at 320 px scored as 480 on the calibration photos, at 0.3× the CPU
INPAINT_RADIUS = 3  # px at the reduced resolution
SMOOTHING_SIGMAS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)  # px at fill resolution; σ is interpolated between
CONFIDENCE_EDGES = (0.0, 0.4, 0.55, 0.7, 0.85, 1.0)
RADIUS_EDGES = (1.0, 1.1, 1.25, 1.45, 1.75)  # the last cell reaches every ρ beyond
MAX_BLUR_RIM = 64  # px at fill resolution
SERVED_BLUR_RIM = 8  # px at fill resolution: the served recipe (scripts/calibrate_default), calibrate-blend's default


class BlendError(FishDreamerError, ValueError):
    """An unusable blend table or mode."""


@dataclass(frozen=True)
class BlendPolicy:
    mode: str = "model"
    fill_long_side: int = DEFAULT_FILL_LONG_SIDE
    fill_smoothing: float = 0.0  # k: σ = k × distance from the observed area (0: the plain Navier-Stokes fill)
    fill_blur_rim: int = 0  # b: the blur reads the fill and the observed pixels within b px of it (0: every pixel)
    confidence_edges: tuple[float, ...] = CONFIDENCE_EDGES
    radius_edges: tuple[float, ...] = RADIUS_EDGES
    weights: tuple[tuple[float, ...], ...] = field(default=())  # [confidence cell][radius cell]
    # a [1 2 1]/4 low-pass of the model's image at model size: it zeroes the period-2 checkerboard
    # that the transposed convolutions of the outpainting head leave (a binomial filter's gain at Nyquist is 0)
    deblock: bool = False
    # False: beyond the FoV circle the label is the best real class, never the model's void: the scene goes on
    # there, and a void beyond the circle is what a model learns from training frames whose corners are void
    void_beyond_fov: bool = True
    provenance: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise BlendError(f"blend mode {self.mode!r} is unknown; use one of {', '.join(MODES)}")
        if self.fill_long_side < 16:
            raise BlendError(f"fill_long_side must be at least 16 px, got {self.fill_long_side}")
        if not 0.0 <= self.fill_smoothing <= 10.0:
            raise BlendError(f"fill_smoothing must be in [0, 10], got {self.fill_smoothing}")
        if not 0 <= self.fill_blur_rim <= MAX_BLUR_RIM:
            raise BlendError(f"fill_blur_rim must be in [0, {MAX_BLUR_RIM}] px, got {self.fill_blur_rim}")
        if self.mode == "blend":
            shape = np.asarray(self.weights, dtype=np.float64).shape
            expected = (len(self.confidence_edges) - 1, len(self.radius_edges))
            if shape != expected:
                raise BlendError(f"blend weights are {shape}, the edges need {expected}")

    def fill_settings(self) -> tuple[int, float, int]:
        """``frame_fill``'s arguments after the image and mask: the fill as this policy serves it."""
        return self.fill_long_side, self.fill_smoothing, self.fill_blur_rim

    def with_mode(self, mode: str) -> BlendPolicy:
        if mode == "blend" and not self.weights:
            raise BlendError("these weights have no calibrated blend table (blend.json); use mode model or fill")
        return replace(self, mode=mode)

    def to_dict(self) -> dict:
        return {
            "format": BLEND_FORMAT, "mode": self.mode, "fill": "navier-stokes", "fill_long_side": self.fill_long_side,
            "fill_smoothing": self.fill_smoothing, "fill_blur_rim": self.fill_blur_rim,
            "confidence_edges": list(self.confidence_edges), "radius_edges": list(self.radius_edges),
            "weights": [list(row) for row in self.weights], "deblock": self.deblock,
            "void_beyond_fov": self.void_beyond_fov, "provenance": self.provenance,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict) -> BlendPolicy:
        if data.get("format") != BLEND_FORMAT:
            raise BlendError(f"blend table format {data.get('format')!r} is not {BLEND_FORMAT}")
        try:
            return cls(
                mode=data.get("mode", "blend"), fill_long_side=int(data["fill_long_side"]),
                fill_smoothing=float(data.get("fill_smoothing", 0.0)), fill_blur_rim=int(data.get("fill_blur_rim", 0)),
                confidence_edges=tuple(float(v) for v in data["confidence_edges"]),
                radius_edges=tuple(float(v) for v in data["radius_edges"]),
                weights=tuple(tuple(float(v) for v in row) for row in data["weights"]),
                deblock=bool(data.get("deblock", False)), void_beyond_fov=bool(data.get("void_beyond_fov", True)),
                provenance=dict(data.get("provenance", {})),
            )  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise BlendError(f"blend table is malformed: {exc}") from None


def load_policy(weights_dir: Path | None) -> BlendPolicy:
    """The weights' calibrated table (mode blend), or mode model when they ship none."""
    path = Path(weights_dir) / BLEND_FILE if weights_dir is not None else None
    if path is None or not path.is_file():
        return BlendPolicy()
    try:
        return BlendPolicy.from_dict(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError) as exc:
        raise BlendError(f"{path} is unreadable: {exc}") from None


_BINOMIAL = np.array([0.25, 0.5, 0.25], dtype=np.float32)


def deblock(image_hwc: np.ndarray) -> np.ndarray:
    """float32 [S, S, C] → the same after a separable [1 2 1]/4 filter (edges reflected)."""
    return cv2.sepFilter2D(image_hwc, -1, _BINOMIAL, _BINOMIAL, borderType=cv2.BORDER_REFLECT)


def distance_blur(image: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """float32 [H, W, C] blurred per pixel by a Gaussian of σ = ``sigma`` px (interpolated between fixed levels)."""
    height, width = sigma.shape
    levels = [image]
    for level in SMOOTHING_SIGMAS[1:]:
        factor = max(1, int(level // 2))  # a wide Gaussian on an area-reduced copy: ~20× cheaper, ≤ 0.03 off
        small = cv2.resize(image, (max(1, width // factor), max(1, height // factor)), interpolation=cv2.INTER_AREA)
        blurred = cv2.GaussianBlur(small, (0, 0), level / factor, borderType=cv2.BORDER_REFLECT)
        levels.append(cv2.resize(blurred, (width, height), interpolation=cv2.INTER_LINEAR) if factor > 1 else blurred)
    position = np.interp(sigma, SMOOTHING_SIGMAS, np.arange(len(SMOOTHING_SIGMAS), dtype=np.float32))
    lower = np.floor(position).astype(np.intp)
    upper = np.minimum(lower + 1, len(levels) - 1)
    t = (position - lower).astype(np.float32)[..., None]
    stack = np.stack(levels)
    rows, cols = np.indices((height, width), sparse=True)
    return stack[lower, rows, cols] * (1.0 - t) + stack[upper, rows, cols] * t


def rim_blur(image: np.ndarray, sigma: np.ndarray, hole: np.ndarray, rim: int) -> np.ndarray:
    """``distance_blur`` as a normalised convolution over the hole and the observed pixels within ``rim`` px."""
    depth = cv2.distanceTransform((hole == 0).astype(np.uint8), cv2.DIST_L2, 5)  # px inside the observed area
    read = ((hole > 0) | (depth <= rim)).astype(np.float32)
    weighted = distance_blur(np.concatenate([image * read[..., None], read[..., None]], axis=2), sigma)
    return weighted[..., :-1] / np.maximum(weighted[..., -1:], 1e-3)


def reduced_frame(input_rgb: np.ndarray, blind: np.ndarray, long_side: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The frame at fill resolution (long side ``long_side``), its hole as a uint8 0/255 mask, and the scale."""
    height, width = blind.shape
    scale = min(1.0, long_side / max(height, width))
    small_size = (max(1, round(width * scale)), max(1, round(height * scale)))
    observed = (~blind).astype(np.uint8)
    # mask-normalised area averages: rim pixels are not darkened by the zeroed blind area
    weight = cv2.resize(observed.astype(np.float32), small_size, interpolation=cv2.INTER_AREA)
    masked = cv2.copyTo(input_rgb, observed, np.zeros_like(input_rgb))
    colour = cv2.resize(masked, small_size, interpolation=cv2.INTER_AREA).astype(np.float32)
    small = np.clip(colour / np.maximum(weight, 1e-6)[..., None], 0, 255).astype(np.uint8)
    return small, (weight < 0.5).astype(np.uint8) * 255, scale


def frame_fill(
    input_rgb: np.ndarray, blind_mask: np.ndarray, long_side: int, smoothing: float = 0.0, blur_rim: int = 0
) -> np.ndarray:
    """uint8 [H, W, 3]: observed pixels kept, every blind pixel Navier-Stokes-filled at reduced resolution,
    then blurred by σ = ``smoothing`` × its distance from the observed area, reading only the fill and the
    observed pixels within ``blur_rim`` px of it when that is > 0 (see the module docstring)."""
    height, width = blind_mask.shape
    blind = blind_mask.astype(bool)
    if not blind.any():
        return input_rgb.copy()
    small, small_blind, scale = reduced_frame(input_rgb, blind, long_side)
    observed = (~blind).astype(np.uint8)
    filled = cv2.inpaint(small, small_blind, INPAINT_RADIUS, cv2.INPAINT_NS)
    if smoothing > 0 and small_blind.any():
        distance = cv2.distanceTransform(small_blind, cv2.DIST_L2, 5)  # px from the nearest observed one
        image, sigma = filled.astype(np.float32), smoothing * distance
        blurred = rim_blur(image, sigma, small_blind, blur_rim) if blur_rim else distance_blur(image, sigma)
        # only the hole is blurred: the rim blur reads nothing deep inside the circle, so it has no value there,
        # and a blind sliver thinner than a fill pixel (a circle grazing the frame's edge) upsamples from there
        filled = np.where(small_blind[..., None] > 0, np.clip(np.rint(blurred), 0, 255), filled).astype(np.uint8)
    up = cv2.resize(filled, (width, height), interpolation=cv2.INTER_LINEAR) if scale < 1 else filled
    return cv2.copyTo(input_rgb, observed, up)


def normalised_radius(shape: tuple[int, int], cx: float, cy: float, r: float, region: tuple[int, ...]) -> np.ndarray:
    """float32 ρ = distance / r over ``region`` (x0, y0, x1, y1) of a frame."""
    x0, y0, x1, y1 = region
    xs = (np.arange(x0, x1, dtype=np.float32) + 0.5 - cx) / r
    ys = (np.arange(y0, y1, dtype=np.float32) + 0.5 - cy) / r
    return np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2)


def cell_index(policy: BlendPolicy, confidence: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(confidence cell, radius cell) of each pixel, as the table indexes them."""
    conf_cells = len(policy.confidence_edges) - 1
    radius_cells = len(policy.radius_edges)
    conf = np.clip(np.searchsorted(np.asarray(policy.confidence_edges[1:-1]), confidence, "right"), 0, conf_cells - 1)
    radius = np.clip(np.searchsorted(np.asarray(policy.radius_edges[1:]), rho, "right"), 0, radius_cells - 1)
    return conf, radius


def model_weight(policy: BlendPolicy, confidence: np.ndarray, rho: np.ndarray | None) -> np.ndarray:
    """float32 w per pixel of the canvas region (see the module docstring); ``rho`` is read in mode blend only."""
    if policy.mode == "model":
        return np.ones(confidence.shape, np.float32)
    if policy.mode == "fill":
        return np.zeros(confidence.shape, np.float32)
    conf, radius = cell_index(policy, confidence, rho)
    return np.asarray(policy.weights, dtype=np.float32)[conf, radius]


def mix_ring(
    completed: np.ndarray, blind_mask: np.ndarray, region: tuple[int, int, int, int], ring: np.ndarray,
    weight: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """``completed`` (a ``frame_fill``, changed in place) with the model ring mixed into its blind pixels by ``w``."""
    x0, y0, x1, y1 = region
    if x1 <= x0 or y1 <= y0 or not weight.any():
        return completed
    fill_region = np.ascontiguousarray(completed[y0:y1, x0:x1])
    if weight.min() >= 1.0:  # the model alone: no mixing
        mixed = ring
    else:  # OpenCV's per-pixel weighted sum, ~10× numpy's float arithmetic here
        weight = np.ascontiguousarray(weight, dtype=np.float32)
        mixed = cv2.blendLinear(np.ascontiguousarray(ring), fill_region, weight, 1.0 - weight)
    completed[y0:y1, x0:x1] = cv2.copyTo(mixed, blind_mask[y0:y1, x0:x1], fill_region)
    return completed


def source_map(blind_mask: np.ndarray, region: tuple[int, int, int, int], weight: np.ndarray) -> np.ndarray:
    """uint8 [H, W]: 0 observed, 1 model (w ≥ ½), 2 classical fill."""
    sources = np.where(blind_mask.astype(bool), np.uint8(SOURCE_FILL), np.uint8(SOURCE_OBSERVED))
    x0, y0, x1, y1 = region
    if x1 > x0 and y1 > y0:
        inside = sources[y0:y1, x0:x1]
        inside[(inside == SOURCE_FILL) & (weight >= 0.5)] = SOURCE_MODEL
    return sources
