"""FoV circle detection on synthetic fisheye frames, the shared inside-circle rule, and validation."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from model.errors import FovError
from model.fov import (
    PIXEL_INSET,
    detect_fov,
    detect_fov_circle,
    inscribed_circle,
    inside_circle_mask,
    observed_pixel_count,
    validate_fov_circle,
)
from model.frame import FovCircle
from tests.fisheye_frames import encoded, fisheye_frame, lens_rim_frame, random_rgb

TOLERANCE_PX = 0.5


def centre_grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    return xx, yy


def assert_close(found: FovCircle, cx: float, cy: float, r: float, tol: float = TOLERANCE_PX) -> None:
    """Centre within ``tol``, radius within ``tol`` of the rim less the half pixel detection gives up (model.fov)."""
    error = (found.cx - cx, found.cy - cy, found.r + PIXEL_INSET - r)
    assert max(abs(e) for e in error) <= tol, f"found {found}, expected ({cx}, {cy}, {r}); error {error}"


@pytest.mark.parametrize(
    ("width", "height", "cx", "cy", "r"),
    [
        (320, 240, 160, 120, 115),  # centred, dark band left and right
        (320, 240, 150, 131, 90),  # off-centre
        (320, 240, 160, 120, 170),  # clipped top and bottom (full-frame style), dark corners only
        (320, 240, 40, 120, 100),  # clipped by the left edge
        (333, 211, 170.5, 104.2, 99.7),  # odd sizes, fractional circle
        (256, 256, 128, 128, 128),  # the release geometry: inscribed in a square
        (1280, 960, 650, 470, 465),  # large: detection runs downscaled, then refines at full size
    ],
)
def test_detects_circle_geometry(width, height, cx, cy, r):
    assert_close(detect_fov_circle(fisheye_frame(width, height, cx, cy, r)), cx, cy, r)


def test_dark_scene_content_touching_the_rim_does_not_move_the_circle():
    frame = fisheye_frame(320, 240, 160, 120, 110)
    xx, yy = centre_grid(320, 240)
    frame[(yy > 190) & (np.abs(xx - 160) < 50)] = 3  # a dark car bonnet at the bottom of the FoV
    assert_close(detect_fov_circle(frame), 160, 120, 110)


def test_night_sky_filling_half_the_fov_still_gives_the_circle():
    frame = fisheye_frame(320, 240, 160, 120, 110)
    _, yy = centre_grid(320, 240)
    frame[yy < 120] = np.minimum(frame[yy < 120], 6)
    assert_close(detect_fov_circle(frame), 160, 120, 110)


def test_bright_timestamp_in_the_dark_corner_is_ignored():
    frame = fisheye_frame(320, 240, 160, 120, 110)
    frame[4:14, 4:60] = 255
    assert_close(detect_fov_circle(frame), 160, 120, 110)


def test_jpeg_artefacts_video_black_and_vignetting():
    jpeg = Image.open(io.BytesIO(encoded(Image.fromarray(fisheye_frame(320, 240, 158, 121, 112)), "JPEG", quality=80)))
    assert_close(detect_fov_circle(np.asarray(jpeg.convert("RGB"))), 158, 121, 112)
    video_black = fisheye_frame(320, 240, 160, 120, 110, border_level=16, noise=4)
    assert_close(detect_fov_circle(video_black), 160, 120, 110)
    xx, yy = centre_grid(320, 240)
    falloff = np.clip(1 - 0.7 * (np.hypot(xx - 160, yy - 120) / 110) ** 4, 0, 1)
    vignetted = (fisheye_frame(320, 240, 160, 120, 110) * falloff[..., None]).astype(np.uint8)
    found = detect_fov_circle(vignetted)  # its rim falls to 30 % of the scene: a soft rim, given up (model.fov)
    assert abs(found.cx - 160) <= TOLERANCE_PX and abs(found.cy - 120) <= TOLERANCE_PX
    assert 110 - 0.04 * 110 - 0.5 <= found.r < 110 - 1.5


@pytest.mark.parametrize(
    "case",
    ["no_border", "circle_covers_frame", "dark_band", "dark_blob_at_edge", "letterbox", "pillarbox"],
)
def test_frames_without_a_fisheye_border_get_the_inscribed_circle(case):
    frame = fisheye_frame(320, 240, 160, 120, 1000)  # texture everywhere
    xx, yy = centre_grid(320, 240)
    if case == "no_border":
        frame = random_rgb(320, 240)
    elif case == "circle_covers_frame":
        frame = fisheye_frame(320, 240, 160, 120, 210)  # r > half the diagonal: no dark pixel at all
    elif case == "dark_band":
        frame[160:] = 4
    elif case == "dark_blob_at_edge":
        frame[np.hypot(xx - 160, yy - 240) < 70] = 3
    elif case == "letterbox":
        frame[:30] = 0
        frame[-30:] = 0
    elif case == "pillarbox":
        frame[:, :40] = 0
        frame[:, -40:] = 0
    assert detect_fov(frame) == (inscribed_circle(320, 240), "fallback")
    assert detect_fov_circle(frame) == FovCircle(160.0, 120.0, 120.0)


@pytest.mark.parametrize("level", [0, 255])
def test_an_all_black_or_all_white_frame_is_a_fallback(level):
    assert detect_fov(np.full((240, 320, 3), level, np.uint8))[1] == "fallback"


def test_a_found_circle_is_reported_as_detected():
    circle, source = detect_fov(fisheye_frame(320, 240, 150, 131, 90))
    assert source == "detected"
    assert_close(circle, 150, 131, 90)


def test_detection_is_deterministic():
    frame = fisheye_frame(320, 240, 150, 131, 90, seed=7)
    assert detect_fov_circle(frame) == detect_fov_circle(frame.copy())


def test_detection_refuses_non_rgb_arrays():
    with pytest.raises(FovError, match=r"RGB image \[H, W, 3\]"):
        detect_fov_circle(np.zeros((32, 32), dtype=np.uint8))


@pytest.mark.parametrize(
    "circle",
    [FovCircle(10.3, 7.2, 5.5), FovCircle(-3, 7.2, 5.5), FovCircle(10, 7.5, 40), FovCircle(10.5, 7.5, 4.0)],
)
def test_inside_circle_mask_matches_pixel_centre_distances(circle):
    xx, yy = centre_grid(20, 15)
    expected = (xx - circle.cx) ** 2 + (yy - circle.cy) ** 2 < circle.r**2
    mask = inside_circle_mask(circle, 20, 15)
    assert mask.dtype == bool and np.array_equal(mask, expected)
    assert observed_pixel_count(circle, 20, 15) == int(expected.sum())


# --- validation ------------------------------------------------------------------------------------


def test_the_smallest_decodable_frame_has_a_valid_inscribed_circle():
    assert validate_fov_circle(inscribed_circle(16, 16), 16, 16)


def test_valid_circles_pass_through():
    circle = FovCircle(160.0, 120.0, 115.0)
    assert validate_fov_circle(circle, 320, 240) is circle
    assert validate_fov_circle(FovCircle(160, 120, 200), 320, 240)  # clipped, full-frame style


@pytest.mark.parametrize(
    ("circle", "message"),
    [
        (FovCircle(160, 120, 0), r"radius must be positive, got r=0"),
        (FovCircle(160, 120, -5), r"radius must be positive"),
        (FovCircle(math.nan, 120, 100), r"cx=nan is not a finite number"),
        (FovCircle(160, math.inf, 100), r"cy=inf is not a finite number"),
        (FovCircle(160, 120, 1000), r"radius 1000 px is too large for a 320×240 image"),
        (FovCircle(900, 120, 100), r"does not overlap the 320×240 image"),
        (FovCircle(-150, -150, 100), r"does not overlap"),
        (FovCircle(160, 120, 6), r"covers only \d+ pixels .* at least 128"),
        (FovCircle(-99, 120, 100), r"covers only \d+ pixels"),  # overlaps by a sliver only
    ],
)
def test_unusable_circles_are_refused_with_a_reason(circle, message):
    with pytest.raises(FovError, match=message):
        validate_fov_circle(circle, 320, 240)


@pytest.mark.parametrize("soft", [4.0, 9.0])
def test_a_soft_lens_rim_is_given_up_and_no_more(soft):
    """The pixels a lens' soft rim darkens are not called observed (copied, they are a dark ring in the completed
    image, and the fill carries it outwards), and little more than they are given up."""
    frame, lens = lens_rim_frame(480, 360, 241.3, 178.6, 160.0, soft)
    found = detect_fov_circle(frame)
    assert abs(found.cx - 241.3) <= TOLERANCE_PX and abs(found.cy - 178.6) <= TOLERANCE_PX
    observed = inside_circle_mask(found, 480, 360)
    assert lens[observed].min() >= 0.85, f"r={found.r:.2f}: an observed pixel lets {lens[observed].min():.2f} through"
    given_up = np.count_nonzero((lens >= 0.999) & ~observed)
    assert given_up <= 2 * math.pi * 160 * 1.0, f"{given_up} px at the scene's level were given up"


def test_a_crisp_rim_is_not_inset():
    found = detect_fov_circle(lens_rim_frame(480, 360, 241.3, 178.6, 160.0, 0.5)[0])
    assert abs(found.r + PIXEL_INSET - 160.0) <= TOLERANCE_PX
