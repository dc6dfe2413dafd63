"""The served completion covers the whole frame: geometry on generated true-fisheye panorama frames,
the source map and its fractions, the calibrated blend and the de-blocking filter."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from PIL import Image

from model.blend import (
    SOURCE_FILL,
    SOURCE_MODEL,
    SOURCE_OBSERVED,
    BlendError,
    BlendPolicy,
    deblock,
    distance_blur,
    frame_fill,
)
from model.data.panorama import FisheyeView, blind_mask, render_fisheye, write_manifest, write_panorama_views
from model.labels import VOID
from model.predictor import Predictor


def generated_panorama(width: int = 512, height: int = 256, seed: int = 0) -> np.ndarray:
    """An equirectangular street-like scene with no dark pixel: sky gradient, facades, textured ground."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    latitude = 0.5 - (ys + 0.5) / height  # +0.5 up … −0.5 down
    sky = np.stack([120 + 60 * latitude * 2, 160 + 40 * latitude * 2, np.full_like(xs, 215)], -1)
    facade_top = 0.12 + 0.06 * np.sin(xs / width * 2 * math.pi * 5)
    facades = np.stack([170 + 30 * np.sin(xs / 9.0), 140 + 20 * np.cos(ys / 7.0), np.full_like(xs, 110)], -1)
    ground = np.stack([110 + 20 * np.sin(xs / 5.0 + ys / 3.0), np.full_like(xs, 100), np.full_like(xs, 90)], -1)
    image = np.where((latitude > facade_top)[..., None], sky, np.where((latitude > -0.02)[..., None], facades, ground))
    image += rng.normal(0, 3, image.shape)
    return np.clip(np.rint(image), 60, 230).astype(np.uint8)


@pytest.fixture(scope="module")
def predictor() -> Predictor:
    return Predictor.load(None)  # the embedded default, as served


def _view(width: int, height: int, cx: float | None = None, r: float | None = None) -> FisheyeView:
    return FisheyeView(
        shape="test", width=width, height=height, cx=width / 2 if cx is None else cx, cy=height / 2,
        r=height / 2 if r is None else r, half_angle_deg=80.0, yaw_deg=30.0, pitch_deg=5.0, roll_deg=0.0,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("width", "height", "cx", "r"),
    [(1280, 960, None, None), (1920, 1080, None, None), (1280, 960, 500.0, 560.0)],  # last: off-centre, clipped
)
def test_every_pixel_of_a_camera_frame_is_completed_with_exact_source_fractions(
    predictor: Predictor, width: int, height: int, cx: float | None, r: float | None
) -> None:
    view = _view(width, height, cx, r)
    truth = render_fisheye(generated_panorama(), view)
    blind = blind_mask(view) > 0
    observed = np.where(blind[..., None], 0, truth).astype(np.uint8)
    frame = predictor.prepare(Image.fromarray(observed), view.fov_circle)
    completion = predictor.complete([frame])[0]
    completed = completion.completed_image
    assert completed.shape == truth.shape
    assert np.array_equal(completed[~blind], truth[~blind])  # observed pixels byte for byte
    sources = completion.source_map
    assert sources.shape == blind.shape
    assert np.array_equal(sources == SOURCE_OBSERVED, ~blind)
    assert np.all(np.isin(sources[blind], (SOURCE_MODEL, SOURCE_FILL)))  # no blind pixel left without content
    counts = np.bincount(sources.ravel(), minlength=3) / sources.size
    extras = completion.extras
    assert (extras["observed_fraction"], extras["model_fraction"], extras["fill_fraction"]) == tuple(counts)
    assert extras["uncovered_fraction"] == 0.0 and extras["completed_fraction"] == pytest.approx(blind.mean())
    beyond_square = np.ones(blind.shape, bool)
    left, top, side = int(extras["canvas_left"]), int(extras["canvas_top"]), int(extras["canvas_side"])
    beyond_square[max(top, 0) : top + side, max(left, 0) : left + side] = False  # the canvas, clipped to the frame
    assert beyond_square.any() and np.all(sources[beyond_square] == SOURCE_FILL)
    labels = completion.label_map  # the scene goes on beyond the circle: no void learned from training corners
    assert not np.any(labels[blind] == VOID)  # nor beyond the canvas, where the nearest canvas label goes on
    assert np.all(completion.confidence[beyond_square] == 0.0)  # which is no model output
    # the ground truth has no pixel darker than 60: a completion that continues the scene has none either
    assert completed[blind].max(axis=1).min() >= 40
    error = completed[blind].astype(np.float64) - truth[blind]
    assert 10 * math.log10(255**2 / np.mean(error**2)) > 18.0  # smooth scene: the fill alone reaches ~25 dB


def test_fill_mode_uses_no_model_pixel_and_model_mode_fills_only_beyond_the_canvas(predictor: Predictor) -> None:
    view = _view(854, 480)
    truth = render_fisheye(generated_panorama(), view)
    blind = blind_mask(view) > 0
    observed = np.where(blind[..., None], 0, truth).astype(np.uint8)
    saved = predictor.blend
    try:
        results = {}
        for mode in ("fill", "model"):
            predictor.blend = saved.with_mode(mode) if mode != "blend" else saved
            results[mode] = predictor.complete([predictor.prepare(Image.fromarray(observed), view.fov_circle)])[0]
    finally:
        predictor.blend = saved
    fill = results["fill"]
    assert not np.any(fill.source_map == SOURCE_MODEL)
    assert np.array_equal(
        fill.completed_image,
        frame_fill(observed, blind.astype(np.uint8), *saved.fill_settings()),
    )
    model = results["model"]
    assert np.any(model.source_map == SOURCE_MODEL) and np.any(model.source_map == SOURCE_FILL)


def test_the_calibrated_blend_is_no_worse_than_either_the_fill_or_the_model_on_its_own_data(tmp_path) -> None:
    from model.blend_calibration import calibrate
    from model.evaluate import evaluate_predictor

    files = write_panorama_views(tmp_path, "generated", generated_panorama(seed=3), 3, seed=5)
    write_manifest(tmp_path, files, {"generated": True}, 3, 5)
    predictor = Predictor.load(None)
    policy = calibrate(predictor, [(tmp_path, "test")], progress=False)
    assert policy.mode == "blend" and all(0.0 <= w <= 1.0 for row in policy.weights for w in row)
    assert policy.provenance["calibrated_on"][0]["pixels"] > 0
    by_smoothing = {float(k): v for k, v in policy.provenance["fill_error_db"].items()}
    assert policy.fill_smoothing == min(by_smoothing, key=by_smoothing.get)  # the fill's own least error
    errors = {}
    for mode in ("blend", "model", "fill"):
        predictor.blend = policy.with_mode(mode)
        result = evaluate_predictor(tmp_path, split="test", predictor=predictor, progress=False)
        errors[mode] = 10 ** (-result["psnr_blind"] / 10)  # per-frame MSE / 255², averaged through PSNR
    # per cell the least-squares weight is at least as good as w = 0 and w = 1 on the data it was fit on
    assert errors["blend"] <= min(errors["fill"], errors["model"]) * 1.05
    roundtrip = BlendPolicy.from_dict(json.loads(json.dumps(policy.to_dict())))
    assert roundtrip == policy


def test_calibration_given_several_fill_resolutions_serves_the_one_whose_fill_errs_least(tmp_path) -> None:
    from model.blend_calibration import calibrate

    files = write_panorama_views(tmp_path, "generated", generated_panorama(seed=4), 2, seed=6)
    write_manifest(tmp_path, files, {"generated": True}, 2, 6)
    policy = calibrate(Predictor.load(None), [(tmp_path, "test")], progress=False, smoothings=(0.0, 1.5),
                       fill_long_sides=(24, 320), fill_blur_rim=8)  # fmt: skip
    by_fill = policy.provenance["fill_error_db"]
    assert sorted(by_fill) == ["24:0.0", "24:1.5", "320:0.0", "320:1.5"]
    side, k = min(by_fill, key=by_fill.get).split(":")
    assert policy.fill_settings() == (int(side), float(k), 8)
    assert by_fill["24:0.0"] > by_fill["320:0.0"]  # a 24 px fill cannot hold the rim's detail


def test_distance_blur_is_a_gaussian_of_the_given_sigma_and_the_identity_at_zero() -> None:
    rng = np.random.default_rng(0)
    image = rng.uniform(0, 255, (96, 128, 3)).astype(np.float32)
    assert np.array_equal(distance_blur(image, np.zeros((96, 128), np.float32)), image)
    for sigma in (2.0, 8.0):
        blurred = distance_blur(image, np.full((96, 128), sigma, np.float32))
        reference = cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        inner = (slice(24, -24), slice(24, -24))
        assert np.abs(blurred[inner] - reference[inner]).mean() < 1.0  # white noise: 255-range values
        assert blurred[inner].std() < 0.5 * image.std()


def test_fill_smoothing_keeps_observed_pixels_and_blurs_with_the_distance_from_them() -> None:
    height, width = 240, 320
    ys, xs = np.mgrid[0:height, 0:width]
    stripes = (128 + 100 * np.sign(np.sin(np.arctan2(ys - 120, xs - 160) * 24))).astype(np.uint8)
    rgb = np.repeat(stripes[..., None], 3, axis=2)  # radial stripes: Navier-Stokes carries them outwards
    blind = ((xs - 160) ** 2 + (ys - 120) ** 2 > 80**2).astype(np.uint8)
    observed = np.where(blind[..., None] > 0, 0, rgb).astype(np.uint8)
    plain = frame_fill(observed, blind, 320, 0.0).astype(np.float64)
    smooth = frame_fill(observed, blind, 320, 1.0).astype(np.float64)
    assert np.array_equal(smooth[blind == 0], rgb[blind == 0])
    distance = np.hypot(xs - 160, ys - 120) - 80

    def ripple(image: np.ndarray, band: np.ndarray) -> float:  # mean horizontal gradient in a band
        return float(np.abs(np.diff(image[..., 0], axis=1))[band[:, 1:]].mean())

    near, far = (distance > 0) & (distance < 2), distance > 40
    assert ripple(smooth, far) < 0.25 * ripple(plain, far)  # far pixels: a local mean, not streaks
    assert ripple(smooth, near) > 0.5 * ripple(plain, near)  # next to what was seen the structure stays


def test_the_rim_blur_keeps_a_dark_rim_dark_where_the_plain_blur_carries_the_bright_subject_out() -> None:
    # a bright subject on a black background that the circle cuts through (a fundus photo, a lit stage):
    # beyond the circle the scene is black, and Navier-Stokes continues the black rim
    height, width = 240, 320
    ys, xs = np.mgrid[0:height, 0:width]
    radius = np.hypot(xs - 160, ys - 120)
    rgb = np.where((radius < 60)[..., None], np.array([230, 120, 40], np.uint8), np.uint8(0)).astype(np.uint8)
    blind = (radius > 90).astype(np.uint8)
    observed = np.where(blind[..., None] > 0, 0, rgb).astype(np.uint8)
    hole = blind > 0
    plain = frame_fill(observed, blind, 320, 1.5).astype(np.float64)
    rim = frame_fill(observed, blind, 320, 1.5, blur_rim=8).astype(np.float64)
    assert np.array_equal(rim[~hole], rgb[~hole])
    assert plain[hole].max() > 5  # the plain blur reaches 1.5 × d into the circle, to the bright disc
    assert rim[hole].max() == 0  # read over the fill and the rim only, the blind area stays black
    with pytest.raises(BlendError, match="fill_blur_rim"):
        BlendPolicy(fill_blur_rim=-1)
    table = BlendPolicy(fill_blur_rim=8).to_dict()
    assert BlendPolicy.from_dict(table).fill_blur_rim == 8
    del table["fill_blur_rim"]  # a blend.json written before the rim blur existed: the plain blur
    assert BlendPolicy.from_dict(table).fill_blur_rim == 0


def test_a_blind_sliver_thinner_than_a_fill_pixel_is_filled_with_the_scene_not_black() -> None:
    # a circle that grazes the frame's bottom edge leaves a blind sliver there, inside fill pixels that are
    # observed and deep in the circle: the rim blur reads nothing there, so the fill must keep them as they are
    height, width = 480, 640
    rgb = np.full((height, width, 3), (150, 120, 90), np.uint8)
    blind = np.zeros((height, width), np.uint8)
    blind[:, :120] = 1  # the blind area, far from the sliver
    blind[479, 300:330] = 1  # the sliver
    filled = frame_fill(np.where(blind[..., None] > 0, 0, rgb).astype(np.uint8), blind, 320, 1.0, blur_rim=8)
    np.testing.assert_allclose(filled[479, 300:330], rgb[479, 300:330], atol=1)
    np.testing.assert_allclose(filled[:, :120], rgb[:, :120], atol=1)  # a flat scene continues flat


def test_a_blend_table_without_fill_smoothing_loads_as_the_plain_fill_and_a_bad_one_is_refused() -> None:
    table = BlendPolicy(fill_smoothing=1.0).to_dict()
    assert BlendPolicy.from_dict(table).fill_smoothing == 1.0
    del table["fill_smoothing"]  # a blend.json written before smoothing existed
    assert BlendPolicy.from_dict(table).fill_smoothing == 0.0
    with pytest.raises(BlendError, match="fill_smoothing"):
        BlendPolicy(fill_smoothing=-1.0)


def test_a_blend_table_of_the_wrong_shape_or_format_is_refused() -> None:
    with pytest.raises(BlendError, match="weights are"):
        BlendPolicy(mode="blend", weights=((0.5,),))
    with pytest.raises(BlendError, match="format"):
        BlendPolicy.from_dict({"format": "other"})
    with pytest.raises(BlendError, match="no calibrated blend table"):
        BlendPolicy().with_mode("blend")
    with pytest.raises(BlendError, match="unknown"):
        BlendPolicy(mode="average")


def test_deblocking_removes_a_transposed_convolution_checkerboard_and_keeps_smooth_content() -> None:
    ys, xs = np.mgrid[0:64, 0:64]
    smooth = (0.5 + 0.3 * np.sin(xs / 10.0) * np.cos(ys / 13.0)).astype(np.float32)
    checker = (0.1 * (-1.0) ** (xs + ys)).astype(np.float32)
    image = np.repeat((smooth + checker)[..., None], 3, axis=2)
    filtered = deblock(image)
    inner = (slice(2, -2), slice(2, -2))
    assert np.abs(filtered[inner][..., 0] - smooth[inner]).max() < 0.01  # the checkerboard is gone
    assert np.abs(image[inner][..., 0] - smooth[inner]).max() > 0.09
