"""Metrics against reference implementations (scikit-image PSNR/SSIM within 1e-4) and hand-computed
fixtures (mIoU, Fréchet distance)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from model.metrics import (
    PSNR_CAP,
    CompletionMeter,
    ConfusionMatrix,
    FidAccumulator,
    InceptionFeatures,
    MetricsError,
    frechet_distance,
    psnr,
    seam_step,
    ssim,
    ssim_map,
)


@pytest.fixture()
def pair() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    reference = rng.integers(0, 256, (72, 96, 3), dtype=np.uint8)
    noisy = np.clip(reference.astype(np.int64) + rng.integers(-40, 41, reference.shape), 0, 255).astype(np.uint8)
    return reference, noisy


@pytest.fixture()
def region() -> np.ndarray:
    mask = np.zeros((72, 96), dtype=bool)
    mask[:20] = True
    mask[50:, 70:] = True
    return mask


def test_psnr_matches_scikit_image(pair, region):
    reference, noisy = pair
    assert psnr(reference, noisy) == pytest.approx(peak_signal_noise_ratio(reference, noisy, data_range=255), abs=1e-4)
    expected = peak_signal_noise_ratio(reference[region], noisy[region], data_range=255)
    assert psnr(reference, noisy, region) == pytest.approx(expected, abs=1e-4)
    as_float = psnr(reference / 255.0, noisy / 255.0, data_range=1.0)
    assert as_float == pytest.approx(psnr(reference, noisy), abs=1e-4)


def test_psnr_of_identical_images_is_capped():
    image = np.zeros((16, 16, 3), np.uint8)
    assert psnr(image, image) == PSNR_CAP


def test_ssim_matches_scikit_image_rgb_and_grey(pair):
    reference, noisy = pair
    expected = structural_similarity(reference, noisy, channel_axis=2, data_range=255)
    assert ssim(reference, noisy) == pytest.approx(expected, abs=1e-4)
    grey = structural_similarity(reference[..., 1], noisy[..., 1], data_range=255)
    assert ssim(reference[..., 1], noisy[..., 1]) == pytest.approx(grey, abs=1e-4)
    smooth = np.clip(reference.astype(np.float64) * 0.7 + 30, 0, 255)
    expected = structural_similarity(reference / 255.0, smooth / 255.0, channel_axis=2, data_range=1.0)
    assert ssim(reference / 255.0, smooth / 255.0, data_range=1.0) == pytest.approx(expected, abs=1e-4)


def test_masked_ssim_averages_scikit_images_ssim_map_over_the_region(pair, region):
    reference, noisy = pair
    _, full = structural_similarity(reference, noisy, channel_axis=2, data_range=255, full=True)
    interior = np.zeros_like(region)
    interior[3:-3, 3:-3] = True
    expected = full.mean(axis=2)[region & interior].mean()
    assert ssim(reference, noisy, region) == pytest.approx(expected, abs=1e-4)
    assert np.allclose(ssim_map(reference, noisy)[3:-3, 3:-3], full.mean(axis=2)[3:-3, 3:-3], atol=1e-4)


def test_metric_inputs_are_checked(pair):
    reference, noisy = pair
    with pytest.raises(MetricsError, match="prediction is"):
        psnr(reference, noisy[:-1])
    with pytest.raises(MetricsError, match="empty"):
        psnr(reference, noisy, np.zeros(reference.shape[:2], bool))
    with pytest.raises(MetricsError, match="mask is"):
        ssim(reference, noisy, np.ones((3, 3), bool))


def test_miou_on_a_hand_computed_fixture():
    label = np.array([[0, 0, 1, 1], [0, 0, 1, 1], [2, 2, 255, 255], [2, 2, 2, 255]], dtype=np.uint8)
    pred = np.array([[0, 1, 1, 1], [0, 0, 1, 2], [2, 255, 0, 0], [2, 2, 1, 5]], dtype=np.uint8)
    # class 0: TP 3, FP 0, FN 1 (a 1)       → 3/4
    # class 1: TP 3, FP 2 (0→1, 2→1), FN 1 (→2) → 3/6
    # class 2: TP 3, FP 1 (1→2), FN 2 (→void, →1) → 3/6
    # class 5: predicted on an ignored pixel only → never counted; ground truth 255 is ignored
    matrix = ConfusionMatrix()
    matrix.update(label, pred)
    iou = matrix.iou()
    assert iou[0] == pytest.approx(3 / 4) and iou[1] == pytest.approx(3 / 6) and iou[2] == pytest.approx(3 / 6)
    assert np.isnan(iou[3:]).all()
    assert matrix.miou() == pytest.approx((3 / 4 + 3 / 6 + 3 / 6) / 3)
    assert matrix.per_class()["road"] == pytest.approx(0.75) and matrix.per_class()["wall"] is None


def test_miou_accumulates_over_samples_and_regions():
    label = np.array([[0, 1], [1, 1]], dtype=np.uint8)
    pred = np.array([[0, 0], [1, 1]], dtype=np.uint8)
    whole = ConfusionMatrix()
    whole.update(label, pred)
    whole.update(label, pred)
    assert whole.matrix.sum() == 8
    region = np.array([[True, False], [False, False]])
    inside = ConfusionMatrix()
    inside.update(label, pred, region)
    assert inside.miou() == pytest.approx(1.0)  # only the correctly predicted road pixel
    # a class predicted but absent from the ground truth scores 0 and lowers the mean
    absent = ConfusionMatrix()
    absent.update(np.zeros((2, 2), np.uint8), np.array([[0, 0], [0, 3]], np.uint8))
    assert absent.miou() == pytest.approx((3 / 4 + 0.0) / 2)


def test_completion_meter_reports_every_column(pair, region):
    reference, noisy = pair
    label = np.zeros(region.shape, np.uint8)
    meter = CompletionMeter()
    meter.update(reference, noisy, label, label, region)
    summary = meter.summary()
    assert summary["count"] == 1
    assert summary["psnr"] == pytest.approx(psnr(reference, noisy))
    assert summary["ssim_blind"] == pytest.approx(ssim(reference, noisy, region))
    assert summary["miou"] == summary["miou_in_fov"] == summary["miou_beyond_fov"] == pytest.approx(100.0)


def test_frechet_distance_matches_the_closed_form_for_diagonal_gaussians():
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, 1.0, 0.0])
    var1, var2 = np.array([1.0, 4.0, 9.0]), np.array([4.0, 1.0, 1.0])
    expected = np.sum((mu1 - mu2) ** 2) + np.sum(var1 + var2 - 2 * np.sqrt(var1 * var2))
    assert frechet_distance(mu1, np.diag(var1), mu2, np.diag(var2)) == pytest.approx(expected, abs=1e-9)
    rng = np.random.default_rng(0)
    a = rng.standard_normal((50, 4))
    cov = np.cov(a, rowvar=False)
    assert frechet_distance(a.mean(0), cov, a.mean(0), cov) == pytest.approx(0.0, abs=1e-8)


class _TinyFeatures(torch.nn.Module):
    """A stand-in feature extractor: the real Inception is a user-supplied file this test cannot ship."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.conv = torch.nn.Conv2d(3, 8, 5, stride=4)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.conv(x / 255.0)).mean(dim=(2, 3))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_fid_from_a_user_supplied_torchscript_extractor(tmp_path):
    path = tmp_path / "features.pt"
    torch.jit.script(_TinyFeatures()).save(str(path))
    extractor = InceptionFeatures(path, size=64)
    rng = np.random.default_rng(0)
    real = rng.integers(0, 256, (6, 40, 40, 3), dtype=np.uint8)
    assert extractor(real).shape == (6, 8)
    same = FidAccumulator(extractor)
    same.update(real, real.copy())
    assert same.value() == pytest.approx(0.0, abs=1e-6)
    different = FidAccumulator(extractor)
    different.update(real, (real // 4).astype(np.uint8))
    assert different.value() > 1e-4


def test_fid_without_weights_fails_clearly(tmp_path):
    with pytest.raises(MetricsError, match="nothing is downloaded"):
        InceptionFeatures(tmp_path / "missing.pt")
    not_script = tmp_path / "state.pt"
    torch.save({"weight": torch.zeros(2)}, not_script)
    with pytest.raises(MetricsError, match="TorchScript"):
        InceptionFeatures(not_script)


def test_psnr_helpers_are_consistent():
    assert math.isfinite(psnr(np.zeros((8, 8)), np.ones((8, 8)), data_range=1.0))


def test_seam_step_is_zero_for_the_truth_and_the_offset_of_a_completion_that_jumps_at_the_circle():
    ys, xs = np.mgrid[0:128, 0:128]
    reference = np.stack([xs, ys, xs + ys], -1).astype(np.float64) / 2 + 40  # a smooth ramp: no edge at the circle
    reference = np.rint(reference).astype(np.uint8)
    blind = (xs - 64) ** 2 + (ys - 64) ** 2 > 40**2
    assert seam_step(reference, reference, blind) == pytest.approx(0.0)
    jumped = np.where(blind[..., None], reference.astype(np.int16) + 20, reference).astype(np.uint8)
    assert seam_step(reference, jumped, blind) == pytest.approx(20 * math.sqrt(3), abs=1.5)
    # only pixels with ground truth are measured: none here, so no value
    assert seam_step(reference, jumped, blind, truth=np.zeros_like(blind)) is None
