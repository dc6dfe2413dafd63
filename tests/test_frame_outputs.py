"""Per-frame work for serving: reduced-scale JPEG decoding, the FoV circle cache, the output encoders.

Real arrays through the real pre- and post-processing; the "model outputs" are random, since what
is pinned here is that the cheaper paths keep every observed pixel and label exactly.
"""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest
from PIL import Image

from model.encode import (
    UnsupportedFormatError,
    check_format,
    encode_grey_png,
    encode_image,
    encode_palette_png,
)
from model.errors import FovError, ImageError
from model.fov import inside_circle_mask
from model.fov_cache import FovCircleCache
from model.frame import FovCircle
from model.frame_decode import decode_frame, jpeg_reduction
from model.imageio import decode_image, decode_label_png
from model.labels import MODEL_NUM_CLASSES, colorize
from model.postprocess import finish_frame
from model.preprocess import prepare_decoded
from tests.fisheye_frames import encoded, fisheye_frame, lens_rim_frame, random_rgb

MAX_PIXELS = 4096 * 4096
MODEL_SIZE = 64


@pytest.fixture(scope="module")
def camera_jpeg() -> tuple[bytes, FovCircle]:
    circle = FovCircle(320.0, 240.0, 230.0)
    frame = fisheye_frame(640, 480, circle.cx, circle.cy, circle.r, seed=3)
    return encoded(Image.fromarray(frame), "JPEG", quality=92), circle


def outputs(size: int = MODEL_SIZE, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    image = rng.uniform(0, 1, (3, size, size)).astype(np.float32)
    logits = rng.normal(0, 2, (MODEL_NUM_CLASSES, size, size)).astype(np.float32)
    return image, logits


# --- reduced-scale decoding ------------------------------------------------------------------------
def test_reduction_keeps_the_short_side_at_one_and_a_half_model_sizes() -> None:
    assert jpeg_reduction(1280, 960, 256) == 2  # 960 / 2 = 480 ≥ 384, 960 / 4 = 240 < 384
    assert jpeg_reduction(1920, 1080, 256) == 2
    assert jpeg_reduction(1280, 960, 128) == 4
    assert jpeg_reduction(3840, 2160, 256) == 4
    assert jpeg_reduction(500, 500, 256) == 1


def test_large_jpeg_gets_a_reduced_copy_and_the_exact_full_decode(camera_jpeg) -> None:
    data, _ = camera_jpeg
    assert decode_frame(data, MAX_PIXELS, model_size=256).reduced is None  # 480 / 2 < 1.5 × 256
    frame = decode_frame(data, MAX_PIXELS, model_size=128)
    assert frame.reduction == 2 and frame.reduced.shape == (240, 320, 3)
    assert np.array_equal(frame.rgb, np.asarray(decode_image(data, MAX_PIXELS)))  # the full decode is untouched
    only_model = decode_frame(data, MAX_PIXELS, model_size=128, full_resolution=False)
    assert only_model.rgb is None and np.array_equal(only_model.reduced, frame.reduced)


def test_png_and_small_inputs_are_decoded_once_at_full_resolution(camera_jpeg) -> None:
    rgb = random_rgb(300, 200)
    frame = decode_frame(encoded(Image.fromarray(rgb)), MAX_PIXELS, model_size=64, full_resolution=False)
    assert frame.reduced is None and frame.reduction == 1 and np.array_equal(frame.rgb, rgb)


def test_reduced_decode_still_checks_limits_and_corruption(camera_jpeg) -> None:
    data, _ = camera_jpeg
    with pytest.raises(ImageError, match="the limit is"):
        decode_frame(data, 640 * 480 - 1, model_size=64)
    with pytest.raises(ImageError):
        decode_frame(data[: len(data) // 2], MAX_PIXELS, model_size=64, full_resolution=False)


def test_reduced_canvas_keeps_observed_pixels_exact_and_the_circle_close(camera_jpeg) -> None:
    data, circle = camera_jpeg
    full = decode_frame(data, MAX_PIXELS)
    reduced = decode_frame(data, MAX_PIXELS, model_size=128)
    assert reduced.reduction == 2
    from_full = prepare_decoded(full, 128)
    from_reduced = prepare_decoded(reduced, 128)
    detected_full, detected_reduced = from_full.geometry.fov_circle, from_reduced.geometry.fov_circle
    assert abs(detected_reduced.r - detected_full.r) < 2.0 and abs(detected_reduced.cx - detected_full.cx) < 2.0
    assert abs(detected_reduced.r - circle.r) < 3.0
    # the two canvases show the same scene: the model sees nearly the same input
    assert np.abs(from_reduced.model_input - from_full.model_input).mean() < 0.02
    completion = finish_frame(from_reduced, *outputs(128))
    inside = inside_circle_mask(detected_reduced, 640, 480)
    observed = completion.blind_mask == 0
    assert np.array_equal(completion.completed_image[observed], full.rgb[observed])
    # only border-dark pixels within a pixel of the circle are taken from it (model.fov.border_pixels_inside)
    clear = inside_circle_mask(FovCircle(detected_reduced.cx, detected_reduced.cy, detected_reduced.r - 1), 640, 480)
    assert (observed <= inside).all() and observed[clear].all()
    assert completion.label_map.shape == (480, 640)


@pytest.mark.parametrize(("model_size", "reduction"), [(128, 2), (64, 4)])
def test_a_circle_detected_on_a_reduced_copy_gives_up_half_a_served_pixel(camera_jpeg, model_size, reduction) -> None:
    """The half pixel inside the rim (model.fov, step 6) is the served frame's, not the reduced copy's, which would
    give up ``reduction`` / 2 px at full resolution."""
    data, _ = camera_jpeg
    reduced = decode_frame(data, MAX_PIXELS, model_size=model_size)
    assert reduced.reduction == reduction
    from_full = prepare_decoded(decode_frame(data, MAX_PIXELS), model_size).geometry.fov_circle
    from_reduced = prepare_decoded(reduced, model_size).geometry.fov_circle
    assert abs(from_reduced.r - from_full.r) < 0.15, (from_reduced, from_full)
    labels_only = decode_frame(data, MAX_PIXELS, model_size=model_size, full_resolution=False)
    assert labels_only.rgb is None  # only the copy to detect on
    from_copy = prepare_decoded(labels_only, model_size).geometry.fov_circle
    assert abs(from_copy.r - from_full.r) < 0.15, (from_copy, from_full)


@pytest.mark.parametrize(("model_size", "reduction"), [(128, 2), (64, 4)])
def test_a_soft_rim_found_on_a_reduced_copy_is_measured_and_given_up_at_full_resolution(model_size, reduction):
    """A 4 px soft rim is 1 px at 1/4, where it reads as crisp; measured on the full pixels it is given up as in a
    PNG (model.fov, step 6), so no darkened pixel is called observed."""
    frame, lens = lens_rim_frame(640, 480, 321.3, 238.6, 220.0, 4.0)
    reduced = decode_frame(encoded(Image.fromarray(frame), "JPEG", quality=95), MAX_PIXELS, model_size=model_size)
    assert reduced.reduction == reduction
    from_png = prepare_decoded(decode_frame(encoded(Image.fromarray(frame)), MAX_PIXELS), model_size)
    circle = prepare_decoded(reduced, model_size).geometry.fov_circle
    assert abs(circle.r - from_png.geometry.fov_circle.r) < 0.25, (circle, from_png.geometry.fov_circle)
    observed = inside_circle_mask(circle, 640, 480)
    assert lens[observed].min() >= 0.85, f"r={circle.r:.2f}: an observed pixel lets {lens[observed].min():.2f} through"


def test_labels_only_needs_no_full_resolution_pixels(camera_jpeg) -> None:
    data, _ = camera_jpeg
    frame = decode_frame(data, MAX_PIXELS, model_size=64, full_resolution=False)
    completion = finish_frame(prepare_decoded(frame, 64), *outputs())
    assert completion.completed_image is None and completion.label_map.shape == (480, 640)


# --- the FoV circle cache ------------------------------------------------------------------------
def test_cache_detects_once_per_camera_and_frame_size() -> None:
    cache = FovCircleCache()
    calls: list[int] = []

    def detect(value: float):
        def run() -> FovCircle:
            calls.append(1)
            return FovCircle(value, value, value)

        return run

    first, hit = cache.circle_for("cam-1", 640, 480, detect(10.0))
    assert not hit and len(calls) == 1
    again, hit = cache.circle_for("cam-1", 640, 480, detect(99.0))
    assert hit and again == first and len(calls) == 1
    resized, hit = cache.circle_for("cam-1", 1280, 960, detect(20.0))  # a new frame size: never the old circle
    assert not hit and resized == FovCircle(20.0, 20.0, 20.0)
    assert cache.get("cam-1", 1280, 960) == resized  # replaced, not added beside the stale one
    other, hit = cache.circle_for("cam-2", 1280, 960, detect(30.0))
    assert not hit and other.r == 30.0 and len(cache) == 2


def test_cache_reset_forgets_one_camera_and_reports_unknown_ones() -> None:
    cache = FovCircleCache()
    cache.put("a", 10, 10, FovCircle(5, 5, 5))
    cache.put("b", 10, 10, FovCircle(5, 5, 4))
    assert cache.reset("a") is True
    assert "a" not in cache and "b" in cache
    assert cache.reset("a") is False and cache.reset("never-seen") is False


def test_cache_is_bounded_and_a_failed_detection_stores_nothing() -> None:
    cache = FovCircleCache(max_cameras=2)
    for name in "abc":
        cache.put(name, 10, 10, FovCircle(5, 5, 5))
    assert "a" not in cache and len(cache) == 2

    def failing() -> FovCircle:
        raise FovError("no circle")

    with pytest.raises(FovError):
        cache.circle_for("d", 10, 10, failing)
    assert "d" not in cache


def test_predictor_reuses_a_cameras_circle_until_reset(compact_weights, monkeypatch) -> None:
    import model.fov as fov
    import model.preprocess as preprocess
    from model.predictor import Predictor

    predictor = Predictor.load(compact_weights, device="cpu")
    detections: list[tuple[int, int]] = []
    real_detect = fov.detect_fov

    def counting(rgb: np.ndarray, **options) -> tuple[FovCircle, str]:
        detections.append(rgb.shape[:2])
        return real_detect(rgb, **options)

    monkeypatch.setattr(fov, "detect_fov", counting)
    monkeypatch.setattr(preprocess, "detect_fov", counting)
    frame = fisheye_frame(320, 240, 160, 120, 110, seed=1)
    first = predictor.prepare(frame, camera="cam")
    second = predictor.prepare(fisheye_frame(320, 240, 160, 120, 110, seed=2), camera="cam")
    assert len(detections) == 1 and second.geometry.fov_circle == first.geometry.fov_circle
    assert first.geometry.fov_source == second.geometry.fov_source == "detected"  # a cached circle was detected
    predictor.prepare(fisheye_frame(400, 300, 200, 150, 140), camera="cam")  # another size: detected again
    assert len(detections) == 2
    assert predictor.fov_cache.reset("cam")
    predictor.prepare(frame, camera="cam")
    assert len(detections) == 3
    predictor.prepare(frame)  # no camera: always detected
    assert len(detections) == 4


# --- encoders ------------------------------------------------------------------------------------
@pytest.mark.parametrize("shape", [(37, 53, 3), (480, 640, 3)])
def test_completed_png_is_lossless(shape) -> None:
    rgb = random_rgb(shape[1], shape[0], seed=5)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(encode_image(rgb, "png")))), rgb)


@pytest.mark.parametrize(("fmt", "pil_format"), [("jpeg", "JPEG"), ("jpg", "JPEG"), ("webp", "WEBP")])
def test_lossy_formats_decode_to_the_same_frame(fmt: str, pil_format: str) -> None:
    frame = fisheye_frame(320, 240, 160, 120, 110, noise=1.0)
    image = Image.open(io.BytesIO(encode_image(frame, fmt)))
    assert image.format == pil_format and image.size == (320, 240)
    error = np.asarray(image.convert("RGB"), dtype=np.float64) - frame
    assert 10 * np.log10(255**2 / np.mean(error**2)) > 30  # dB: the same picture, lossy
    smaller = encode_image(frame, fmt, quality=20)
    assert len(smaller) < len(encode_image(frame, fmt, quality=95))


def test_palette_png_is_both_the_label_map_and_its_colour_rendering() -> None:
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 19, (97, 131), dtype=np.uint8)
    labels[:10] = 255
    data = encode_palette_png(labels)
    image = Image.open(io.BytesIO(data))
    assert image.mode == "P"
    assert np.array_equal(decode_label_png(data), labels)
    assert np.array_equal(np.asarray(image.convert("RGB")), colorize(labels))
    assert np.array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB), colorize(labels))


def test_grey_png_is_lossless() -> None:
    values = np.random.default_rng(1).integers(0, 256, (61, 89), dtype=np.uint8)
    assert np.array_equal(decode_label_png(encode_grey_png(values)), values)


def test_unsupported_formats_and_qualities_are_named() -> None:
    with pytest.raises(UnsupportedFormatError, match="use one of png, jpeg, webp"):
        check_format("gif")
    with pytest.raises(UnsupportedFormatError, match="quality must be 1..100"):
        encode_image(random_rgb(20, 20), "jpeg", quality=0)
    assert check_format("JPG") == "jpeg"


def test_a_cameras_fallback_circle_is_not_cached(compact_weights) -> None:
    """A frame with no dark border falls back to the inscribed circle; the camera's next frame is detected anew."""
    from model.predictor import Predictor

    predictor = Predictor.load(compact_weights, device="cpu")
    plain = np.full((240, 320, 3), 128, dtype=np.uint8)
    assert predictor.prepare(plain, camera="cam").geometry.fov_source == "fallback"
    assert "cam" not in predictor.fov_cache
    fisheye = predictor.prepare(fisheye_frame(320, 240, 160, 120, 110, seed=3), camera="cam")
    assert fisheye.geometry.fov_source == "detected"
