"""The pinhole → fisheye derivation: the paper's polynomial, the release geometry, void corners."""

from __future__ import annotations

import math

import numpy as np
import pytest

from model.data.distortion import DEFAULT_K, DistortionError, FisheyeDistortion
from model.frame import FovCircle
from model.labels import VOID


def test_defaults_give_the_release_geometry():
    distortion = FisheyeDistortion()
    assert distortion.size == 512
    assert distortion.fov_circle() == FovCircle(256.0, 256.0, 256.0)
    mask = distortion.blind_mask()
    assert mask.shape == (512, 512) and set(np.unique(mask)) == {0, 255}
    assert abs((mask == 255).mean() - (1 - math.pi / 4)) < 0.002  # outside the inscribed circle
    assert mask[256, 256] == 0 and mask[0, 0] == 255 and mask[256, 2] == 0 and mask[2, 2] == 255


def test_default_coefficients_are_the_equidistant_taylor_series():
    x = math.pi / 4  # r/P(r) = tan(45°·r)/(π/4) to fourth order, so P(1) ≈ π/4
    assert FisheyeDistortion().polynomial(1.0) == pytest.approx(math.pi / 4, abs=1e-5)
    assert DEFAULT_K[0] == pytest.approx(-(x**2) / 3, rel=1e-6)


def test_source_map_follows_the_paper_formula():
    """x_o = x_d / P(r_f) with r_f the normalised distance of the distorted (output) pixel."""
    d = FisheyeDistortion(k1=-0.2, k2=-0.01, k3=0.0, k4=0.0, size=64, fov_fill=1.0)
    width, height = 300, 100
    map_x, map_y = d.source_map(width, height)
    scale = d.polynomial(1.0) * 1.0 * min(width, height) / 2
    for row, col in [(0, 0), (10, 50), (32, 32), (63, 5)]:
        qx, qy = (col + 0.5 - 32) / 32, (row + 0.5 - 32) / 32
        poly = 1 - 0.2 * (qx * qx + qy * qy) - 0.01 * (qx * qx + qy * qy) ** 2
        assert map_x[row, col] + 0.5 == pytest.approx(width / 2 + qx / poly * scale, abs=1e-3)
        assert map_y[row, col] + 0.5 == pytest.approx(height / 2 + qy / poly * scale, abs=1e-3)


def test_zero_coefficients_on_a_square_source_is_the_identity():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    label = rng.integers(0, 19, (64, 64), dtype=np.uint8)
    d = FisheyeDistortion(k1=0, k2=0, k3=0, k4=0, size=64, fov_fill=1.0)
    fisheye, fisheye_label, _ = d.apply(image, label)
    assert np.array_equal(fisheye, image)
    assert np.array_equal(fisheye_label, label)


def test_labels_are_resampled_by_nearest_neighbour_only():
    label = np.zeros((200, 400), dtype=np.uint8)
    label[:, ::2] = 3
    label[:, 1::2] = 17  # any blending would create values other than 3 and 17
    image = np.zeros((200, 400, 3), dtype=np.uint8)
    _, fisheye_label, _ = FisheyeDistortion(size=96).apply(image, label)
    assert set(np.unique(fisheye_label)) <= {3, 17, VOID}


def test_corners_outside_the_source_are_void_and_black_and_only_in_the_blind_area():
    image = np.full((512, 1024, 3), 200, dtype=np.uint8)
    label = np.full((512, 1024), 7, dtype=np.uint8)
    fisheye, fisheye_label, mask = FisheyeDistortion(size=128).apply(image, label)
    void = fisheye_label == VOID
    assert void[0, 0] and void[127, 127] and void[0, 127]
    assert not void[64, 0] and not void[64, 127]  # a 2:1 source covers the sides
    assert not (void & (mask == 0)).any()  # every pixel inside the FoV sees the source
    assert np.array_equal(fisheye.sum(axis=2) == 0, void)
    assert 0.0 < void.mean() < (mask == 255).mean()


def test_the_centre_of_the_output_shows_the_centre_of_the_source():
    image = np.zeros((101, 201, 3), dtype=np.uint8)
    image[45:56, 95:106] = (10, 200, 30)
    fisheye, _, _ = FisheyeDistortion(size=64).apply(image)
    assert tuple(fisheye[32, 32]) == (10, 200, 30)


def test_the_output_is_barrel_distorted():
    """A centred square of the source spans more output pixels per source pixel at the centre."""
    d = FisheyeDistortion(size=256)
    map_x, _ = d.source_map(1024, 512)
    centre_step = map_x[128, 129] - map_x[128, 128]
    rim_step = map_x[128, 250] - map_x[128, 249]
    assert rim_step > 1.3 * centre_step > 0


def test_bicubic_and_bilinear_both_work_and_differ():
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (120, 240, 3), dtype=np.uint8)
    a, _, _ = FisheyeDistortion(size=64).apply(image)
    b, _, _ = FisheyeDistortion(size=64, interpolation="bicubic").apply(image)
    assert a.shape == b.shape == (64, 64, 3) and not np.array_equal(a, b)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"k1": -0.6, "k2": 0, "k3": 0, "k4": 0},  # P(√2) < 0
        {"k1": 0.5, "k2": -0.5, "k3": 0, "k4": 0},  # r / P(r) folds back
        {"size": 8},
        {"fov_fill": 0},
        {"interpolation": "lanczos"},
    ],
)
def test_unusable_parameters_are_refused(kwargs):
    with pytest.raises(DistortionError):
        FisheyeDistortion(**kwargs)


def test_label_and_image_must_match_in_size():
    with pytest.raises(DistortionError, match="label map is"):
        FisheyeDistortion(size=32).apply(np.zeros((10, 20, 3), np.uint8), np.zeros((10, 21), np.uint8))
