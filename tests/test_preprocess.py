"""The model canvas: crop/pad around the FoV circle, resize, blind mask at model size, zeroed blind area."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from PIL import Image

from model.errors import FovError
from model.fov import PIXEL_INSET, inside_circle_mask
from model.frame import FovCircle
from model.preprocess import canvas_box, prepare_array, prepare_frame, prepare_square_sample
from tests.fisheye_frames import fisheye_frame, random_rgb


def reference_canvas(rgb: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """The crop box cut out of the image with zero padding, materialised naively."""
    left, top, right, bottom = box
    height, width = rgb.shape[:2]
    canvas = np.zeros((bottom - top, right - left, 3), dtype=np.uint8)
    for y in range(max(top, 0), min(bottom, height)):
        canvas[y - top, max(left, 0) - left : min(right, width) - left] = rgb[y, max(left, 0) : min(right, width)]
    return canvas


def test_release_geometry_is_the_identity():
    rgb = fisheye_frame(64, 64, 32, 32, 32)
    frame = prepare_array(rgb, 64, FovCircle(32.0, 32.0, 32.0))
    assert frame.geometry.crop_box == (0, 0, 64, 64)
    assert frame.model_input.shape == (3, 64, 64) and frame.model_input.dtype == np.float32
    blind = frame.blind_mask
    assert blind.dtype == np.uint8 and set(np.unique(blind)) == {0, 1}
    assert np.array_equal(blind, (~inside_circle_mask(FovCircle(32, 32, 32), 64, 64)).astype(np.uint8))
    expected = rgb.transpose(2, 0, 1).astype(np.float32) / 255.0 * (1 - blind)
    assert np.allclose(frame.model_input, expected, atol=1e-6)
    assert frame.input_rgb is not rgb or np.array_equal(frame.input_rgb, rgb)


@pytest.mark.parametrize(
    ("width", "height", "circle"),
    [
        (161, 121, FovCircle(80.5, 60.5, 32.0)),  # centred, canvas inside the image
        (161, 121, FovCircle(20.0, 100.0, 32.0)),  # off-centre: canvas leaves the image bottom-left
        (97, 53, FovCircle(48.5, 26.5, 32.0)),  # clipped above and below (canvas taller than the image)
    ],
)
def test_canvas_at_model_size_is_the_padded_crop(width, height, circle):
    # Canvas side 2r = 64 = model size: no resampling, so the crop/pad geometry is checked exactly.
    rgb = random_rgb(width, height, seed=1)
    frame = prepare_array(rgb, 64, circle)
    box = frame.geometry.crop_box
    assert box[2] - box[0] == box[3] - box[1] == 64
    canvas = reference_canvas(rgb, box).transpose(2, 0, 1).astype(np.float32) / 255.0
    observed = frame.blind_mask == 0
    assert np.allclose(frame.model_input[:, observed], canvas[:, observed], atol=1e-6)
    assert np.all(frame.model_input[:, ~observed] == 0)


def test_canvas_padding_beyond_the_image_is_blind():
    rgb = random_rgb(97, 53, seed=2)
    frame = prepare_array(rgb, 64, FovCircle(48.5, 26.5, 32.0))
    left, top, _, _ = frame.geometry.crop_box
    rows_outside = [v for v in range(64) if not 0 <= top + v < 53]
    assert rows_outside, "the circle is meant to be clipped by the frame"
    assert np.all(frame.blind_mask[rows_outside] == 1)
    # Inside the image and the circle, pixels are observed.
    inside = inside_circle_mask(FovCircle(48.5 - left, 26.5 - top, 32.0), 64, 64)
    in_image = np.zeros((64, 64), dtype=bool)
    in_image[-top : -top + 53, max(-left, 0) : 97 - left] = True
    assert np.array_equal(frame.blind_mask == 0, inside & in_image)


@pytest.mark.parametrize("circle", [FovCircle(150.0, 150.0, 150.0), FovCircle(100.0, 160.0, 150.0)])
def test_large_canvas_block_reduction_is_close_to_a_direct_area_resize(circle):
    # side 300 at model size 32 → 4×4 block averages, then an area resize 75 → 32: two box filters
    # in a row differ from one only where a block straddles a sharp edge (the rim).
    rgb = fisheye_frame(300, 300, circle.cx, circle.cy, circle.r, noise=8.0)
    box, step = canvas_box(circle, 32)
    assert step > 1
    frame = prepare_array(rgb, 32, circle)
    direct = cv2.resize(reference_canvas(rgb, box).astype(np.float32), (32, 32), interpolation=cv2.INTER_AREA)
    direct = direct.transpose(2, 0, 1) / 255.0 * (1 - frame.blind_mask)
    difference = np.abs(frame.model_input - direct)
    assert difference.mean() <= 1.0 / 255.0 and difference.max() <= 16.0 / 255.0  # two uint8 roundings


def test_circle_becomes_the_inscribed_circle_of_the_canvas():
    rgb = fisheye_frame(1280, 960, 643.3, 471.8, 455.2)
    frame = prepare_array(rgb, 64)
    circle = frame.geometry.fov_circle
    left, top, right, bottom = frame.geometry.crop_box
    side = right - left
    assert side == bottom - top and abs(side - 2 * circle.r) <= 8  # grown to a multiple of the block step
    scale = 64 / side
    assert abs((circle.cx - left) * scale - 32) <= 0.25 and abs((circle.cy - top) * scale - 32) <= 0.25
    assert abs(frame.blind_mask.mean() - (1 - np.pi / 4)) < 0.02


@pytest.mark.parametrize("size", [64, 96])
def test_upscaling_a_small_fov_and_detecting_it(size):
    rgb = fisheye_frame(90, 70, 45, 35, 30)
    frame = prepare_array(rgb, size)  # detected circle, canvas 60 px → enlarged
    assert frame.model_input.shape == (3, size, size)
    assert frame.model_input.min() >= 0.0 and frame.model_input.max() <= 1.0
    assert np.all(frame.model_input[:, frame.blind_mask == 1] == 0)
    assert abs(frame.geometry.fov_circle.r + PIXEL_INSET - 30) < 0.5  # detection gives up half a pixel (model.fov)


@pytest.mark.parametrize("mode", ["L", "RGBA", "P", "I;16"])
def test_prepare_frame_accepts_pil_modes(mode):
    rgb = fisheye_frame(80, 64, 40, 32, 30)
    if mode == "I;16":
        image = Image.fromarray(rgb[..., 0].astype(np.uint16) * 257)
    else:
        image = Image.fromarray(rgb).convert(mode)
    frame = prepare_frame(image, 64)
    assert frame.input_rgb.shape == (64, 80, 3) and frame.input_rgb.dtype == np.uint8
    assert frame.model_input.shape == (3, 64, 64)
    assert abs(frame.geometry.fov_circle.r + PIXEL_INSET - 30) < 1.0


def test_model_size_must_be_a_multiple_of_32():
    with pytest.raises(ValueError, match="multiple of 32"):
        prepare_array(random_rgb(64, 64), 50)


def test_invalid_circle_is_refused_before_any_work():
    with pytest.raises(FovError, match="does not overlap"):
        prepare_array(random_rgb(64, 64), 64, FovCircle(500.0, 500.0, 10.0))


def test_square_sample_uses_a_given_mask_verbatim():
    rgb = random_rgb(64, 64, seed=3)
    mask = np.zeros((64, 64), dtype=np.uint8)
    mask[:, 40:] = 1  # not a circle: the dataset's own mask wins
    frame = prepare_square_sample(rgb, 64, mask)
    assert np.array_equal(frame.blind_mask, mask)
    assert np.all(frame.model_input[:, :, 40:] == 0)
    assert np.allclose(frame.model_input[:, :, :40], rgb[:, :40].transpose(2, 0, 1) / 255.0, atol=1e-6)
    resized = prepare_square_sample(random_rgb(128, 128), 64, np.kron(mask, np.ones((2, 2), np.uint8)))
    assert np.array_equal(resized.blind_mask, mask)


def test_square_sample_without_mask_gets_the_inscribed_circle():
    frame = prepare_square_sample(random_rgb(64, 64), 64)
    assert np.array_equal(frame.blind_mask, (~inside_circle_mask(FovCircle(32, 32, 32), 64, 64)).astype(np.uint8))
    with pytest.raises(ValueError, match="square"):
        prepare_square_sample(random_rgb(64, 48), 64)


def test_the_geometry_records_how_the_fov_circle_was_obtained():
    fisheye = fisheye_frame(320, 240, 160, 120, 100)
    assert prepare_array(fisheye, 128).geometry.fov_source == "detected"
    assert prepare_array(fisheye, 128, FovCircle(160, 120, 100)).geometry.fov_source == "given"
    assert prepare_array(np.full((240, 320, 3), 255, np.uint8), 128).geometry.fov_source == "fallback"
