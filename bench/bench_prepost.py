"""Per-request cost of the shared pre- and post-processing (no model): decode, FoV detection,
prepare_frame, finish_frame, summarize, PNG encoding, for a 1280×960 fisheye frame.

    .venv/bin/python bench/bench_prepost.py                   # sizes 256 and 512, 15 repeats
    .venv/bin/python bench/bench_prepost.py --sizes 512 --repeats 30 --cv2-threads 2

"Street" logits imitate a segmentation network (large regions, blurred boundaries); "noise"
logits (an untrained network) take the dense label path and bound the cost from above.
Prints median and best wall time per stage in ms; timings depend on machine load.
"""

from __future__ import annotations

import argparse
import io
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.fov import detect_fov_circle
from model.imageio import decode_image, encode_png
from model.labels import MODEL_NUM_CLASSES
from model.postprocess import finish_frame, summarize
from model.preprocess import prepare_frame

WIDTH, HEIGHT = 1280, 960


def fisheye_frame(cx: float, cy: float, r: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32) + 0.5
    scene = np.stack(
        [130 + 60 * np.sin(xx / 17) + 40 * np.cos(yy / 23), 110 + 50 * np.cos(xx / 11 + yy / 31),
         100 + 45 * np.sin(yy / 13)], axis=-1,
    )
    inside = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
    frame = np.where(inside[..., None], scene, 0) + rng.normal(0, 2, scene.shape)
    return np.clip(frame, 0, 255).astype(np.uint8)


def street_logits(size: int, seed: int = 0) -> np.ndarray:
    """Logits of a plausible street layout: sky, buildings, road, cars and poles, blurred."""
    rng = np.random.default_rng(seed)
    labels = np.full((size, size), 10, dtype=np.int64)  # sky
    labels[int(size * 0.3) :] = 2  # building
    labels[int(size * 0.6) :] = 0  # road
    labels[int(size * 0.55) : int(size * 0.62)] = 1  # sidewalk
    for _ in range(12):  # cars, signs, poles, people
        cls = int(rng.choice([13, 13, 5, 7, 11, 8]))
        x, y = rng.integers(0, size, 2)
        w, h = rng.integers(size // 40, size // 8, 2)
        labels[y : y + h, x : x + w] = cls
    rows, cols = np.mgrid[0:size, 0:size]
    labels[np.hypot(rows + 0.5 - size / 2, cols + 0.5 - size / 2) > size / 2] = 19  # void corners
    logits = rng.normal(0, 0.3, (MODEL_NUM_CLASSES, size, size)).astype(np.float32)
    logits[labels, rows, cols] += 4.0
    return np.stack([cv2.GaussianBlur(c, (0, 0), size / 128) for c in logits])


def noise_logits(size: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, 2, (MODEL_NUM_CLASSES, size, size)).astype(np.float32)


def measure(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    fn()  # warm-up: first-call allocations and OpenCV dispatch
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), min(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--cv2-threads", type=int, default=1, help="OpenCV worker threads (default 1)")
    args = parser.parse_args()
    cv2.setNumThreads(args.cv2_threads)

    frames = {
        "centred r=470": fisheye_frame(640, 480, 470),
        "clipped r=700": fisheye_frame(640, 480, 700, seed=2),
    }
    rows: list[tuple[str, str, float, float]] = []

    def add(case: str, stage: str, fn: Callable[[], object]) -> None:
        median, best = measure(fn, args.repeats)
        rows.append((case, stage, median, best))

    for case, rgb in frames.items():
        png = encode_png(rgb)
        jpeg_buffer = io.BytesIO()
        Image.fromarray(rgb).save(jpeg_buffer, format="JPEG", quality=90)
        jpeg = jpeg_buffer.getvalue()
        image = Image.fromarray(rgb)
        circle = detect_fov_circle(rgb)
        add(case, "decode_image PNG", lambda png=png: decode_image(png, max_pixels=16_777_216))
        add(case, "decode_image JPEG q90", lambda jpeg=jpeg: decode_image(jpeg, max_pixels=16_777_216))
        add(case, "detect_fov_circle", lambda rgb=rgb: detect_fov_circle(rgb))
        for size in args.sizes:
            add(case, f"prepare_frame S={size} (detect)", lambda image=image, size=size: prepare_frame(image, size))
            add(case, f"prepare_frame S={size} (given circle)",
                lambda image=image, size=size, circle=circle: prepare_frame(image, size, circle))
            prepared = prepare_frame(image, size, circle)
            predicted = np.random.default_rng(3).uniform(0, 1, (3, size, size)).astype(np.float32)
            for kind, logits in (("street", street_logits(size)), ("noise", noise_logits(size))):
                add(case, f"finish_frame S={size} ({kind} logits)",
                    lambda prepared=prepared, predicted=predicted, logits=logits: finish_frame(
                        prepared, predicted, logits))
            completion = finish_frame(prepared, predicted, street_logits(size))
            add(case, f"summarize S={size}", lambda completion=completion: summarize(completion))
        add(case, "encode_png completed+label+colour",
            lambda c=completion: [encode_png(a) for a in (c.completed_image, c.label_map, c.label_color)])

    width = max(len(stage) for _, stage, _, _ in rows)
    print(f"pre/post-processing, {WIDTH}×{HEIGHT} input, cv2 threads={args.cv2_threads}, "
          f"repeats={args.repeats}")
    print(f"{'case':15s} {'stage':{width}s} {'median ms':>10s} {'best ms':>8s}")
    for case, stage, median, best in rows:
        print(f"{case:15s} {stage:{width}s} {median:10.1f} {best:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
