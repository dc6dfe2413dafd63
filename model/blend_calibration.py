"""Calibrate a blend table (``model.blend``): the model's least-squares share per confidence × radius cell.

For every blind pixel inside the canvas of every calibration frame, with g the ground truth, m the
model's image and f the classical fill (all three channels), each cell accumulates
Σ(g − f)(m − f) and Σ(m − f)²; the cell's weight is their ratio clipped to [0, 1] — the w that
minimises the squared error of f + w·(m − f) over the cell's pixels. Each calibration set's sums are
normalised by its own pixel count before they are added, so a large synthetic set does not outvote a
small set of photographs. Cells with fewer than ``MIN_PIXELS`` pixels get w = 0 (the fill).

Calibrate only on data no evaluation uses (``fishdreamer photo-set`` and SynthStreet-BF *train*);
``fishdreamer calibrate-blend`` writes ``blend.json`` beside the weights.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from model.blend import BlendPolicy, cell_index, frame_fill, normalised_radius
from model.evaluate import RecordedCircle, _circle, _is_inscribed, _samples, recorded_circles

MIN_PIXELS = 2000


def _sums(predictor, data: Path, split: str, limit: int | None, progress: bool) -> tuple[np.ndarray, ...]:
    from PIL import Image

    policy = predictor.blend.with_mode("model")
    shape = (len(policy.confidence_edges) - 1, len(policy.radius_edges))
    numerator, denominator, pixels = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    samples = _samples(data, split, limit)
    circles, recorded = recorded_circles(Path(data)), RecordedCircle(Path(data))
    saved = predictor.blend
    predictor.blend = policy
    try:
        for sample in tqdm(samples, desc=f"calibrate {Path(data).name}", unit="sample", disable=not progress):
            from model.data.dataset import load_sample

            image, _, blind = load_sample(sample)
            observed = np.where(blind[..., None], 0, image).astype(np.uint8)
            circle = _circle(circles, split, sample, blind, recorded)
            if image.shape[0] == image.shape[1] and _is_inscribed(circle, image.shape[0]):
                frame = predictor.prepare_square(observed, blind.astype(np.uint8))
            else:
                frame = predictor.prepare(Image.fromarray(observed), circle)
            completion = predictor.complete([frame])[0]
            fill = frame_fill(observed, completion.blind_mask, policy.fill_long_side).astype(np.float64)
            inside = (completion.confidence > 0) & completion.blind_mask.astype(bool)  # canvas ∩ blind
            ys, xs = np.nonzero(inside)
            c = frame.geometry.fov_circle
            rho = normalised_radius(blind.shape, c.cx, c.cy, c.r, (0, 0, blind.shape[1], blind.shape[0]))[ys, xs]
            conf_cell, radius_cell = cell_index(policy, completion.confidence[ys, xs], rho)
            g, m, f = (
                image[ys, xs].astype(np.float64),
                completion.completed_image[ys, xs].astype(np.float64),
                fill[ys, xs],
            )
            flat = conf_cell * shape[1] + radius_cell
            numerator += np.bincount(flat, ((g - f) * (m - f)).sum(1), shape[0] * shape[1]).reshape(shape)
            denominator += np.bincount(flat, ((m - f) ** 2).sum(1), shape[0] * shape[1]).reshape(shape)
            pixels += np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape)
    finally:
        predictor.blend = saved
    return numerator, denominator, pixels


def calibrate(
    predictor, sets: list[tuple[Path, str]], limit: int | None = None, progress: bool = True, deblock: bool = True
) -> BlendPolicy:
    """A calibrated ``BlendPolicy`` (mode blend) from ``[(derived set, split), …]``, measured with the model
    image ``deblock``-ed as it will be served."""
    started = time.perf_counter()
    base = replace(predictor.blend, deblock=deblock)
    saved, predictor.blend = predictor.blend, base
    shape = (len(base.confidence_edges) - 1, len(base.radius_edges))
    numerator, denominator, pixels = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    per_set = []
    for data, split in sets:
        n, d, p = _sums(predictor, Path(data), split, limit, progress)
        total = max(p.sum(), 1.0)
        numerator, denominator, pixels = numerator + n / total, denominator + d / total, pixels + p
        per_set.append({"data": str(data), "split": split, "pixels": int(p.sum()),
                        "weights": np.clip(n / np.maximum(d, 1e-12), 0, 1).round(3).tolist()})  # fmt: skip
    predictor.blend = saved
    weights = np.where(pixels >= MIN_PIXELS, np.clip(numerator / np.maximum(denominator, 1e-12), 0.0, 1.0), 0.0)
    provenance = {
        "calibrated_on": per_set, "limit": limit, "min_pixels": MIN_PIXELS,
        "cell_pixels": pixels.astype(int).tolist(), "weights_sha256": predictor.spec.weights_sha256,
        "seconds": round(time.perf_counter() - started, 1),
    }  # fmt: skip
    return BlendPolicy(
        mode="blend", fill_long_side=base.fill_long_side, confidence_edges=base.confidence_edges,
        radius_edges=base.radius_edges, weights=tuple(tuple(round(float(v), 4) for v in row) for row in weights),
        deblock=base.deblock, provenance=provenance,
    )  # fmt: skip
