"""True-fisheye frames rendered from 360° panoramas: ground truth for every pixel of the frame.

A panorama (equirectangular, every direction) gives an exact fisheye render from any orientation, so
the blind area has ground truth beyond the circle *and* beyond its bounding square — the geometry a
camera frame (4:3, 16:9, circle off-centre or clipped) really has. The derived-set layout is the
usual one (``model.data``): ``OUT/test/<panorama>/<stem>_leftImg8bit.png`` is the whole rendered
frame, ``_mask.png`` marks the pixels outside the FoV circle (255 = blind); the manifest records
each sample's circle, so ``fishdreamer evaluate`` scores it as it scores any derived set.

Projection: equidistant (``θ = ρ · θ_fov``, ρ the distance from the circle's centre over its
radius), camera x right, y down, z forward; world longitude 0 at the panorama's centre column.
Each view draws (seeded by the set's seed and the panorama's name) its frame geometry, the lens'
half-angle, yaw, pitch and roll; the half-angle is lowered where needed so no frame corner looks
further than 178° off-axis. Rendering supersamples 2× per axis and area-averages.

HDR panoramas are tone-mapped once per panorama (Reinhard's global operator on luminance with the
log-average key 0.18, white point at the 99.5th percentile, sRGB encoding), so every view of one
panorama shares one exposure, as one camera's frames would.

``build_panorama_set(OUT)`` (CLI ``fishdreamer panorama-set OUT``) reads Debian's ``blender-data``
studio-light worlds (8 CC0 HDRIs by Greg Zaal, 1024×512 EXR) and needs the ``OpenEXR`` package;
``render_fisheye`` takes any float or uint8 equirectangular array (tests feed a generated one).
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from model.data import IMAGE_SUFFIX, MANIFEST_NAME, MASK_SUFFIX, DatasetError
from model.data.pngio import encode_png, write_atomic
from model.frame import FovCircle

BLENDER_WORLDS = Path("/usr/share/blender/datafiles/studiolights/world")
SPLIT = "test"
DEFAULT_SEED = 21
DEFAULT_VIEWS = 4
MAX_OFF_AXIS_DEG = 178.0  # a corner looking straight backwards would sample the antipode's seam
SUPERSAMPLE = 2
MANIFEST_FORMAT = "fishdreamer-panorama-set/1"

# (name, width, height, circle radius / (height / 2), max centre offset / (height / 2)); one per view, cycled.
FRAME_SHAPES: tuple[tuple[str, int, int, float, float], ...] = (
    ("square", 512, 512, 1.0, 0.0),  # the release's geometry: circle inscribed
    ("4:3", 640, 480, 1.0, 0.06),
    ("16:9", 854, 480, 1.0, 0.06),
    ("4:3-clipped", 640, 480, 1.25, 0.06),  # a full-frame fisheye: the circle is cut by the frame
)


@dataclass(frozen=True)
class FisheyeView:
    """One rendered frame's geometry and orientation."""

    shape: str
    width: int
    height: int
    cx: float
    cy: float
    r: float
    half_angle_deg: float  # the lens' off-axis angle at the FoV circle
    yaw_deg: float
    pitch_deg: float
    roll_deg: float

    @property
    def fov_circle(self) -> FovCircle:
        return FovCircle(cx=self.cx, cy=self.cy, r=self.r)


def frame_shapes(names: str | None) -> tuple[tuple, ...]:
    """The frame shapes of ``FRAME_SHAPES`` named in a comma-separated list (None: all four)."""
    if not names:
        return FRAME_SHAPES
    known = {shape[0]: shape for shape in FRAME_SHAPES}
    wanted = [name.strip() for name in names.split(",") if name.strip()]
    unknown = [name for name in wanted if name not in known]
    if unknown or not wanted:
        raise DatasetError(f"unknown frame shape(s) {unknown or names!r}; choose from {', '.join(known)}")
    return tuple(known[name] for name in wanted)


def draw_view(rng: np.random.Generator, index: int, shapes: tuple[tuple, ...] = FRAME_SHAPES) -> FisheyeView:
    """The ``index``-th view's frame shape (cycled through ``shapes``), lens and orientation."""
    shape, width, height, radius, offset = shapes[index % len(shapes)]
    half = height / 2.0
    r = radius * half
    cx = width / 2.0 + float(rng.uniform(-offset, offset)) * half
    cy = height / 2.0 + float(rng.uniform(-offset, offset)) * half
    corner = max(math.hypot(x - cx, y - cy) for x in (0.0, width) for y in (0.0, height))
    half_angle = min(float(rng.uniform(80.0, 100.0)), MAX_OFF_AXIS_DEG * r / corner)
    return FisheyeView(
        shape=shape, width=width, height=height, cx=cx, cy=cy, r=r, half_angle_deg=half_angle,
        yaw_deg=float(rng.uniform(-180.0, 180.0)), pitch_deg=float(rng.uniform(-25.0, 25.0)),
        roll_deg=float(rng.uniform(-8.0, 8.0)),
    )  # fmt: skip


def _rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Camera → world rotation: roll about z (forward), then pitch about x (right), then yaw about y (down)."""
    y, p, r = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    roll = np.array([[math.cos(r), -math.sin(r), 0.0], [math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]])
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(p), math.sin(p)], [0.0, -math.sin(p), math.cos(p)]])
    yaw = np.array([[math.cos(y), 0.0, math.sin(y)], [0.0, 1.0, 0.0], [-math.sin(y), 0.0, math.cos(y)]])
    return yaw @ pitch @ roll


def equirect_maps(view: FisheyeView, pano_width: int, pano_height: int, scale: int = 1) -> tuple[np.ndarray, ...]:
    """cv2.remap maps (float32 [H·scale, W·scale]) from the fisheye frame into the panorama."""
    xs = (np.arange(view.width * scale, dtype=np.float64) + 0.5) / scale
    ys = (np.arange(view.height * scale, dtype=np.float64) + 0.5) / scale
    dx, dy = xs[None, :] - view.cx, ys[:, None] - view.cy
    rho = np.hypot(dx, dy) / view.r
    theta = rho * math.radians(view.half_angle_deg)
    phi = np.arctan2(dy, dx)
    camera = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)
    world = camera @ _rotation(view.yaw_deg, view.pitch_deg, view.roll_deg).T
    longitude = np.arctan2(world[..., 0], world[..., 2])
    latitude = np.arcsin(np.clip(-world[..., 1], -1.0, 1.0))  # y points down; latitude up
    map_x = (longitude / (2.0 * math.pi) + 0.5) * pano_width - 0.5
    map_y = (0.5 - latitude / math.pi) * pano_height - 0.5
    return np.mod(map_x, pano_width).astype(np.float32), np.clip(map_y, 0.0, pano_height - 1.0).astype(np.float32)


def render_fisheye(panorama: np.ndarray, view: FisheyeView) -> np.ndarray:
    """The view's whole frame, same dtype as ``panorama`` ([h, w, 3] equirectangular)."""
    height, width = panorama.shape[:2]
    source = panorama.astype(np.float32)
    # one wrapped column each side, so bilinear sampling across longitude ±180° reads real pixels
    source = np.concatenate([source[:, -1:], source, source[:, :1]], axis=1)
    map_x, map_y = equirect_maps(view, width, height, SUPERSAMPLE)
    frame = cv2.remap(source, map_x + 1.0, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    frame = cv2.resize(frame, (view.width, view.height), interpolation=cv2.INTER_AREA)
    if panorama.dtype == np.uint8:
        return np.clip(np.rint(frame), 0, 255).astype(np.uint8)
    return frame


def blind_mask(view: FisheyeView) -> np.ndarray:
    """uint8 [H, W], 255 outside the FoV circle (pixel-centre rule, as the service's)."""
    xs = np.arange(view.width, dtype=np.float64) + 0.5
    ys = np.arange(view.height, dtype=np.float64) + 0.5
    outside = np.hypot(xs[None, :] - view.cx, ys[:, None] - view.cy) > view.r
    return (outside * 255).astype(np.uint8)


def tone_map(hdr: np.ndarray) -> np.ndarray:
    """Linear HDR RGB float [h, w, 3] → sRGB uint8 (Reinhard global operator, key 0.18)."""
    hdr = np.maximum(np.nan_to_num(hdr.astype(np.float64), nan=0.0, posinf=0.0), 0.0)
    luminance = hdr @ np.array([0.2126, 0.7152, 0.0722])
    key = 0.18 / math.exp(float(np.mean(np.log(luminance + 1e-6))))
    scaled = luminance * key
    white = max(float(np.percentile(scaled, 99.5)), 1e-6)
    mapped = scaled * (1.0 + scaled / white**2) / (1.0 + scaled)
    linear = np.clip(hdr * (mapped / np.maximum(luminance, 1e-9))[..., None], 0.0, 1.0)
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1.0 / 2.4) - 0.055)
    return np.clip(np.rint(srgb * 255.0), 0, 255).astype(np.uint8)


def read_exr(path: Path) -> np.ndarray:
    """An RGB EXR (any compression OpenEXR reads, DWAB included) → float32 [h, w, 3]."""
    try:
        import OpenEXR
    except ImportError:
        raise DatasetError("reading EXR panoramas needs the OpenEXR package (pip install OpenEXR)") from None
    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        if "RGB" in channels:
            return np.asarray(channels["RGB"].pixels, dtype=np.float32)
        try:
            return np.stack([np.asarray(channels[c].pixels, dtype=np.float32) for c in "RGB"], axis=-1)
        except KeyError:
            raise DatasetError(f"{path} has no R, G, B channels (found {sorted(channels)})") from None


def view_rng(seed: int, name: str) -> np.random.Generator:
    """The views of one panorama: seeded by the set's seed and a CRC of its name (order-independent)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def render_panorama_views(
    panorama: np.ndarray, name: str, views: int, seed: int, shapes: tuple[tuple, ...] = FRAME_SHAPES
) -> list[tuple[FisheyeView, ...]]:
    """[(view, frame uint8, mask uint8), …] of one tone-mapped (uint8) panorama."""
    rng = view_rng(seed, name)
    rendered = []
    for index in range(views):
        view = draw_view(rng, index, shapes)
        rendered.append((view, render_fisheye(panorama, view), blind_mask(view)))
    return rendered


def write_panorama_views(
    out: Path,
    name: str,
    panorama: np.ndarray,
    views: int,
    seed: int,
    split: str = SPLIT,
    shapes: tuple[tuple, ...] = FRAME_SHAPES,
) -> list[dict]:
    """Render one tone-mapped panorama's views into ``out/<split>/<name>``; returns their manifest records."""
    records = []
    for index, (view, frame, mask) in enumerate(render_panorama_views(panorama, name, views, seed, shapes)):
        stem = f"{name}-v{index}"
        folder = Path(out) / split / name
        write_atomic(folder / f"{stem}{IMAGE_SUFFIX}", encode_png(frame, rgb=True))
        write_atomic(folder / f"{stem}{MASK_SUFFIX}", encode_png(mask))
        records.append({
            "split": split, "city": name, "stem": stem, "view": asdict(view), "fov_circle": asdict(view.fov_circle),
        })  # fmt: skip
    return records


def write_manifest(
    out: Path,
    files: list[dict],
    source: dict,
    views: int,
    seed: int,
    split: str = SPLIT,
    shapes: tuple[tuple, ...] = FRAME_SHAPES,
) -> dict[str, object]:
    manifest = {
        "format": MANIFEST_FORMAT, "source": source, "seed": seed, "views_per_panorama": views,
        "frame_shapes": [list(s) for s in shapes], "projection": "equidistant",
        "splits": {split: len(files)}, "count": len(files), "files": files,
    }  # fmt: skip
    write_atomic(Path(out) / MANIFEST_NAME, (json.dumps(manifest, indent=1) + "\n").encode())
    return manifest


def build_panorama_set(
    out: Path, worlds: Path = BLENDER_WORLDS, views: int = DEFAULT_VIEWS, seed: int = DEFAULT_SEED
) -> dict[str, object]:
    """Render ``views`` frames of every ``*.exr`` in ``worlds`` into ``out``; returns the manifest."""
    paths = sorted(Path(worlds).glob("*.exr"))
    if not paths:
        raise DatasetError(f"no *.exr panoramas in {worlds}; install Debian's blender-data or pass another folder")
    files = []
    for path in paths:
        files += write_panorama_views(out, path.stem, tone_map(read_exr(path)), views, seed)
    source = {"path": str(worlds), "panoramas": [p.name for p in paths], "licence": _licence(worlds)}
    return write_manifest(out, files, source, views, seed)


def _licence(worlds: Path) -> str:
    licence = Path(worlds) / "license.txt"
    return " ".join(licence.read_text().split()) if licence.is_file() else "unknown"
