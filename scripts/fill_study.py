"""Fill alternatives studied on the calibration sets only (issue 21): what the served fill could be instead.

    .venv/bin/python scripts/fill_study.py data/photo-calib:calib data/synthstreet-bf:calib:80

Every fill here blurs reading every pixel (``fill_blur_rim`` 0, the served fill until dfba8db).

Prints, per set, the mean blind-area PSNR (dB, frames with ground truth only, as ``fishdreamer evaluate``
averages it) of the served fill (Navier-Stokes at long side 320 px, then the distance blur of
``model.blend``) for each smoothing k; the per-frame oracle k (the headroom of any per-frame choice);
a self-supervised per-frame pick (blind a band of the observed disc, score each k there); the mean of
the Navier-Stokes and Telea fills; and a two-scale fill (the served fill, then a band of b px next to the
observed area re-filled by Navier-Stokes at full resolution between the rim's detail and the served fill
beyond), with its CPU time. Never run it on an evaluation set: it exists to choose.

    .venv/bin/python scripts/fill_study.py --menu data/photo-calib:calib data/synthstreet-bf:calib:80 \
        data/photo-bf:train:160

``--menu`` instead: every frame filled at each fill resolution × k of a menu, the per-frame oracle over that
menu (the headroom of choosing both per frame), and how well the rim's texture (RMS of the high-pass of the
observed band next to the blind area) predicts each frame's best k and resolution (Pearson r).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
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


def scored_frames(samples: list) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(ground truth, blind mask, blind pixels with ground truth, the frame as served: blind area black)."""
    for sample in samples:
        image, label, blind = load_sample(sample)
        blind = blind.astype(bool)
        truth = ground_truth_mask(image, label)
        scored = blind & (truth if truth is not None else True)
        yield image, blind, scored, np.where(blind[..., None], 0, image).astype(np.uint8)


def study(data: Path, split: str, limit: int | None, long_side: int, served_k: float) -> None:
    started = time.perf_counter()
    ns_rows, mean_rows, picks = [], [], {band: [] for band in BANDS}
    detail_rows, detail_cpu = [], np.zeros(len(DETAIL_BANDS))
    samples = _samples(data, split, limit)
    for image, blind, scored, frame in scored_frames(samples):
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


MENU_SIDES = (256, 320, 400, 512)  # fill long side, px (512: the frames' own size)
MENU_KS = (0.0, 0.5, 1.0, 1.5, 2.0)


def rim_texture(frame: np.ndarray, blind: np.ndarray, band: int = 16) -> float:
    """RMS of the grey high-pass (σ 2 px) over the observed pixels 2–``band`` px from the blind area."""
    grey = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY).astype(np.float32)
    depth = cv2.distanceTransform((~blind).astype(np.uint8), cv2.DIST_L2, 5)
    rim = (depth > 2) & (depth <= band)
    high = grey - cv2.GaussianBlur(grey, (0, 0), 2.0)
    return float(np.sqrt((high[rim] ** 2).mean()))


def menu_study(data: Path, split: str, limit: int | None, served: tuple[int, float]) -> None:
    started = time.perf_counter()
    rows, textures = [], []
    samples = _samples(data, split, limit)
    for image, blind, scored, frame in scored_frames(samples):
        row = []
        for side in MENU_SIDES:
            small, hole, _ = reduced_frame(frame, blind, side)
            ns = cv2.inpaint(small, hole, INPAINT_RADIUS, cv2.INPAINT_NS)
            row += [psnr_blind(image, scored, smoothed(ns, hole, k)) for k in MENU_KS]
        rows.append(row)
        textures.append(rim_texture(frame, blind))
    rows, textures = np.array(rows), np.array(textures)
    print(f"## {data}:{split}: {len(samples)} frames, fill resolution × k ({time.perf_counter() - started:.0f} s)\n")
    print("| long side | " + " | ".join(f"k={k:g}" for k in MENU_KS) + " |")
    print("|---|" + "---:|" * len(MENU_KS))
    means = rows.mean(0).reshape(len(MENU_SIDES), len(MENU_KS))
    for side, values in zip(MENU_SIDES, means, strict=True):
        print(f"| {side} | " + " | ".join(f"{v:.3f}" for v in values) + " |")
    best = rows.argmax(1)
    best_k, best_side = np.take(MENU_KS, best % len(MENU_KS)), np.take(MENU_SIDES, best // len(MENU_KS))
    served_index = MENU_SIDES.index(served[0]) * len(MENU_KS) + MENU_KS.index(served[1])
    print(f"\nper-frame oracle over the menu: {rows.max(1).mean():.3f}; served ({served[0]} px, k={served[1]:g}): "
          f"{rows[:, served_index].mean():.3f}")  # fmt: skip
    low, high = np.percentile(textures, [10, 90])
    print(f"rim texture (RMS high-pass, grey levels) {low:.1f}–{high:.1f} (10th–90th percentile); "
          f"Pearson r with the best k {np.corrcoef(textures, best_k)[0, 1]:.2f}, "
          f"with the best long side {np.corrcoef(textures, best_side)[0, 1]:.2f}\n")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", nargs="+", metavar="DATA:SPLIT[:LIMIT]")
    parser.add_argument("--long-side", type=int, default=DEFAULT_FILL_LONG_SIDE)
    parser.add_argument("--menu", action="store_true", help="the fill resolution × k menu and the rim-texture test")
    args = parser.parse_args()
    policy = load_policy(EMBEDDED_DEFAULT)  # the embedded default's blend.json
    cv2.setNumThreads(1)  # as the service's stage threads run it, so the CPU ms are the served ones
    for spec in args.sets:
        data, split, *limit = spec.split(":")
        limit = int(limit[0]) if limit else None
        if args.menu:
            menu_study(Path(data), split, limit, (policy.fill_long_side, policy.fill_smoothing))
        else:
            study(Path(data), split, limit, args.long_side, policy.fill_smoothing)


if __name__ == "__main__":
    main()
