"""Fisheye semantic completion metrics: PSNR, SSIM (whole frame and blind area), CIEDE2000 colour
error (blind area), mIoU (whole frame, in-FoV, beyond-FoV) with per-class IoU, and FID from a
user-supplied Inception.

Conventions (each follows the reference implementation the tests compare against):
- PSNR is scikit-image's ``10·log10(R² / MSE)`` over all pixels and channels; the blind-area PSNR
  takes the MSE over the blind pixels only. A per-image PSNR is capped at ``PSNR_CAP`` dB so a
  perfect image keeps dataset means finite.
- SSIM is scikit-image's default (7×7 uniform window, sample covariance, K1 = 0.01, K2 = 0.03,
  per channel, border of 3 px excluded from the mean). The blind-area SSIM averages the same SSIM
  map (mean over channels) over the blind pixels that are not in that border.
- CIEDE2000 (ΔE00): scikit-image's ``deltaE_ciede2000`` between the CIELAB values (``rgb2lab``,
  sRGB, D65) of reference and completion, averaged over the blind pixels of an image; the data-set
  value is the mean over images, like PSNR. About 2.3 is a just-noticeable difference.
- Seam step: the mean RGB distance between each blind pixel within ``SEAM_BAND`` px of the observed
  area and its nearest observed pixel, in the completion minus the same in the reference (0: the
  completion crosses the FoV boundary as smoothly as the scene does; > 0: a visible edge at the circle).
- mIoU: a 19-class confusion matrix accumulated over the data set; ground truth 255 is ignored, a
  prediction outside 0..18 (void) counts as wrong. IoU = TP / (TP + FP + FN); the mean is over
  classes whose union is non-empty (absent-and-never-predicted classes are not averaged in).
- FID: Fréchet distance between Gaussian fits of Inception features of the complete ground-truth
  images and the completed predictions. Nothing is downloaded; without a weights file FID is not
  computed. Values from a feature extractor other than the TF-Inception port used by papers are not
  comparable with published FIDs.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import cv2
import numpy as np

from model.errors import FishDreamerError
from model.labels import CLASS_NAMES, NUM_CLASSES

PSNR_CAP = 100.0
SEAM_BAND = 2.0  # px beyond the observed area whose step to their nearest observed pixel is measured
SSIM_WINDOW = 7
_K1, _K2 = 0.01, 0.03


class MetricsError(FishDreamerError, ValueError):
    """Inputs a metric cannot use (shapes differ, empty region) or a missing metric resource."""


def _as_float(image: np.ndarray) -> np.ndarray:
    return np.asarray(image, dtype=np.float64)


def _check_pair(reference: np.ndarray, prediction: np.ndarray) -> None:
    if reference.shape != prediction.shape:
        raise MetricsError(f"reference is {reference.shape} but prediction is {prediction.shape}")


def _region(mask: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray | None:
    if mask is None:
        return None
    mask = np.asarray(mask).astype(bool)
    if mask.shape != shape[:2]:
        raise MetricsError(f"mask is {mask.shape} but the image is {shape[:2]}")
    return mask


def psnr(
    reference: np.ndarray, prediction: np.ndarray, mask: np.ndarray | None = None, data_range: float = 255.0
) -> float:
    """PSNR in dB of [H, W] or [H, W, C] images, over ``mask`` (bool [H, W]) when given."""
    _check_pair(reference, prediction)
    region = _region(mask, reference.shape)
    error = (_as_float(reference) - _as_float(prediction)) ** 2
    if region is not None:
        if not region.any():
            raise MetricsError("the PSNR region is empty")
        error = error[region]
    return psnr_from_mse(float(error.mean()), data_range)


def psnr_from_mse(mse: float, data_range: float = 255.0) -> float:
    if mse <= data_range**2 * 10 ** (-PSNR_CAP / 10):
        return PSNR_CAP
    return 10.0 * math.log10(data_range**2 / mse)


def ciede2000(reference: np.ndarray, prediction: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean CIEDE2000 colour difference of RGB uint8 [H, W, 3] images, over ``mask`` when given."""
    from skimage.color import deltaE_ciede2000, rgb2lab

    _check_pair(reference, prediction)
    if reference.ndim != 3 or reference.shape[2] != 3:
        raise MetricsError(f"CIEDE2000 needs RGB images [H, W, 3], got {reference.shape}")
    region = _region(mask, reference.shape)
    if region is not None:
        if not region.any():
            raise MetricsError("the CIEDE2000 region is empty")
        reference, prediction = reference[region][None], prediction[region][None]  # [1, N, 3]: only those pixels
    lab_reference = rgb2lab(np.asarray(reference, dtype=np.uint8))
    lab_prediction = rgb2lab(np.asarray(prediction, dtype=np.uint8))
    return float(deltaE_ciede2000(lab_reference, lab_prediction).mean())


def ssim_map(reference: np.ndarray, prediction: np.ndarray, data_range: float = 255.0) -> np.ndarray:
    """Per-pixel SSIM [H, W], averaged over channels (scikit-image's computation, uniform window)."""
    _check_pair(reference, prediction)
    x, y = _as_float(reference), _as_float(prediction)
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    if min(x.shape[:2]) < SSIM_WINDOW:
        raise MetricsError(f"SSIM needs images of at least {SSIM_WINDOW}×{SSIM_WINDOW} px")
    window = (SSIM_WINDOW, SSIM_WINDOW)
    n = SSIM_WINDOW * SSIM_WINDOW
    cov_norm = n / (n - 1.0)
    c1, c2 = (_K1 * data_range) ** 2, (_K2 * data_range) ** 2
    maps = []
    for channel in range(x.shape[2]):
        a, b = np.ascontiguousarray(x[..., channel]), np.ascontiguousarray(y[..., channel])

        def mean(values: np.ndarray) -> np.ndarray:
            return cv2.boxFilter(values, cv2.CV_64F, window, normalize=True, borderType=cv2.BORDER_REFLECT)

        ux, uy = mean(a), mean(b)
        vx = cov_norm * (mean(a * a) - ux * ux)
        vy = cov_norm * (mean(b * b) - uy * uy)
        vxy = cov_norm * (mean(a * b) - ux * uy)
        numerator = (2 * ux * uy + c1) * (2 * vxy + c2)
        denominator = (ux * ux + uy * uy + c1) * (vx + vy + c2)
        maps.append(numerator / denominator)
    return np.mean(maps, axis=0)


def ssim(
    reference: np.ndarray, prediction: np.ndarray, mask: np.ndarray | None = None, data_range: float = 255.0
) -> float:
    """Mean SSIM, over ``mask`` (bool [H, W]) when given; the 3 px border is excluded as in scikit-image."""
    region = _region(mask, reference.shape)
    return mean_ssim(ssim_map(reference, prediction, data_range), region)


def mean_ssim(values: np.ndarray, region: np.ndarray | None = None) -> float:
    """Average an SSIM map over its interior (the window's half-width border excluded) ∩ ``region``."""
    pad = (SSIM_WINDOW - 1) // 2
    interior = np.zeros(values.shape, dtype=bool)
    interior[pad:-pad, pad:-pad] = True
    if region is not None:
        interior &= region
        if not interior.any():
            raise MetricsError("the SSIM region is empty")
    return float(values[interior].mean())


class ConfusionMatrix:
    """Accumulates a [19, 20] matrix: rows ground-truth trainIds, columns predictions (19 = void/other)."""

    def __init__(self, num_classes: int = NUM_CLASSES) -> None:
        self.num_classes = num_classes
        self.matrix = np.zeros((num_classes, num_classes + 1), dtype=np.int64)

    def update(self, label: np.ndarray, prediction: np.ndarray, region: np.ndarray | None = None) -> None:
        """Add one label map pair (uint8/int [H, W]); ``region`` (bool [H, W]) restricts the pixels."""
        label, prediction = np.asarray(label), np.asarray(prediction)
        _check_pair(label, prediction)
        valid = label < self.num_classes
        if region is not None:
            valid &= _region(region, label.shape)  # type: ignore[arg-type]
        gt = label[valid].astype(np.int64)
        pred = prediction[valid].astype(np.int64)
        pred = np.where((pred >= 0) & (pred < self.num_classes), pred, self.num_classes)
        width = self.num_classes + 1
        self.matrix += np.bincount(gt * width + pred, minlength=self.num_classes * width).reshape(
            self.num_classes, width
        )

    def merge(self, other: ConfusionMatrix) -> None:
        self.matrix += other.matrix

    def iou(self) -> np.ndarray:
        """Per-class IoU [19]; NaN where the class neither occurs nor is predicted."""
        tp = np.diag(self.matrix[:, : self.num_classes]).astype(np.float64)
        gt_total = self.matrix.sum(axis=1)
        predicted_total = self.matrix[:, : self.num_classes].sum(axis=0)
        union = gt_total + predicted_total - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(union > 0, tp / np.maximum(union, 1), np.nan)

    def miou(self) -> float:
        values = self.iou()
        return float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")

    def pixel_accuracy(self) -> float:
        total = self.matrix.sum()
        return float(np.trace(self.matrix[:, : self.num_classes]) / total) if total else float("nan")

    def per_class(self) -> dict[str, float | None]:
        return {
            name: (None if math.isnan(value) else float(value))
            for name, value in zip(CLASS_NAMES[: self.num_classes], self.iou(), strict=True)
        }


def image_scores(reference: np.ndarray, completed: np.ndarray, blind_mask: np.ndarray) -> dict[str, float | None]:
    """PSNR and SSIM of one image pair over the frame and over the blind area (None where not computable)."""
    blind = _region(blind_mask, reference.shape)
    assert blind is not None
    _check_pair(reference, completed)
    error = (_as_float(reference) - _as_float(completed)) ** 2
    similarity = ssim_map(reference, completed)  # computed once for both regions
    scores: dict[str, float | None] = {
        "psnr": psnr_from_mse(float(error.mean())),
        "ssim": mean_ssim(similarity),
        "psnr_blind": None,
        "ssim_blind": None,
    }
    if blind.any():
        scores["psnr_blind"] = psnr_from_mse(float(error[blind].mean()))
        with contextlib.suppress(MetricsError):  # the blind area lies entirely in the SSIM border
            scores["ssim_blind"] = mean_ssim(similarity, blind)
    return scores


def seam_step(
    reference: np.ndarray, completed: np.ndarray, blind_mask: np.ndarray, truth: np.ndarray | None = None
) -> float | None:
    """Completion's mean step across the FoV boundary minus the reference's (see the module docstring); only
    blind pixels with ground truth (``truth``, default all) are measured."""
    blind = np.asarray(blind_mask, dtype=bool)
    if not blind.any() or blind.all():
        return None
    # distance of every pixel to the nearest observed one, and which observed pixel that is
    distance, labels = cv2.distanceTransformWithLabels(
        blind.astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    band = blind & (distance <= SEAM_BAND) & (truth if truth is not None else True)
    if not band.any():
        return None
    observed_flat = np.flatnonzero(~blind)
    lookup = np.zeros(int(labels.max()) + 1, dtype=np.intp)
    lookup[labels.ravel()[observed_flat]] = observed_flat
    nearest = lookup[labels[band]]

    def step(image: np.ndarray) -> float:
        flat = image.reshape(-1, image.shape[-1]).astype(np.float64)
        return float(np.linalg.norm(flat[np.flatnonzero(band)] - flat[nearest], axis=1).mean())

    return step(completed) - step(reference)


def fov_confusions(
    label: np.ndarray, prediction: np.ndarray, blind_mask: np.ndarray
) -> tuple[ConfusionMatrix, ConfusionMatrix]:
    """Confusion matrices (in-FoV, beyond-FoV) of one label pair; the whole frame is their sum."""
    in_fov, beyond_fov = ConfusionMatrix(), ConfusionMatrix()
    blind = np.asarray(blind_mask, dtype=bool)
    in_fov.update(label, prediction, ~blind)
    beyond_fov.update(label, prediction, blind)
    return in_fov, beyond_fov


def combined(*parts: ConfusionMatrix) -> ConfusionMatrix:
    """One matrix holding the counts of all ``parts`` (e.g. the whole frame from its two regions)."""
    total = ConfusionMatrix(parts[0].num_classes)
    for part in parts:
        total.merge(part)
    return total


class CompletionMeter:
    """Accumulates every metric of the evaluation over a data set, one sample at a time."""

    def __init__(self, feature_distance: bool = False) -> None:
        self.in_fov, self.beyond_fov = ConfusionMatrix(), ConfusionMatrix()
        self.feature_distance = feature_distance  # opt-in: a pretrained network's forward pass per sample
        self.image_scores: dict[str, list[float]] = {
            "psnr": [], "ssim": [], "psnr_blind": [], "ssim_blind": [], "ciede2000_blind": [], "seam_step": [],
            "feature_distance_blind": [],
        }  # fmt: skip

    @property
    def whole(self) -> ConfusionMatrix:
        return combined(self.in_fov, self.beyond_fov)  # the two regions split the frame exactly

    def update(
        self,
        reference_image: np.ndarray,
        completed_image: np.ndarray,
        label: np.ndarray | None,
        predicted_label: np.ndarray | None,
        blind_mask: np.ndarray,
        truth: np.ndarray | None = None,
    ) -> None:
        """``label`` None (an image-only sample, e.g. a real photograph): image metrics only.

        ``truth`` (bool [H, W]) marks the pixels that have ground truth: elsewhere (black and void in the
        reference, as beyond a lens' image circle) a completion is neither right nor wrong, so those pixels
        leave the blind area and take the reference's value in the whole-frame scores.
        """
        seam = seam_step(reference_image, completed_image, blind_mask, truth)  # the lens' own boundary
        if truth is not None and not truth.all():
            blind_mask = np.asarray(blind_mask, dtype=bool) & truth
            completed_image = np.where(truth[..., None], completed_image, reference_image)
        for name, value in image_scores(reference_image, completed_image, blind_mask).items():
            if value is not None:
                self.image_scores[name].append(value)
        blind = np.asarray(blind_mask, dtype=bool)
        if blind.any() and reference_image.ndim == 3 and reference_image.shape[2] == 3:
            self.image_scores["ciede2000_blind"].append(ciede2000(reference_image, completed_image, blind))
            if seam is not None:
                self.image_scores["seam_step"].append(seam)
            if self.feature_distance:
                from model.feature_distance import feature_distance

                distance = feature_distance(reference_image, completed_image, blind)
                if distance is not None:
                    self.image_scores["feature_distance_blind"].append(distance)
        if label is None or predicted_label is None:
            return
        in_fov, beyond_fov = fov_confusions(label, predicted_label, blind_mask)
        self.in_fov.merge(in_fov)
        self.beyond_fov.merge(beyond_fov)

    def summary(self) -> dict[str, object]:
        whole = self.whole

        def mean(values: list[float]) -> float | None:
            return float(np.mean(values)) if values else None

        def percent(value: float) -> float | None:
            return None if math.isnan(value) else 100.0 * value

        return {
            "count": len(self.image_scores["psnr"]),
            "psnr": mean(self.image_scores["psnr"]),
            "ssim": mean(self.image_scores["ssim"]),
            "psnr_blind": mean(self.image_scores["psnr_blind"]),
            "ssim_blind": mean(self.image_scores["ssim_blind"]),
            "ciede2000_blind": mean(self.image_scores["ciede2000_blind"]),
            "seam_step": mean(self.image_scores["seam_step"]),
            "feature_distance_blind": mean(self.image_scores["feature_distance_blind"]),
            "miou": percent(whole.miou()),
            "miou_in_fov": percent(self.in_fov.miou()),
            "miou_beyond_fov": percent(self.beyond_fov.miou()),
            "pixel_accuracy": percent(whole.pixel_accuracy()),
            "per_class_iou": {
                "whole": whole.per_class(),
                "in_fov": self.in_fov.per_class(),
                "beyond_fov": self.beyond_fov.per_class(),
            },
        }


# --- FID -----------------------------------------------------------------------------------------
def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """‖μ1 − μ2‖² + tr(Σ1 + Σ2 − 2 (Σ1 Σ2)^½), with the trace of the root from a symmetric eigenproblem."""
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    sigma1, sigma2 = np.asarray(sigma1, np.float64), np.asarray(sigma2, np.float64)
    eigenvalues, eigenvectors = np.linalg.eigh((sigma1 + sigma1.T) / 2)
    root1 = (eigenvectors * np.sqrt(np.clip(eigenvalues, 0, None))) @ eigenvectors.T
    # √Σ1 Σ2 √Σ1 is symmetric PSD and has the same eigenvalues as Σ1 Σ2
    product = root1 @ sigma2 @ root1
    trace_root = float(np.sqrt(np.clip(np.linalg.eigvalsh((product + product.T) / 2), 0, None)).sum())
    diff = mu1 - mu2
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * trace_root)


class InceptionFeatures:
    """Image features from a user-supplied Inception, for FID. Nothing is downloaded.

    Accepts a TorchScript file (or a ``torch.export`` program saved as ``.pt2``), e.g. the
    ``inception-2015-12-05.pt`` feature extractor used by
    StyleGAN2-ADA / StyleGAN3 metrics (called with ``return_features=True`` on float RGB in 0..255,
    [B, 3, 299, 299]); any TorchScript module mapping such a batch to [B, D] (or [B, D, 1, 1])
    works. ``input_range`` changes the scaling ("0-255", "0-1", "-1-1") for other modules.
    """

    def __init__(self, path: str | Path, device: str = "cpu", input_range: str = "0-255", size: int = 299) -> None:

        path = Path(path)
        if not path.is_file():
            raise MetricsError(
                f"FID needs Inception weights and {path} is not a file; pass a TorchScript Inception feature "
                "extractor (e.g. inception-2015-12-05.pt) — nothing is downloaded"
            )
        if input_range not in ("0-255", "0-1", "-1-1"):
            raise MetricsError(f"input_range {input_range!r} is unknown; use 0-255, 0-1 or -1-1")
        self.module = _load_program(path, device)
        self.device, self.input_range, self.size = device, input_range, size
        self._accepts_return_features: bool | None = None

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """RGB uint8 [B, H, W, 3] → float64 features [B, D]."""
        import torch
        import torch.nn.functional as F

        batch = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().to(self.device)
        if batch.shape[-1] != self.size or batch.shape[-2] != self.size:
            batch = F.interpolate(batch, size=(self.size, self.size), mode="bilinear", align_corners=False)
        if self.input_range == "0-1":
            batch = batch / 255.0
        elif self.input_range == "-1-1":
            batch = batch / 127.5 - 1.0
        with torch.no_grad():
            features = self._forward(batch)
        if isinstance(features, (tuple, list)):
            features = features[0]
        return features.reshape(features.shape[0], -1).double().cpu().numpy()

    def _forward(self, batch):
        if self._accepts_return_features is not False:
            try:
                output = self.module(batch, return_features=True)
                self._accepts_return_features = True
                return output
            except (RuntimeError, TypeError):
                if self._accepts_return_features:
                    raise
                self._accepts_return_features = False
        return self.module(batch)


def _load_program(path: Path, device: str):
    """A TorchScript module or a torch.export program; a plain state dict has no architecture to run."""
    import warnings

    import torch

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript is how these extractors ship
            if path.suffix == ".pt2":
                return torch.export.load(str(path)).module().to(device)
            return torch.jit.load(str(path), map_location=device).eval()
    except (RuntimeError, ValueError, OSError) as exc:
        raise MetricsError(
            f"{path} is not a TorchScript module or torch.export program ({exc.__class__.__name__}); FID "
            "accepts only those (a plain state dict has no architecture to run)"
        ) from exc


class FidAccumulator:
    """Collects features of real and completed images; ``value()`` is their Fréchet distance."""

    def __init__(self, extractor: InceptionFeatures) -> None:
        self.extractor = extractor
        self.real: list[np.ndarray] = []
        self.fake: list[np.ndarray] = []

    def update(self, real_images: np.ndarray, completed_images: np.ndarray) -> None:
        """RGB uint8 [B, H, W, 3] each."""
        self.real.append(self.extractor(real_images))
        self.fake.append(self.extractor(completed_images))

    def value(self) -> float:
        real, fake = np.concatenate(self.real), np.concatenate(self.fake)
        if len(real) < 2:
            raise MetricsError("FID needs at least 2 images")
        return frechet_distance(real.mean(0), np.cov(real, rowvar=False), fake.mean(0), np.cov(fake, rowvar=False))
