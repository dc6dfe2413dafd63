"""Calibrate a blend table (``model.blend``): the model's least-squares share per confidence × radius cell.

For every blind pixel inside the canvas of every calibration frame, with g the ground truth, m the
model's image and f the classical fill (all three channels), each cell accumulates
Σ(g − f)(m − f) and Σ(m − f)²; the cell's weight is their ratio clipped to [0, 1] — the w that
minimises the squared error of f + w·(m − f) over the cell's pixels. Each calibration set's sums are
normalised by its own pixel count before they are added, so a large synthetic set does not outvote a
small set of photographs. Cells with fewer than ``MIN_PIXELS`` pixels get w = 0 (the fill), and the
whole table is shrunk by the factor that predicts held-out source images best (``calibrate``).

The fill's smoothing k (``model.blend``) is chosen first, from ``SMOOTHINGS`` (and, where several are
given, its resolution from the candidate long sides): the pair whose fill alone has the least mean
per-frame error in dB, 10·log10 of a frame's MSE over its blind pixels with ground truth (canvas or not),
averaged per set and then over the sets, i.e. the best mean blind-area PSNR, which is what ``evaluate``
reports (a pooled squared error lets the few worst frames choose, and chose blurrier, coarser fills than
the frames' mean PSNR favours); the table is then fit against that fill.

Calibrate only on data that no evaluation uses and, best, that was not trained on either
(``fishdreamer photo-set --calib``, SynthStreet-BF ``--calib``); ``fishdreamer calibrate-blend`` writes
``blend.json`` beside the weights.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from model.blend import DEFAULT_FILL_LONG_SIDE, SERVED_BLUR_RIM, BlendPolicy, cell_index, frame_fill, normalised_radius
from model.evaluate import RecordedCircle, _circle, _samples, prepare_sample, recorded_circles

MIN_PIXELS = 2000
SHRINKS = (0.0, 0.25, 0.5, 0.75, 1.0)  # candidate factors on the least-squares table, picked by held-out groups
SMOOTHINGS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)  # candidate fill smoothings k, picked by the fill's own error


def group_of(name: str) -> str:
    """Frames derived from one source image (``<source>-v<k>``) form one group: held out together."""
    stem, _, variant = name.rpartition("-v")
    return stem if stem and variant.isdigit() else name


def _sums(
    predictor, data: Path, split: str, limit: int | None, progress: bool, fills: tuple[tuple[int, float], ...]
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per group: [K, 4, cells] sums of (g−f)(m−f), (m−f)², (g−f)² and pixel counts over its blind canvas
    pixels, one slice per candidate fill (long side, k); and [K, 2]: the sum over frames of 10·log10 of the
    fill's MSE over every blind pixel with ground truth, and the number of such frames.

    ``predictor.blend`` is in mode model (the model alone in its canvas), as ``calibrate`` sets it.
    """
    from model.data.dataset import load_sample
    from model.evaluate import ground_truth_mask

    policy = predictor.blend
    cells = (len(policy.confidence_edges) - 1) * len(policy.radius_edges)
    groups: dict[str, np.ndarray] = {}
    fill_errors = np.zeros((len(fills), 2))
    samples = _samples(data, split, limit)
    circles, recorded = recorded_circles(Path(data)), RecordedCircle(Path(data))
    for sample in tqdm(samples, desc=f"calibrate {Path(data).name}", unit="sample", disable=not progress):
        image, label, blind = load_sample(sample)
        frame = prepare_sample(predictor, image, blind, _circle(circles, split, sample, blind, recorded))
        completion = predictor.complete([frame])[0]
        observed = np.where(blind[..., None], 0, image).astype(np.uint8)
        truth = ground_truth_mask(image, label)
        scored = completion.blind_mask.astype(bool) & (truth if truth is not None else True)
        inside = (completion.confidence > 0) & scored  # canvas ∩ blind ∩ ground truth
        ys, xs = np.nonzero(inside)
        c = frame.geometry.fov_circle
        rho = normalised_radius(blind.shape, c.cx, c.cy, c.r, (0, 0, blind.shape[1], blind.shape[0]))[ys, xs]
        conf_cell, radius_cell = cell_index(policy, completion.confidence[ys, xs], rho)
        flat = conf_cell * len(policy.radius_edges) + radius_cell
        g = image[ys, xs].astype(np.float64)
        m = completion.completed_image[ys, xs].astype(np.float64)
        per_k = []
        for index, (long_side, smoothing) in enumerate(fills):
            fill = frame_fill(observed, completion.blind_mask, long_side, smoothing, policy.fill_blur_rim)
            if scored.any():
                mse = ((image[scored].astype(np.float64) - fill[scored]) ** 2).mean()
                fill_errors[index] += (10.0 * np.log10(max(mse, 1e-9)), 1.0)
            f = fill[ys, xs].astype(np.float64)
            terms = (((g - f) * (m - f)).sum(1), ((m - f) ** 2).sum(1), ((g - f) ** 2).sum(1), np.ones(len(flat)))
            per_k.append(np.stack([np.bincount(flat, t, cells) for t in terms]))
        key = group_of(sample.name)
        groups[key] = groups.get(key, 0) + np.stack(per_k)
    return groups, fill_errors


def _weights(numerator: np.ndarray, denominator: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    return np.where(pixels >= MIN_PIXELS, np.clip(numerator / np.maximum(denominator, 1e-12), 0.0, 1.0), 0.0)


def _held_out_error(groups: list[np.ndarray], shrink: float) -> float:
    """Squared error of fill + shrink·w·(model − fill) on each group, w fit on all the other groups."""
    total = np.sum(groups, axis=0)
    error = 0.0
    for held in groups:
        rest = total - held
        w = shrink * _weights(rest[0], rest[1], rest[3])
        error += float(np.sum(held[2] - 2 * w * held[0] + w**2 * held[1]))
    return error


def calibrate(
    predictor,
    sets: list[tuple[Path, str]],
    limit: int | None = None,
    progress: bool = True,
    deblock: bool = True,
    fill_long_sides: tuple[int, ...] = (DEFAULT_FILL_LONG_SIDE,),
    smoothings: tuple[float, ...] = SMOOTHINGS,
    void_beyond_fov: bool = False,
    fill_blur_rim: int = SERVED_BLUR_RIM,
) -> BlendPolicy:
    """A calibrated ``BlendPolicy`` (mode blend) from ``[(derived set, split), …]``, measured with the model
    image ``deblock``-ed as it will be served.

    The fill's smoothing is the k of ``smoothings`` with the least mean per-frame error (dB) of the fill
    alone, averaged per set and then over the sets.
    Each set's sums are normalised by its pixel count (a large set does not outvote a small one). The
    least-squares table is then scaled by the factor of ``SHRINKS`` whose leave-one-group-out error
    (each source image held out in turn, the table fit on the others) is lowest: a model share that does not
    carry over to unseen images shrinks towards the fill. ``void_beyond_fov`` is the table's label rule (see
    ``BlendPolicy``); the table is fitted on the model's own confidence either way. ``fill_blur_rim`` is the
    fill's (``model.blend``), fixed before k is chosen. ``fill_long_sides`` are the candidate fill resolutions,
    chosen with k (default: 320 px only).
    """
    fills = tuple(itertools.product(fill_long_sides, smoothings))
    started = time.perf_counter()
    base = BlendPolicy(deblock=deblock, fill_long_side=fill_long_sides[0], fill_blur_rim=fill_blur_rim)  # no old table
    saved, predictor.blend = predictor.blend, base
    shape = (len(base.confidence_edges) - 1, len(base.radius_edges))
    found_sets: list[tuple[Path, str, dict[str, np.ndarray]]] = []
    fill_error = np.zeros(len(fills))
    try:
        for data, split in sets:
            found, errors = _sums(predictor, Path(data), split, limit, progress, fills)
            found_sets.append((Path(data), split, found))
            fill_error += errors[:, 0] / np.maximum(errors[:, 1], 1.0) / len(sets)  # each set's mean error, dB
    finally:
        predictor.blend = saved
    chosen = int(np.argmin(fill_error))
    groups: list[np.ndarray] = []
    per_set = []
    for data, split, found in found_sets:
        at_k = {key: sums[chosen] for key, sums in found.items()}
        total = np.sum(list(at_k.values()), axis=0)
        scale = np.array([1.0, 1.0, 1.0, 0.0]) / max(total[3].sum(), 1.0)
        groups += [g * scale[:, None] + np.array([0, 0, 0, 1.0])[:, None] * g for g in at_k.values()]
        per_set.append({
            "data": str(data), "split": split, "pixels": int(total[3].sum()), "groups": len(at_k),
            "weights": _weights(total[0], total[1], total[3]).reshape(shape).round(3).tolist(),
        })  # fmt: skip
    errors = {shrink: _held_out_error(groups, shrink) for shrink in SHRINKS}
    shrink = min(SHRINKS, key=lambda k: errors[k])
    total = np.sum(groups, axis=0)
    weights = (shrink * _weights(total[0], total[1], total[3])).reshape(shape)
    provenance = {
        "calibrated_on": per_set, "limit": limit, "min_pixels": MIN_PIXELS, "shrink": shrink,
        "held_out_error_by_shrink": {str(k): v for k, v in errors.items()},
        "fill_error_db": {  # mean 10·log10 MSE per frame: lower is better
            (str(k) if len(fill_long_sides) == 1 else f"{side}:{k}"): round(float(v), 4)
            for (side, k), v in zip(fills, fill_error, strict=True)
        },
        "cell_pixels": total[3].reshape(shape).astype(int).tolist(), "weights_sha256": predictor.spec.weights_sha256,
        "seconds": round(time.perf_counter() - started, 1),
    }  # fmt: skip
    return BlendPolicy(
        mode="blend", fill_long_side=fills[chosen][0], fill_smoothing=float(fills[chosen][1]),
        fill_blur_rim=fill_blur_rim,
        confidence_edges=base.confidence_edges, radius_edges=base.radius_edges,
        weights=tuple(tuple(round(float(v), 4) for v in row) for row in weights), deblock=deblock,
        void_beyond_fov=void_beyond_fov, provenance=provenance,
    )  # fmt: skip
