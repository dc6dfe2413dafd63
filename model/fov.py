"""Find and check the fisheye field-of-view circle.

Coordinates: x right, y down, continuous, with pixel (col i, row j) covering [i, i+1) × [j, j+1),
so its centre is (i + 0.5, j + 0.5) and a circle inscribed in a W×H frame is (W/2, H/2, min/2).

Detection, for an RGB frame whose unobserved border is dark (the usual fisheye picture):
1. Work on the luminance, area-downscaled to at most ``_WORK_SIDE`` px per side.
2. Dark = luminance at or below ``black level + margin`` (black level: 1st percentile; margin: 10 %
   of the bright range, kept within 10..40 grey levels) — robust to JPEG noise and video black 16.
3. The observed region is everything *not* in a dark component touching the frame edge (dark
   scene content inside the circle stays observed; bright overlays in the corners fall away as
   small separate pieces), keeping its largest component.
4. Its outer contour, without the points lying on the frame edge (a clipped circle's chords), is
   fitted robustly (RANSAC on point triples, least squares on the consensus), so dark scene
   content touching the rim does not drag the circle; the result must look like a disc (inliers
   spread over ≥ 120° of arc, little observed area outside it, frame not entirely inside it).
5. The fit is refined on the full-resolution luminance along radial rays (sub-pixel mid-level
   crossing of the rim), which removes the downscaling error.
6. The circle returned is the disc whose pixels show the scene unmixed with the border: the rim's
   mid-level crossing less half a pixel of the served frame (``PIXEL_INSET``: a pixel whose centre is
   inside then lies wholly inside the rim, so a sensor's partly covered rim pixels are completed, not
   copied), and less
   the rim's width where it is soft. ``rim_width`` measures how far inside the crossing the frame
   reaches 90 % of the scene's level (median over rays; a software mask's crisp edge ~0.5 px, an
   antialiased one ~0.75). Wider than 1.5 px is a lens' vignetted rim: its darkened pixels are
   completed too, and the fill continues the scene from beyond them instead of carrying a dark ring
   outwards (``scripts/camera_rim_check.py`` measures both). A caller's circle is used as given.
   On any detected rim, the border-dark pixels a fit still takes in (within 1 px) are completed
   (``border_pixels_inside``, applied by post-processing).

No dark border (or nothing circle-like to fit) → the inscribed circle of the frame, which is what a
frame already cropped to its FoV means. A caller who knows better passes the circle explicitly.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from model.errors import FovError
from model.frame import FovCircle, FovSource

_WORK_SIDE = 640  # coarse detection resolution; the radial refinement restores full precision
_MIN_DARK_FRACTION = 0.01  # less dark border than this: treat the frame as already cropped to its FoV
_MAX_REGION_OUTSIDE = 0.03  # share of the observed region allowed outside the fitted circle
_MIN_DISC_COVERAGE = 0.3  # share of the circle (in frame) that must be observed (dark sky may fill the rest)
_MIN_ARC_DEGREES = 120.0  # the fit's inliers must spread over this much of the rim (a line is no circle)
_MIN_RIM_POINTS = 24
_MIN_INLIER_SHARE = 0.4  # of the rim points off the frame edge; the rest is dark content at the rim
_RANSAC_TRIALS = 256
_RANSAC_SCORING_POINTS = 400
_RAYS = 720
_RIM_REACH = 0.05  # the rim-width profile starts this share of r inside the rim (lens rims are narrower)
_RIM_LEVEL = 0.9  # of the scene's level: where the rim's darkening has ended
_SOFT_RIM_PX = 1.5  # a crisp mask measures ~0.5 px, an antialiased one ~0.75: wider is a lens' soft rim
PIXEL_INSET = 0.5  # px: a pixel whose centre is inside the returned circle lies wholly inside the rim
_MAX_INSET = 0.04  # of r: the detected circle never gives up more of the disc than this
RIM_BAND_PX = 1.0  # inside a detected circle, border-dark pixels this close to it are completed (a fit's error)
_RIM_MARGIN = 8  # grey levels above the border's level that still count as border
_BORDER_RING = 0.06  # of r: the ring beyond a detected circle read for the border's level (a soft rim is ≤ 0.04)
_BORDER_SAMPLES = 4096
MIN_OBSERVED_PIXELS = 128  # below this nothing is left to complete from; the smallest frame the decoder
# accepts (16×16, model.imageio.MIN_SIDE) has ~200 px in its inscribed circle, so it passes


def inscribed_circle(width: int, height: int) -> FovCircle:
    """The largest circle centred in the frame: the FoV of a frame already cropped to it."""
    return FovCircle(cx=width / 2.0, cy=height / 2.0, r=min(width, height) / 2.0)


def scaled_circle(circle: FovCircle, factor: float) -> FovCircle:
    return FovCircle(cx=circle.cx * factor, cy=circle.cy * factor, r=circle.r * factor)


def luminance(rgb: np.ndarray) -> np.ndarray:
    """RGB uint8 [H, W, 3] → float32 [H, W] luma (BT.601 weights)."""
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)


def _dark_threshold(luma: np.ndarray) -> float:
    black, bright = np.percentile(luma[::2, ::2], [1.0, 99.0])  # a quarter of the pixels suffices
    margin = float(np.clip(0.1 * (bright - black), 10.0, 40.0))
    return float(black) + margin


def _observed_region(dark: np.ndarray) -> np.ndarray | None:
    """uint8 mask of the largest region not connected to the frame edge through dark pixels."""
    _, dark_labels = cv2.connectedComponents(dark.astype(np.uint8), connectivity=8)
    edge_labels = np.unique(np.concatenate([dark_labels[0], dark_labels[-1], dark_labels[:, 0], dark_labels[:, -1]]))
    edge_labels = edge_labels[edge_labels > 0]
    if edge_labels.size == 0:
        return None
    border_dark = np.isin(dark_labels, edge_labels)
    if border_dark.mean() < _MIN_DARK_FRACTION:
        return None
    observed = (~border_dark).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(observed, connectivity=4)
    if n <= 1:
        return None
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return (labels == largest).astype(np.uint8)


def _kasa_fit(points: np.ndarray) -> tuple[float, float, float] | None:
    """Algebraic circle fit: x² + y² = 2·cx·x + 2·cy·y + c is linear in (cx, cy, c)."""
    x, y = points[:, 0], points[:, 1]
    design = np.stack([2 * x, 2 * y, np.ones_like(x)], axis=1)
    solution, *_ = np.linalg.lstsq(design, x * x + y * y, rcond=None)
    cx, cy = float(solution[0]), float(solution[1])
    r_squared = float(solution[2]) + cx * cx + cy * cy
    return (cx, cy, math.sqrt(r_squared)) if r_squared > 0 else None


def _fit_circle(points: np.ndarray, tolerance: float) -> tuple[float, float, float, np.ndarray] | None:
    """Robust circle through [N, 2] rim points: RANSAC on point triples, then least squares on inliers.

    Dark scene content touching the rim (night sky, a dark car) adds long non-circular stretches to
    the contour; a consensus fit ignores them where a plain least-squares fit would be dragged off.
    Returns (cx, cy, r, inlier mask).
    """
    count = len(points)
    if count < _MIN_RIM_POINTS:
        return None
    rng = np.random.default_rng(0)  # fixed: the same frame always gives the same circle
    a, b, c = (points[rng.integers(0, count, _RANSAC_TRIALS)] for _ in range(3))
    # Circumcentre of each triple, vectorised.
    d = 2 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    valid = np.abs(d) > 1e-9
    a, b, c, d = a[valid], b[valid], c[valid], d[valid]
    if d.size == 0:
        return None
    na, nb, nc = (p[:, 0] ** 2 + p[:, 1] ** 2 for p in (a, b, c))
    ux = (na * (b[:, 1] - c[:, 1]) + nb * (c[:, 1] - a[:, 1]) + nc * (a[:, 1] - b[:, 1])) / d
    uy = (na * (c[:, 0] - b[:, 0]) + nb * (a[:, 0] - c[:, 0]) + nc * (b[:, 0] - a[:, 0])) / d
    ur = np.hypot(a[:, 0] - ux, a[:, 1] - uy)
    scoring = points[:: max(1, count // _RANSAC_SCORING_POINTS)]  # an even subset ranks hypotheses as well
    residual = np.abs(np.hypot(scoring[None, :, 0] - ux[:, None], scoring[None, :, 1] - uy[:, None]) - ur[:, None])
    best = int(np.argmax(np.count_nonzero(residual <= tolerance, axis=1)))
    cx, cy, r = float(ux[best]), float(uy[best]), float(ur[best])
    inliers = np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r) <= tolerance
    for _ in range(4):  # least-squares polish on the consensus set
        if inliers.sum() < _MIN_RIM_POINTS:
            return None
        fit = _kasa_fit(points[inliers])
        if fit is None:
            return None
        cx, cy, r = fit
        updated = np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r) <= tolerance
        if np.array_equal(updated, inliers):
            break
        inliers = updated
    return cx, cy, r, inliers


def _coarse_circle(luma: np.ndarray) -> FovCircle | None:
    height, width = luma.shape
    scale = min(1.0, _WORK_SIDE / max(width, height))
    work = luma
    if scale < 1.0:
        size = (max(1, round(width * scale)), max(1, round(height * scale)))
        work = cv2.resize(luma, size, interpolation=cv2.INTER_AREA)
    scale_x, scale_y = work.shape[1] / width, work.shape[0] / height
    region = _observed_region(work <= _dark_threshold(work))
    if region is None:
        return None
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    rim = max(contours, key=len).reshape(-1, 2).astype(np.float64)
    work_h, work_w = region.shape
    on_frame = (rim[:, 0] <= 0) | (rim[:, 1] <= 0) | (rim[:, 0] >= work_w - 1) | (rim[:, 1] >= work_h - 1)
    rim = rim[~on_frame] + 0.5  # pixel centres
    fit = _fit_circle(rim, tolerance=1.5)
    if fit is None:
        return None
    cx, cy, r, inliers = fit
    r += 0.5  # the rim pixels' centres lie half a pixel inside the edge
    if inliers.mean() < _MIN_INLIER_SHARE or not _looks_like_disc(region, rim[inliers], cx, cy, r):
        return None
    return FovCircle(cx=cx / scale_x, cy=cy / scale_y, r=r / math.sqrt(scale_x * scale_y))


def _looks_like_disc(region: np.ndarray, rim: np.ndarray, cx: float, cy: float, r: float) -> bool:
    """Is the observed region a fisheye disc with this circle as its rim (not a dark band or blob)?"""
    height, width = region.shape
    farthest_corner = max(math.hypot(x - cx, y - cy) for x in (0, width) for y in (0, height))
    if r >= farthest_corner:
        return False  # the circle covers the whole frame, so the "dark border" was scene content
    angles = np.degrees(np.arctan2(rim[:, 1] - cy, rim[:, 0] - cx))
    occupied = np.unique(np.floor((angles + 180.0) / 10.0).astype(int)).size
    if occupied * 10.0 < _MIN_ARC_DEGREES:
        return False
    disc = inside_circle_mask(FovCircle(cx=cx, cy=cy, r=r), width, height)
    observed = region.astype(bool)
    outside = np.count_nonzero(observed & ~disc)
    covered = np.count_nonzero(observed & disc)
    return outside <= _MAX_REGION_OUTSIDE * np.count_nonzero(observed) and (
        covered >= _MIN_DISC_COVERAGE * np.count_nonzero(disc)
    )


def _ray_profiles(luma: np.ndarray, circle: FovCircle, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Luminance [rays, offsets] sampled along ``_RAYS`` radial rays at radii r + ``offsets``, and the rays' angles;
    only rays whose whole profile lies in the frame (a clipped rim is no edge of the disc). None: too few."""
    height, width = luma.shape
    angles = np.linspace(0.0, 2 * np.pi, _RAYS, endpoint=False)
    radii = circle.r + offsets
    xs = circle.cx + np.cos(angles)[:, None] * radii[None, :]
    ys = circle.cy + np.sin(angles)[:, None] * radii[None, :]
    inside = (xs.min(1) >= 0.5) & (xs.max(1) <= width - 0.5) & (ys.min(1) >= 0.5) & (ys.max(1) <= height - 0.5)
    if inside.sum() < _MIN_RIM_POINTS:
        return None
    # remap samples at pixel-index coordinates: continuous coordinate minus the half-pixel offset.
    map_x, map_y = (xs[inside] - 0.5).astype(np.float32), (ys[inside] - 0.5).astype(np.float32)
    return cv2.remap(luma, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), angles[inside]


def _refine_on_rays(luma: np.ndarray, coarse: FovCircle, band: float) -> FovCircle:
    """Sub-pixel rim points along radial rays at full resolution, refitted; coarse if that fails."""
    step = 0.25
    offsets = np.arange(-band, band + step, step)
    rays = _ray_profiles(luma, coarse, offsets)
    if rays is None:
        return coarse
    profile, angles = rays
    quarter = max(2, len(offsets) // 4)
    level_in = np.median(profile[:, :quarter], axis=1)
    level_out = np.median(profile[:, -quarter:], axis=1)
    contrast = level_in - level_out
    usable = contrast > 8.0
    if usable.sum() < _MIN_RIM_POINTS:
        return coarse
    profile, level_in, level_out = profile[usable], level_in[usable], level_out[usable]
    angles = angles[usable]
    mid = ((level_in + level_out) / 2)[:, None]
    above = profile >= mid
    # The rim is the outermost sample still above mid level, interpolated to the next sample.
    last_above = above.shape[1] - 1 - np.argmax(above[:, ::-1], axis=1)
    last_above = np.minimum(last_above, above.shape[1] - 2)
    rows = np.arange(len(profile))
    v0, v1 = profile[rows, last_above], profile[rows, last_above + 1]
    frac = np.clip((v0 - mid[:, 0]) / np.maximum(v0 - v1, 1e-6), 0.0, 1.0)
    edge_r = coarse.r + offsets[last_above] + frac * step
    points = np.stack([coarse.cx + np.cos(angles) * edge_r, coarse.cy + np.sin(angles) * edge_r], axis=1)
    fit = _fit_circle(points, tolerance=1.0)
    if fit is None:
        return coarse
    cx, cy, r, inliers = fit
    moved = max(math.hypot(cx - coarse.cx, cy - coarse.cy), abs(r - coarse.r))
    if inliers.mean() < _MIN_INLIER_SHARE or moved > band:
        return coarse
    return FovCircle(cx=cx, cy=cy, r=r)


def rim_width(luma: np.ndarray, rim: FovCircle) -> float | None:
    """How far inside the rim's mid-level crossing the frame reaches the scene's level (px; None: unmeasurable).

    Per radial ray, the profile from ``_RIM_REACH`` × r inside the rim out to the black beyond it is normalised
    to the scene level (the median of its inner part) and the black; the width is the distance from the rim
    inwards to the first sample at ``_RIM_LEVEL`` of the scene level. A software mask's crisp edge measures about
    0.4 px (the bilinear profile's ramp), a lens' vignetted or blurred rim several px; the median over the rays
    ignores scene content.
    """
    step = 0.25
    reach = max(4.0, _RIM_REACH * rim.r)
    offsets = np.arange(-reach, 2.0 + step, step)
    rays = _ray_profiles(luma, rim, offsets)
    if rays is None:
        return None
    profile = rays[0]
    scene = np.median(profile[:, offsets <= -0.6 * reach], axis=1)
    black = np.median(profile[:, offsets >= 1.0], axis=1)
    usable = scene - black > 8.0
    if usable.sum() < _MIN_RIM_POINTS:
        return None
    level = (profile[usable] - black[usable, None]) / (scene - black)[usable, None]
    within = offsets <= 0.0
    # scanning inwards from the rim, the first sample at the scene's level
    reached = (level[:, within] >= _RIM_LEVEL)[:, ::-1]
    first = np.where(reached.any(axis=1), np.argmax(reached, axis=1), reached.shape[1] - 1)
    return float(np.median(first) * step)


def detect_fov(rgb: np.ndarray, pixel_scale: float = 1.0) -> tuple[FovCircle, FovSource]:
    """The fisheye FoV circle of an RGB uint8 [H, W, 3] frame and how it was found: ``"detected"``
    from a dark border, or ``"fallback"``, the inscribed circle, when none was found (a plain photo, an
    all-black or all-white frame; see the module docstring).

    ``rgb`` may be a reduced copy of the served frame (a JPEG decoded at 1/2, 1/4 or 1/8, when its full pixels
    were not decoded): ``pixel_scale`` is the served frame's pixels per pixel of ``rgb``, the circle is returned
    in the served frame's pixels, and the half pixel given up is the served frame's. A soft rim is measured at
    the copy's resolution then, where a 4 px one at 1/4 reads as crisp: detect on the full pixels when there are.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise FovError(f"FoV detection needs an RGB image [H, W, 3], got shape {rgb.shape}")
    if not pixel_scale >= 1.0:
        raise FovError(f"pixel_scale must be at least 1 (served pixels per detection pixel), got {pixel_scale}")
    height, width = rgb.shape[:2]
    luma = luminance(rgb)
    coarse = _coarse_circle(luma)
    if coarse is None:
        return scaled_circle(inscribed_circle(width, height), pixel_scale), "fallback"
    downscale = max(width, height) / min(max(width, height), _WORK_SIDE)
    rim = _refine_on_rays(luma, coarse, band=max(4.0, 3.0 * downscale))
    soft = rim_width(luma, rim)
    inset = soft if soft is not None and soft > _SOFT_RIM_PX else 0.0  # a lens' darkened rim: give it up (step 6)
    rim = scaled_circle(rim, pixel_scale)
    inset = inset * pixel_scale + PIXEL_INSET
    return FovCircle(cx=rim.cx, cy=rim.cy, r=rim.r - min(inset, _MAX_INSET * rim.r)), "detected"


def detect_fov_circle(rgb: np.ndarray) -> FovCircle:
    """Find the fisheye FoV circle of an RGB uint8 [H, W, 3] frame (see :func:`detect_fov`)."""
    return detect_fov(rgb)[0]


def _row_chords(circle: FovCircle, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the first and last column whose pixel centre is inside the circle (last < first: none)."""
    rows = np.arange(height, dtype=np.float64) + 0.5
    half_chord_sq = circle.r * circle.r - (rows - circle.cy) ** 2
    half_chord = np.sqrt(np.clip(half_chord_sq, 0.0, None))
    # Columns i with |i + 0.5 - cx| < half_chord (strictly: a centre on the circle is outside).
    first = np.clip(np.floor(circle.cx - half_chord - 0.5) + 1, 0, width).astype(np.int64)
    last = np.clip(np.ceil(circle.cx + half_chord - 0.5) - 1, -1, width - 1).astype(np.int64)
    last = np.where(half_chord_sq > 0, last, -1)
    return first, last


def inside_circle_mask(circle: FovCircle, width: int, height: int) -> np.ndarray:
    """bool [H, W]: True where the pixel centre lies strictly inside the circle.

    The one rule shared by pre- and post-processing, so the model-size and input-size blind masks
    agree wherever the two grids coincide.
    """
    first, last = _row_chords(circle, width, height)
    mask = np.zeros((height, width), dtype=bool)
    for row in np.flatnonzero(last >= first):  # one slice per row: 5-10× faster than a broadcast compare
        mask[row, first[row] : last[row] + 1] = True
    return mask


def _annulus(circle: FovCircle, inner: float, outer: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the pixels whose centre is inside radius ``outer`` and not inside ``inner`` (same centre)."""
    first_out, last_out = _row_chords(FovCircle(circle.cx, circle.cy, outer), width, height)
    first_in, last_in = _row_chords(FovCircle(circle.cx, circle.cy, max(inner, 0.0)), width, height)
    empty_in = last_in < first_in
    first_in, last_in = np.where(empty_in, last_out + 1, first_in), np.where(empty_in, last_out, last_in)
    rows, cols = [], []
    for start, stop in (
        (first_out, np.minimum(first_in, last_out + 1)),
        (np.maximum(last_in + 1, first_out), last_out + 1),
    ):
        count = np.maximum(stop - start, 0)
        row_index = np.repeat(np.arange(height), count)
        offsets = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        rows.append(row_index)
        cols.append(np.repeat(start, count) + offsets)
    return np.concatenate(rows), np.concatenate(cols)


def border_pixels_inside(
    rgb: np.ndarray, circle: FovCircle, band: float = RIM_BAND_PX
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the pixels inside a detected circle, within ``band`` px of it, that are as dark as the border
    beyond the rim (at most its level + ``_RIM_MARGIN`` in every channel).

    A fit good to hundredths of a pixel still puts some border pixels' centres inside the circle, and a lens' rim
    darkens to the border's black over a pixel or two: copied as observed they are black pixels in the completed
    image, and the fill carries them outwards. These are completed instead; a clean rim has none, so nothing else
    changes. The border's level is a low percentile of the ring beyond the circle: a detected circle lies inside
    the rim by half a pixel and a soft rim's width (``detect_fov``), so that ring begins with some of the scene.
    """
    height, width = rgb.shape[:2]
    out_rows, out_cols = _annulus(
        circle, circle.r + 1.0, circle.r + 1.0 + max(3.0, _BORDER_RING * circle.r), width, height
    )
    if out_rows.size < _MIN_RIM_POINTS:  # the rim is (almost) all beyond the frame: no border to compare with
        return np.empty(0, np.int64), np.empty(0, np.int64)
    step = max(1, out_rows.size // _BORDER_SAMPLES)
    level = np.percentile(rgb[out_rows[::step], out_cols[::step]].max(axis=1), 25) + _RIM_MARGIN
    rows, cols = _annulus(circle, circle.r - band, circle.r, width, height)
    dark = rgb[rows, cols].max(axis=1) <= level
    return rows[dark], cols[dark]


def observed_pixel_count(circle: FovCircle, width: int, height: int) -> int:
    """Number of pixel centres of the W×H frame inside the circle."""
    first, last = _row_chords(circle, width, height)
    return int(np.maximum(last - first + 1, 0).sum())


def validate_fov_circle(
    circle: FovCircle,
    width: int,
    height: int,
    *,
    min_observed_pixels: int = MIN_OBSERVED_PIXELS,
    max_radius_factor: float = 1.0,
) -> FovCircle:
    """Check a (caller-supplied or detected) circle against a W×H frame; ``FovError`` if unusable.

    The radius may be at most ``max_radius_factor`` × the frame's longer side (a full-frame fisheye
    has r ≈ half the diagonal, ≈ 0.6 × the longer side); beyond that the canvas is mostly padding.
    """
    values = {"cx": circle.cx, "cy": circle.cy, "r": circle.r}
    for name, value in values.items():
        if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
            raise FovError(f"FoV circle {name}={value!r} is not a finite number")
    if circle.r <= 0:
        raise FovError(f"FoV circle radius must be positive, got r={circle.r:g}")
    limit = max_radius_factor * max(width, height)
    if circle.r > limit:
        raise FovError(
            f"FoV circle radius {circle.r:g} px is too large for a {width}×{height} image (at most {limit:g} px)"
        )
    # Distance from the centre to the nearest point of the frame rectangle.
    dx = max(0.0, -circle.cx, circle.cx - width)
    dy = max(0.0, -circle.cy, circle.cy - height)
    if math.hypot(dx, dy) >= circle.r:
        raise FovError(
            f"FoV circle (cx={circle.cx:g}, cy={circle.cy:g}, r={circle.r:g}) does not overlap the "
            f"{width}×{height} image; coordinates are in input pixels, origin top-left"
        )
    observed = observed_pixel_count(circle, width, height)
    if observed < min_observed_pixels:
        raise FovError(
            f"FoV circle (cx={circle.cx:g}, cy={circle.cy:g}, r={circle.r:g}) covers only {observed} "
            f"pixels of the {width}×{height} image; at least {min_observed_pixels} are needed"
        )
    return circle
