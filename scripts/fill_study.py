"""Fill alternatives studied on the calibration sets only (issue 21): what the served fill could be instead.

    .venv/bin/python scripts/fill_study.py data/photo-calib:calib data/synthstreet-bf:calib:80

Prints, per set, the mean blind-area PSNR (dB, frames with ground truth only, as ``fishdreamer evaluate``
averages it) of the served fill (Navier-Stokes at long side 320 px, then the distance blur of
``model.blend``) for each smoothing k; the per-frame oracle k (the headroom of any per-frame choice);
a self-supervised per-frame pick (blind a band of the observed disc, score each k there); the mean of
the Navier-Stokes and Telea fills; and a two-scale fill (the served fill, then a band of b px next to the
observed area re-filled by Navier-Stokes at full resolution between the rim's detail and the served fill
beyond), with its CPU time. Never run it on an evaluation set: it exists to choose.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.blend import DEFAULT_FILL_LONG_SIDE, INPAINT_RADIUS, distance_blur, frame_fill, load_policy, reduced_frame
from model.data.dataset import load_sample
from model.evaluate import _samples, ground_truth_mask
from model.weights import EMBEDDED_DEFAULT

KS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
BANDS = (0.1, 0.2, 0.3)  # probe band width as a fraction of the observed disc's radius
DETAIL_BANDS = (0, 4, 8, 16, 32)  # px at full resolution re-filled beside the observed area


def smoothed(filled: np.ndarray, hole: np.ndarray, k: float) -> np.ndarray:
    filled = filled.astype(np.float32)
    return distance_blur(filled, k * cv2.distanceTransform(hole, cv2.DIST_L2, 5)) if k else filled


def psnr(image: np.ndarray, scored: np.ndarray, filled: np.ndarray) -> float:
    error = ((image[scored].astype(np.float64) - filled[scored]) ** 2).mean()
    return 10 * np.log10(255**2 / max(error, 1e-9))


def psnr_blind(image: np.ndarray, scored: np.ndarray, small_fill: np.ndarray) -> float:
    height, width = scored.shape
    fill = cv2.resize(np.clip(np.rint(small_fill), 0, 255).astype(np.uint8), (width, height), cv2.INTER_LINEAR)
    return psnr(image, scored, fill)


def two_scale(frame: np.ndarray, blind: np.ndarray, long_side: int, k: float) -> tuple[list[float], list[np.ndarray]]:
    """The served fill, then each of DETAIL_BANDS px beside the observed area re-filled at full resolution:
    the fills and their CPU s (the served fill's time counted in each)."""
    began = time.process_time()
    served = frame_fill(frame, blind, long_side, k)
    base = time.process_time() - began
    distance = cv2.distanceTransform(blind.astype(np.uint8), cv2.DIST_L2, 5)
    cpu, fills = [], []
    for band in DETAIL_BANDS:
        began = time.process_time()
        near = ((distance > 0) & (distance <= band)).astype(np.uint8) * 255
        fills.append(cv2.inpaint(served, near, INPAINT_RADIUS, cv2.INPAINT_NS) if band else served)
        cpu.append(base + (time.process_time() - began if band else 0.0))
    return cpu, fills


def probe_pick(small: np.ndarray, hole: np.ndarray, band_fraction: float) -> int:
    """Index into KS of the k whose fill best predicts a band of the observed disc that is blinded on purpose."""
    kept = (hole == 0).astype(np.uint8)
    depth = cv2.distanceTransform(kept, cv2.DIST_L2, 5)
    band = (kept > 0) & (depth <= band_fraction * np.sqrt(kept.sum() / np.pi))
    probe = ((hole > 0) | band).astype(np.uint8) * 255
    filled = cv2.inpaint(small, probe, INPAINT_RADIUS, cv2.INPAINT_NS)
    truth = small[band].astype(np.float32)
    return int(np.argmin([((smoothed(filled, probe, k)[band] - truth) ** 2).mean() for k in KS]))


def study(data: Path, split: str, limit: int | None, long_side: int, served_k: float) -> None:
    started = time.perf_counter()
    ns_rows, mean_rows, picks = [], [], {band: [] for band in BANDS}
    detail_rows, detail_cpu = [], np.zeros(len(DETAIL_BANDS))
    samples = _samples(data, split, limit)
    for sample in samples:
        image, label, blind = load_sample(sample)
        blind = blind.astype(bool)
        truth = ground_truth_mask(image, label)
        scored = blind & (truth if truth is not None else True)
        frame = np.where(blind[..., None], 0, image).astype(np.uint8)
        small, hole, _ = reduced_frame(frame, blind, long_side)
        ns = cv2.inpaint(small, hole, INPAINT_RADIUS, cv2.INPAINT_NS)
        telea = cv2.inpaint(small, hole, INPAINT_RADIUS, cv2.INPAINT_TELEA)
        both = ((ns.astype(np.float32) + telea) / 2).astype(np.float32)
        ns_rows.append([psnr_blind(image, scored, smoothed(ns, hole, k)) for k in KS])
        mean_rows.append([psnr_blind(image, scored, smoothed(both, hole, k)) for k in KS])
        for band in BANDS:
            picks[band].append(probe_pick(small, hole, band))
        cpu, fills = two_scale(frame, blind, long_side, served_k)
        detail_cpu += cpu
        detail_rows.append([psnr(image, scored, filled) for filled in fills])
    ns_rows, mean_rows = np.array(ns_rows), np.array(mean_rows)
    print(f"## {data}:{split}: {len(samples)} frames, fill at long side {long_side} px "
          f"({time.perf_counter() - started:.0f} s)\n")  # fmt: skip
    print("| fill | " + " | ".join(f"k={k:g}" for k in KS) + " |")
    print("|---|" + "---:|" * len(KS))
    for name, rows in (("Navier-Stokes", ns_rows), ("mean of NS and Telea", mean_rows)):
        print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in rows.mean(0)) + " |")
    print(f"\nper-frame oracle k (Navier-Stokes): {ns_rows.max(1).mean():.3f}")
    for band, chosen in picks.items():
        score = ns_rows[np.arange(len(ns_rows)), chosen].mean()
        counts = np.bincount(chosen, minlength=len(KS)).tolist()
        print(f"self-supervised pick, probe band {band:g} r: {score:.3f} (picks per k {counts})")
    print(f"\ntwo-scale fill (served k={served_k:g}, then b px re-filled at full resolution; CPU ms per frame)\n")
    print("| b px | " + " | ".join(f"{b}" for b in DETAIL_BANDS) + " |")
    print("|---|" + "---:|" * len(DETAIL_BANDS))
    print("| PSNR blind | " + " | ".join(f"{v:.3f}" for v in np.mean(detail_rows, 0)) + " |")
    print("| CPU ms | " + " | ".join(f"{v * 1000 / len(samples):.0f}" for v in detail_cpu) + " |")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", nargs="+", metavar="DATA:SPLIT[:LIMIT]")
    parser.add_argument("--long-side", type=int, default=DEFAULT_FILL_LONG_SIDE)
    args = parser.parse_args()
    served_k = load_policy(EMBEDDED_DEFAULT).fill_smoothing  # the embedded default's blend.json
    cv2.setNumThreads(1)  # as the service's stage threads run it, so the CPU ms are the served ones
    for spec in args.sets:
        data, split, *limit = spec.split(":")
        study(Path(data), split, int(limit[0]) if limit else None, args.long_side, served_k)


if __name__ == "__main__":
    main()
