"""A stacked classical fill, fitted on training frames and scored on the calibration sets (issue 21).

    fishdreamer photo-set data/photo-bf --variants 6
    fishdreamer synthstreet-bf data/ss-train --train 200 --val 0 --calib 0
    .venv/bin/python scripts/stacked_fill_study.py --fit data/photo-bf:train data/ss-train:train:120 \
        --score data/photo-calib:calib data/synthstreet-bf:calib

The served fill is one choice (Navier-Stokes, then the distance blur of k = 1.5). This study asks what a
least-squares mix of several classical fills gains. The mix is linear, with weights per distance bin
(distance from the observed area / the observed disc's equivalent radius).

1. At the fill's resolution (long side 320), the stack mixes five images: Navier-Stokes and Telea, each
   plain and blurred as served, and the mean colour of the observed rim. The weights are fitted on the
   ``--fit`` frames' ground truth, area-reduced to that resolution.
2. At full resolution, a band of 8 px beside the observed area is re-filled by Navier-Stokes, with the
   upsampled stack as its outer boundary. A gain per band bin, fitted the same way, scales that correction.

It prints the weights, then per ``--score`` set the mean blind-area PSNR (as ``fishdreamer evaluate``
averages it) of the served fill (the embedded default's ``blend.json``, rim blur included), the stack and
the stack with its band, and the CPU ms of each. The stack's blurred images read every pixel (no rim blur).
``--held-out`` scores evaluation sets the same way. It is for reporting a variant after it was chosen or
dropped on the sets above; never choose with it.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fill_study import psnr, scored_frames

from model.blend import INPAINT_RADIUS, distance_blur, frame_fill, load_policy, reduced_frame
from model.evaluate import _samples
from model.weights import EMBEDDED_DEFAULT

DISTANCE_BINS = (0.0, 0.015, 0.03, 0.05, 0.08, 0.12, 0.2, 0.3, 0.45, np.inf)  # × the observed disc's radius
BAND_BINS = (0.0, 1.5, 3.0, 5.0, 8.0)  # px at full resolution
FEATURES = ("Navier-Stokes", "Telea", "Navier-Stokes blurred", "Telea blurred", "rim mean")
SERVED = FEATURES.index("Navier-Stokes blurred")  # a bin without training pixels keeps the served fill


def bin_of(values: np.ndarray, edges: tuple[float, ...]) -> np.ndarray:
    return np.clip(np.searchsorted(edges, values, "right") - 1, 0, len(edges) - 2)


def low_features(frame: np.ndarray, blind: np.ndarray, long_side: int, k: float):
    """[h, w, 3, F] fills at fill resolution, each pixel's distance bin, the hole, and the reduced frame."""
    small, hole, _ = reduced_frame(frame, blind, long_side)
    ns = cv2.inpaint(small, hole, INPAINT_RADIUS, cv2.INPAINT_NS).astype(np.float32)
    telea = cv2.inpaint(small, hole, INPAINT_RADIUS, cv2.INPAINT_TELEA).astype(np.float32)
    sigma = k * cv2.distanceTransform(hole, cv2.DIST_L2, 5)
    seen = (hole == 0).astype(np.uint8)
    radius = np.sqrt(seen.sum() / np.pi)
    rim = (seen > 0) & (cv2.distanceTransform(seen, cv2.DIST_L2, 5) <= 0.15 * radius)
    rim_mean = np.broadcast_to(small[rim].mean(axis=0).astype(np.float32), ns.shape)
    stack = np.stack([ns, telea, distance_blur(ns, sigma), distance_blur(telea, sigma), rim_mean], -1)
    relative = cv2.distanceTransform(hole, cv2.DIST_L2, 5) / radius
    return stack, bin_of(relative, DISTANCE_BINS), hole > 0, small


def truth_at(image: np.ndarray, scored_or_all: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The ground truth area-reduced to ``size`` (w, h), and where a reduced pixel is all ground truth."""
    weight = cv2.resize(scored_or_all.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    known = np.where(scored_or_all[..., None], image, 0).astype(np.float32)
    colour = cv2.resize(known, size, interpolation=cv2.INTER_AREA)
    return colour / np.maximum(weight, 1e-6)[..., None], weight > 0.999


def coarse(frame: np.ndarray, blind: np.ndarray, parts, weights: np.ndarray) -> np.ndarray:
    stack, bins, hole, small = parts
    mixed = np.where(hole[..., None], np.clip(np.einsum("hwcf,hwf->hwc", stack, weights[bins]), 0, 255), small)
    height, width = blind.shape
    up = cv2.resize(mixed.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR)
    return np.where(blind[..., None], np.clip(np.rint(up), 0, 255), frame).astype(np.uint8)


def band_correction(base: np.ndarray, blind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution Navier-Stokes minus ``base`` in the band, and each pixel's distance (px)."""
    distance = cv2.distanceTransform(blind.astype(np.uint8), cv2.DIST_L2, 5)
    band = blind & (distance <= BAND_BINS[-1])
    refilled = cv2.inpaint(base, band.astype(np.uint8) * 255, INPAINT_RADIUS, cv2.INPAINT_NS).astype(np.float32)
    return np.where(band[..., None], refilled - base, 0).astype(np.float32), distance


def frames(specs: list[str]) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    for spec in specs:
        data, split, *limit = spec.split(":")
        yield from scored_frames(_samples(Path(data), split, int(limit[0]) if limit else None))


def fit_stack(specs: list[str], long_side: int, k: float) -> np.ndarray:
    bins, features = len(DISTANCE_BINS) - 1, len(FEATURES)
    gram, moment = np.zeros((bins, features, features)), np.zeros((bins, features))
    for image, blind, scored, frame in frames(specs):
        stack, cell, hole, small = low_features(frame, blind, long_side, k)
        truth, whole = truth_at(image, scored | ~blind, (small.shape[1], small.shape[0]))
        for index in range(bins):
            chosen = hole & whole & (cell == index)
            x = stack[chosen].reshape(-1, features).astype(np.float64)
            gram[index] += x.T @ x
            moment[index] += x.T @ truth[chosen].reshape(-1)
    weights = np.zeros((bins, features))
    weights[:, SERVED] = 1.0
    for index in np.flatnonzero(np.trace(gram, axis1=1, axis2=2) > 0):
        ridge = 1e-6 * np.trace(gram[index]) / features * np.eye(features)  # numerical safety only
        weights[index] = np.linalg.solve(gram[index] + ridge, moment[index])
    return weights


def fit_band(specs: list[str], long_side: int, k: float, weights: np.ndarray) -> np.ndarray:
    numerator, denominator = np.zeros(len(BAND_BINS) - 1), np.zeros(len(BAND_BINS) - 1)
    for image, blind, scored, frame in frames(specs):
        base = coarse(frame, blind, low_features(frame, blind, long_side, k), weights)
        correction, distance = band_correction(base, blind)
        cell, residual = bin_of(distance, BAND_BINS), image.astype(np.float32) - base
        for index in range(len(numerator)):
            chosen = scored & (cell == index) & (distance <= BAND_BINS[-1])
            numerator[index] += (correction[chosen] * residual[chosen]).sum()
            denominator[index] += (correction[chosen] ** 2).sum()
    return numerator / np.maximum(denominator, 1e-9)


def score(spec: str, served_fill: tuple[int, float, int], weights: np.ndarray, gains: np.ndarray) -> None:
    long_side, k, _ = served_fill
    rows, cpu = [], np.zeros(3)
    for image, blind, scored, frame in frames([spec]):
        began = time.process_time()
        served = frame_fill(frame, blind, *served_fill)
        served_cpu = time.process_time() - began
        began = time.process_time()
        base = coarse(frame, blind, low_features(frame, blind, long_side, k), weights)
        stack_cpu = time.process_time() - began
        correction, distance = band_correction(base, blind)
        gain = np.where(distance <= BAND_BINS[-1], gains[bin_of(distance, BAND_BINS)], 0).astype(np.float32)
        banded = np.clip(np.rint(base + gain[..., None] * correction), 0, 255).astype(np.uint8)
        cpu += (served_cpu, stack_cpu, time.process_time() - began + stack_cpu)
        rows.append([psnr(image, scored, fill) for fill in (served, base, banded)])
    means, per_frame = np.mean(rows, 0), cpu * 1000 / len(rows)
    cells = [f"{mean:.3f} ({ms:.0f} ms)" for mean, ms in zip(means, per_frame, strict=True)]
    print(f"| {spec} ({len(rows)}) | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fit", nargs="+", required=True, metavar="DATA:SPLIT[:LIMIT]", help="training frames")
    parser.add_argument("--score", nargs="+", required=True, metavar="DATA:SPLIT[:LIMIT]", help="calibration sets")
    parser.add_argument("--held-out", nargs="*", default=[], metavar="DATA:SPLIT", help="report only; never choose")
    args = parser.parse_args()
    policy = load_policy(EMBEDDED_DEFAULT)
    cv2.setNumThreads(1)  # as the service's stage threads run it, so the CPU ms are the served ones
    long_side, k = policy.fill_long_side, policy.fill_smoothing
    weights = fit_stack(args.fit, long_side, k)
    gains = fit_band(args.fit, long_side, k, weights)
    np.set_printoptions(precision=3, suppress=True)
    print(f"## stack weights per distance bin (rows {DISTANCE_BINS[1:]} × r), columns {FEATURES}\n{weights}")
    print(f"band gains per bin {BAND_BINS[1:]} px: {gains}\n")
    print("| set (frames) | served fill | stack | stack + band |\n|---|---:|---:|---:|")
    for spec in itertools.chain(args.score, args.held_out):
        score(spec, policy.fill_settings(), weights, gains)


if __name__ == "__main__":
    main()
