"""Post-processing: composite keeps observed pixels exactly, outputs map back to the input geometry.

The "model outputs" here are random or hand-made arrays: post-processing is tested on its own,
which needs no network.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from model.blend import BlendPolicy, frame_fill
from model.fov import inside_circle_mask
from model.frame import FovCircle
from model.labels import CLASS_NAMES, MODEL_NUM_CLASSES, PALETTE, VOID
from model.postprocess import finish_frame, summarize
from model.preprocess import prepare_array, prepare_square_sample
from tests.fisheye_frames import fisheye_frame, random_rgb

GEOMETRIES = [
    (157, 103, FovCircle(78.5, 51.5, 50.0)),  # centred: dark side bands outside the canvas
    (157, 103, FovCircle(40.2, 70.7, 45.3)),  # off-centre, canvas leaves the image
    (101, 77, FovCircle(50.5, 38.5, 55.0)),  # clipped top and bottom: the canvas exceeds the frame
    (64, 64, FovCircle(32.0, 32.0, 32.0)),  # the release geometry (identity)
    (45, 161, FovCircle(22.5, 80.5, 20.0)),  # portrait, canvas smaller than the model size
]


def random_outputs(size: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    image = rng.uniform(-0.3, 1.3, (3, size, size)).astype(np.float32)  # raw: needs clipping
    logits = rng.normal(0.0, 2.0, (MODEL_NUM_CLASSES, size, size)).astype(np.float32)
    return image, logits


def smooth_logits(size: int, cell: int = 8, seed: int = 0) -> np.ndarray:
    """Blobby class layout like a real segmentation (many boundaries, few near-ties)."""
    rng = np.random.default_rng(seed)
    coarse = rng.normal(0.0, 3.0, (MODEL_NUM_CLASSES, size // cell, size // cell)).astype(np.float32)
    return np.stack([cv2.resize(c, (size, size), interpolation=cv2.INTER_CUBIC) for c in coarse])


def canvas_overlap(prepared):
    width, height = prepared.geometry.input_size
    left, top, right, bottom = prepared.geometry.crop_box
    return max(left, 0), max(top, 0), min(right, width), min(bottom, height)


@pytest.mark.parametrize(("width", "height", "circle"), GEOMETRIES)
def test_observed_pixels_are_kept_exactly_and_shapes_match_the_input(width, height, circle):
    rgb = random_rgb(width, height, seed=width)
    prepared = prepare_array(rgb, 64, circle)
    completion = finish_frame(prepared, *random_outputs(64))
    assert completion.completed_image.shape == (height, width, 3) and completion.completed_image.dtype == np.uint8
    assert completion.label_map.shape == (height, width) and completion.label_map.dtype == np.uint8
    assert completion.label_color.shape == (height, width, 3)
    assert completion.confidence.shape == (height, width) and completion.confidence.dtype == np.float32
    assert completion.blind_mask.shape == (height, width)
    expected_blind = ~inside_circle_mask(circle, width, height)
    assert np.array_equal(completion.blind_mask.astype(bool), expected_blind)
    observed = ~expected_blind
    assert np.array_equal(completion.completed_image[observed], rgb[observed])
    assert set(np.unique(completion.label_map)) <= set(range(19)) | {VOID}
    assert completion.confidence.min() >= 0.0 and completion.confidence.max() <= 1.0
    assert completion.fov_circle == circle


@pytest.mark.parametrize(("width", "height", "circle"), GEOMETRIES[:3])
def test_blind_pixels_get_the_clipped_model_image_in_the_canvas_and_the_fill_beyond_it(width, height, circle):
    rgb = random_rgb(width, height, seed=3)
    prepared = prepare_array(rgb, 64, circle)
    image = np.full((3, 64, 64), 0.5, dtype=np.float32)
    image[1] = 2.0  # clipped to 1
    image[2] = -1.0  # clipped to 0
    completion = finish_frame(prepared, image, smooth_logits(64))  # no policy: the model alone in the canvas
    x0, y0, x1, y1 = canvas_overlap(prepared)
    in_canvas = np.zeros((height, width), dtype=bool)
    in_canvas[y0:y1, x0:x1] = True
    blind = completion.blind_mask.astype(bool)
    completed_area = blind & in_canvas
    assert completed_area.any()
    assert np.all(completion.completed_image[completed_area] == (128, 255, 0))
    beyond = ~in_canvas
    expected_fill = frame_fill(rgb, completion.blind_mask, BlendPolicy().fill_long_side)
    assert np.array_equal(completion.completed_image[beyond], expected_fill[beyond])
    # no model output there: confidence 0, and each label that of the canvas pixel nearest it
    rows = np.clip(np.arange(height), y0, y1 - 1)[:, None]
    cols = np.clip(np.arange(width), x0, x1 - 1)[None, :]
    assert np.array_equal(completion.label_map[beyond], completion.label_map[rows, cols][beyond])
    assert np.all(completion.confidence[beyond] == 0.0)
    assert np.array_equal(completion.source_map, np.where(blind, np.where(in_canvas, 1, 2), 0))
    extras = completion.extras
    assert extras["blind_fraction"] == pytest.approx(completion.blind_mask.mean())
    assert extras["completed_fraction"] == pytest.approx(blind.mean())
    assert extras["uncovered_fraction"] == 0.0
    assert extras["model_fraction"] == pytest.approx(completed_area.mean())
    assert extras["fill_fraction"] == pytest.approx((blind & beyond).mean())


@pytest.mark.parametrize("model_class", [0, 13, 18, 19])
def test_constant_class_gives_its_label_and_palette_colour(model_class):
    prepared = prepare_array(fisheye_frame(80, 64, 40, 32, 30), 64, FovCircle(40, 32, 30))
    logits = np.zeros((MODEL_NUM_CLASSES, 64, 64), dtype=np.float32)
    logits[model_class] = 10.0
    completion = finish_frame(prepared, np.zeros((3, 64, 64), np.float32), logits)
    x0, y0, x1, y1 = canvas_overlap(prepared)
    label = VOID if model_class == 19 else model_class
    assert np.all(completion.label_map[y0:y1, x0:x1] == label)
    colour = (0, 0, 0) if label == VOID else tuple(PALETTE[label])
    assert np.all(completion.label_color[y0:y1, x0:x1] == colour)
    expected_confidence = 1.0 / (1.0 + 19.0 * np.exp(-10.0))
    assert np.allclose(completion.confidence[y0:y1, x0:x1], expected_confidence, atol=1e-5)


def test_uniform_logits_give_confidence_one_over_the_class_count():
    prepared = prepare_array(random_rgb(70, 50), 64, FovCircle(35, 25, 24))
    completion = finish_frame(prepared, np.zeros((3, 64, 64), np.float32), np.zeros((20, 64, 64), np.float32))
    x0, y0, x1, y1 = canvas_overlap(prepared)
    assert np.allclose(completion.confidence[y0:y1, x0:x1], 1.0 / 20.0, atol=1e-6)


@pytest.mark.parametrize(
    ("width", "height", "circle", "size"),
    [
        (201, 150, FovCircle(100.5, 75.0, 74.0), 64),  # canvas 148 → labels upsampled ×2.3
        (201, 150, FovCircle(60.0, 90.0, 70.0), 64),  # canvas partly outside the image
        (90, 70, FovCircle(45.0, 35.0, 20.0), 64),  # canvas 40 < model size: labels downsampled
    ],
)
def test_labels_equal_argmax_of_bilinearly_resampled_logits(width, height, circle, size):
    prepared = prepare_array(random_rgb(width, height), size, circle)
    logits = smooth_logits(size)
    completion = finish_frame(prepared, np.zeros((3, size, size), np.float32), logits)
    left, top, right, _ = prepared.geometry.crop_box
    side = right - left
    dense = (
        torch.nn.functional.interpolate(
            torch.from_numpy(logits)[None], size=(side, side), mode="bilinear", align_corners=False
        )[0]
        .argmax(0)
        .numpy()
    )
    reference = np.where(dense == 19, VOID, dense).astype(np.uint8)
    x0, y0, x1, y1 = canvas_overlap(prepared)
    found = completion.label_map[y0:y1, x0:x1]
    expected = reference[y0 - top : y1 - top, x0 - left : x1 - left]
    assert (found == expected).mean() >= 0.9999  # float rounding may flip an exact tie


def test_summarize_reports_fractions_and_confidences_by_region():
    prepared = prepare_array(fisheye_frame(120, 80, 60, 40, 36), 64, FovCircle(60, 40, 36))
    logits = np.zeros((MODEL_NUM_CLASSES, 64, 64), dtype=np.float32)
    logits[10] = 5.0  # sky everywhere...
    logits[0, 24:40, 24:40] = 9.0  # ...but road in the centre of the FoV
    completion = finish_frame(prepared, np.zeros((3, 64, 64), np.float32), logits)
    summary = summarize(completion)
    assert summary["fov_circle"] == {"cx": 60.0, "cy": 40.0, "r": 36.0}
    assert summary["blind_fraction"] == pytest.approx(completion.blind_mask.mean())
    assert summary["completed_fraction"] == pytest.approx(summary["blind_fraction"])  # every blind pixel filled
    assert summary["uncovered_fraction"] == 0.0
    sources = summary["source_fractions"]
    assert sources["fill"] > 0  # the dark side bands beyond the canvas
    assert sources["observed"] + sources["model"] + sources["fill"] == pytest.approx(1.0)
    for region in ("class_fractions_in_fov", "class_fractions_beyond_fov"):
        fractions = summary[region]
        assert set(fractions) == {*CLASS_NAMES, "void"}
        assert sum(fractions.values()) == pytest.approx(1.0)
    assert summary["class_fractions_beyond_fov"]["sky"] == pytest.approx(1.0)
    assert summary["class_fractions_beyond_fov"]["void"] == 0.0  # uncovered pixels are not counted
    road_share = (16 / 64) ** 2 / (np.pi / 4)  # a 16×16 block of the 64×64 canvas, over the disc
    assert summary["class_fractions_in_fov"]["road"] == pytest.approx(road_share, abs=0.01)
    assert summary["mean_confidence_beyond_fov"] == pytest.approx(1 / (1 + 19 * np.exp(-5.0)), abs=1e-4)
    assert 0 < summary["mean_confidence_in_fov"] <= 1


def test_without_void_beyond_the_fov_the_labels_there_are_the_best_real_class_and_the_image_is_unchanged():
    """A model taught by training frames whose corners are void predicts void where the scene goes on; the
    served rule (blend.json void_beyond_fov false) labels those pixels with the best real class instead.
    Void inside the circle is the model's to say, and the blend (fitted on the model's own confidence) is
    untouched, so the completed image is bit for bit the same."""
    prepared = prepare_array(fisheye_frame(120, 80, 60, 40, 36), 64, FovCircle(60, 40, 36))
    logits = np.zeros((MODEL_NUM_CLASSES, 64, 64), dtype=np.float32)
    logits[19] = 6.0  # void everywhere...
    logits[8] = 4.0  # ...vegetation second...
    logits[0, 24:40, 24:40] = 9.0  # ...and road in the centre of the FoV
    image = np.random.default_rng(3).random((3, 64, 64), dtype=np.float32)
    weights = ((0.0, 0.2, 0.4, 0.6, 0.8),) * 5
    kept = BlendPolicy(mode="blend", weights=weights)
    rule = BlendPolicy(mode="blend", weights=weights, void_beyond_fov=False)
    before, after = (finish_frame(prepared, image, logits, policy=policy) for policy in (kept, rule))
    blind = after.blind_mask.astype(bool)
    inside = ~blind
    canvas = np.zeros_like(inside)
    canvas[4:76, 24:96] = True  # the circle's bounding square: beyond it each label is that of its nearest pixel
    beyond = blind & canvas
    assert (before.label_map[beyond] == VOID).all()  # the learned void corners, as before
    assert (after.label_map[beyond] == 8).all()  # the best real class there
    # beyond it, where the model said nothing, each label is the nearest canvas pixel's, and never void: where the
    # circle touches the canvas' side the edge pixel is observed and void, and the nearest real label goes on
    nearest = after.label_map[np.clip(np.arange(80), 4, 75)[:, None], np.clip(np.arange(120), 24, 95)[None, :]]
    bands = ~canvas
    assert (nearest[bands] == VOID).any() and not (after.label_map[bands] == VOID).any()
    real = bands & (nearest != VOID)
    np.testing.assert_array_equal(after.label_map[real], nearest[real])
    assert set(np.unique(after.label_map[bands & (nearest == VOID)])) == {8}
    kept = before.label_map  # void_beyond_fov true: the model's void at the edge goes on, as everything else
    np.testing.assert_array_equal(
        kept[bands], kept[np.clip(np.arange(80), 4, 75)[:, None], np.clip(np.arange(120), 24, 95)[None, :]][bands]
    )
    np.testing.assert_array_equal(after.label_map[inside], before.label_map[inside])
    assert (after.label_map[inside] == VOID).any()  # void in the FoV stays the model's to say
    np.testing.assert_array_equal(after.completed_image, before.completed_image)
    np.testing.assert_array_equal(after.source_map, before.source_map)
    # the confidence is the model's probability of the label shown, as everywhere: low where it saw void
    expected = np.exp(4.0) / (np.exp(6.0) + np.exp(4.0) + 18)
    assert after.confidence[beyond] == pytest.approx(expected, abs=1e-3)
    np.testing.assert_array_equal(after.confidence[inside], before.confidence[inside])
    assert BlendPolicy.from_dict(rule.to_dict()).void_beyond_fov is False  # blend.json keeps the rule


def test_square_sample_mask_is_the_completion_mask():
    rgb = random_rgb(64, 64, seed=9)
    mask = np.zeros((64, 64), dtype=np.uint8)
    mask[:20] = 1
    completion = finish_frame(prepare_square_sample(rgb, 64, mask), *random_outputs(64))
    assert np.array_equal(completion.blind_mask, mask)
    assert np.array_equal(completion.completed_image[20:], rgb[20:])


def test_non_finite_outputs_give_finite_results():
    prepared = prepare_array(random_rgb(80, 64), 64, FovCircle(40, 32, 30))
    image, logits = random_outputs(64)
    image[0, :8] = np.nan
    logits[:, 10:20] = np.nan
    logits[3, 30:40] = np.inf
    completion = finish_frame(prepared, image, logits)
    assert np.isfinite(completion.confidence).all()
    summary = summarize(completion)
    assert np.isfinite(summary["mean_confidence_in_fov"]) and np.isfinite(summary["mean_confidence_beyond_fov"])


def test_wrong_output_shapes_are_refused():
    prepared = prepare_array(random_rgb(64, 64), 64, FovCircle(32, 32, 32))
    image, logits = random_outputs(64)
    with pytest.raises(ValueError, match=r"predicted image must be \[3, 64, 64\]"):
        finish_frame(prepared, image[:, :32], logits)
    with pytest.raises(ValueError, match=r"logits must be \[K, 64, 64\]"):
        finish_frame(prepared, image, logits[:, :, :32])


def test_border_pixels_a_detected_circle_takes_in_are_completed_and_a_given_circle_is_kept():
    """A fit a hair too large puts black border pixels inside the circle; copied as observed they would be black
    pixels in the completed image. With the circle detected they are completed; a caller's circle is theirs."""
    width, height, cx, cy, r = 320, 240, 161.3, 118.6, 100.0
    rgb = fisheye_frame(width, height, cx, cy, r, noise=0)  # border exactly 0 beyond r
    too_large = FovCircle(cx, cy, r + 0.4)
    taken_in = inside_circle_mask(too_large, width, height) & ~inside_circle_mask(FovCircle(cx, cy, r), width, height)
    assert taken_in.sum() > 50
    outputs = random_outputs(64)
    detected = finish_frame(prepare_array(rgb, 64, too_large, "detected"), *outputs, BlendPolicy(mode="fill"))
    assert detected.blind_mask[taken_in].all(), "border pixels inside a detected circle must be completed"
    assert detected.completed_image[taken_in].max(axis=1).min() > 8  # the fill continues the scene there
    assert np.array_equal(detected.completed_image[detected.blind_mask == 0], rgb[detected.blind_mask == 0])
    # nothing else changed: every other pixel inside the circle is observed
    assert np.array_equal(detected.blind_mask == 0, inside_circle_mask(too_large, width, height) & ~taken_in)
    given = finish_frame(prepare_array(rgb, 64, too_large), *outputs)
    assert not given.blind_mask[taken_in].any()


@pytest.mark.parametrize("inside_by", [0.3, 0.9, 3.0])
def test_a_clean_detected_rim_changes_no_observed_pixel(inside_by):
    # a detected circle lies inside the rim (half a pixel, a soft rim's width): the scene just beyond it is no border
    width, height, cx, cy, r = 320, 240, 161.3, 118.6, 100.0
    rgb = fisheye_frame(width, height, cx, cy, r)
    circle = FovCircle(cx, cy, r - inside_by)
    detected = finish_frame(prepare_array(rgb, 64, circle, "detected"), *random_outputs(64))
    assert np.array_equal(detected.blind_mask == 0, inside_circle_mask(circle, width, height))
