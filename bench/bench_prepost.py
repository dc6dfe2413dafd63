"""Per-frame CPU cost of the work around the model (no model): decode, FoV, prepare, finish, encode.

    .venv/bin/python bench/bench_prepost.py                              # 1280x960 camera frame, 256 px model
    .venv/bin/python bench/bench_prepost.py --input-size 1920x1080 --sizes 256 512 --repeats 20

The frame is a SynthStreet-BF val scene through the release's fisheye distortion (black outside the
circle), as JPEG q90 and PNG. Every stage is timed in CPU ms of the calling thread
(``time.thread_time``, best and median of --repeats), so a shared machine's load inflates it less than
wall time. Rows come in pairs where a cheaper path replaced a dearer one (reduced-scale JPEG decode vs
full, cached circle vs detection, palette PNG vs render + RGB PNG), and a last table measures the
completed image's PNG settings (zlib level × filter × strategy) against size.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.loadgen import camera_frames
from model.baselines import inpaint_opencv
from model.blend import frame_fill, load_policy
from model.encode import encode_grey_png, encode_image, encode_palette_png
from model.fov import detect_fov, detect_fov_circle
from model.frame_decode import decode_frame
from model.labels import MODEL_NUM_CLASSES, colorize
from model.postprocess import finish_frame, input_blind_mask, summarize
from model.preprocess import prepare_decoded
from model.weights import EMBEDDED_DEFAULT

MAX_PIXELS = 4096 * 4096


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


def measure(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """(median CPU ms, best CPU ms, last result) of ``fn`` in this thread, after one warm-up call."""
    result = fn()
    times = []
    for _ in range(repeats):
        start = time.thread_time()
        result = fn()
        times.append((time.thread_time() - start) * 1e3)
    return statistics.median(times), min(times), result


def png_settings_table(rgb: np.ndarray, repeats: int) -> list[tuple[str, float, int]]:
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    filters = {
        "adaptive": cv2.IMWRITE_PNG_FAST_FILTERS,
        "none": cv2.IMWRITE_PNG_FILTER_NONE,
        "sub": cv2.IMWRITE_PNG_FILTER_SUB,
        "up": cv2.IMWRITE_PNG_FILTER_UP,
        "paeth": cv2.IMWRITE_PNG_FILTER_PAETH,
    }
    strategies = {
        "rle": cv2.IMWRITE_PNG_STRATEGY_RLE,
        "huffman only": cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
        "default": cv2.IMWRITE_PNG_STRATEGY_DEFAULT,
    }
    rows = []
    for level in (0, 1, 3, 6):
        for filter_name, filter_flag in filters.items():
            for strategy_name, strategy_flag in strategies.items():
                if level == 0 and strategy_name != "rle":
                    continue  # stored: the strategy does nothing
                params = [
                    cv2.IMWRITE_PNG_COMPRESSION,
                    level,
                    cv2.IMWRITE_PNG_STRATEGY,
                    strategy_flag,
                    cv2.IMWRITE_PNG_FILTER,
                    filter_flag,
                ]
                median, _, encoded = measure(lambda params=params: cv2.imencode(".png", bgr, params)[1], repeats)
                rows.append((f"level {level}, {filter_name} filter, {strategy_name}", median, len(encoded)))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--input-size", default="1280x960")
    parser.add_argument("--sizes", type=int, nargs="+", default=[256])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--no-png-table", action="store_true", help="skip the PNG settings table")
    args = parser.parse_args()
    cv2.setNumThreads(1)  # as in the service's stage threads
    width, height = (int(v) for v in args.input_size.lower().split("x"))
    jpeg, png = camera_frames(1, width, height, "jpeg")[0], camera_frames(1, width, height, "png")[0]
    rows: list[tuple[str, float, float]] = []

    def add(stage: str, fn: Callable[[], object]) -> object:
        median, best, result = measure(fn, args.repeats)
        rows.append((stage, median, best))
        return result

    full = add("decode PNG", lambda: decode_frame(png, MAX_PIXELS))
    add("decode JPEG q90, full resolution", lambda: decode_frame(jpeg, MAX_PIXELS))
    rgb = full.rgb
    circle = add("detect_fov_circle, full resolution", lambda: detect_fov_circle(rgb))
    for size in args.sizes:
        reduced = add(
            f"decode JPEG for S={size}: reduced copy + full",
            lambda s=size: decode_frame(jpeg, MAX_PIXELS, model_size=s),
        )
        add(
            f"decode JPEG for S={size}: reduced copy only (no completed image)",
            lambda s=size: decode_frame(jpeg, MAX_PIXELS, model_size=s, full_resolution=False),
        )
        if reduced.reduced is not None:
            add(
                f"detect_fov on the 1/{reduced.reduction} copy (labels only: no full pixels)",
                lambda r=reduced: detect_fov(r.reduced, pixel_scale=r.reduction),
            )
        add(f"prepare S={size}, full-resolution canvas, given circle", lambda s=size: prepare_decoded(full, s, circle))
        add(f"prepare S={size}, reduced canvas, given circle", lambda s=size, r=reduced: prepare_decoded(r, s, circle))
        prepared = prepare_decoded(full, size, circle)
        predicted = np.random.default_rng(3).uniform(0, 1, (3, size, size)).astype(np.float32)
        for kind, logits in (("street", street_logits(size)), ("noise", noise_logits(size))):
            add(f"finish S={size} ({kind} logits)", lambda p=prepared, x=predicted, lg=logits: finish_frame(p, x, lg))
        served = load_policy(EMBEDDED_DEFAULT)  # the embedded weights' blend table, as served
        add(
            f"finish S={size} (street logits, served blend: {served.mode}, deblock {served.deblock})",
            lambda p=prepared, x=predicted, lg=street_logits(size), b=served: finish_frame(p, x, lg, b),
        )
        kept = replace(served, void_beyond_fov=True)  # the baseline in the same run: labels before the void rule
        add(
            f"  the same with void kept beyond the circle (served: void_beyond_fov {served.void_beyond_fov})",
            lambda p=prepared, x=predicted, lg=street_logits(size), b=kept: finish_frame(p, x, lg, b),
        )
        blind = input_blind_mask(prepared)
        add(
            f"  of which the classical fill (long side {served.fill_long_side}, smoothing {served.fill_smoothing:g}, "
            f"blur rim {served.fill_blur_rim} px)",
            lambda b=blind, settings=served.fill_settings(): frame_fill(full.rgb, b, *settings),
        )
        add(  # the baseline in the same run: the blur before the rim blur, reading every pixel
            f"  the same fill, its blur reading every pixel (blur rim 0; served {served.fill_blur_rim} px)",
            lambda b=blind, n=served.fill_long_side, k=served.fill_smoothing: frame_fill(full.rgb, b, n, k),
        )
        add(  # the baseline in the same run: the fill before distance smoothing existed
            f"  the same fill without smoothing (long side {served.fill_long_side})",
            lambda b=blind, n=served.fill_long_side: frame_fill(full.rgb, b, n),
        )
        add(
            "  the same fill at full resolution (cv2.inpaint NS)",
            lambda b=blind: inpaint_opencv(full.rgb, b, "navier-stokes"),
        )
        completion = finish_frame(prepared, predicted, street_logits(size))
        add("summarize", lambda c=completion: summarize(c))
    add("encode completed PNG (level 1, up, RLE)", lambda: encode_image(completion.completed_image, "png"))
    add("encode completed JPEG q90", lambda: encode_image(completion.completed_image, "jpeg"))
    add("encode completed WebP q80 (method 0)", lambda: encode_image(completion.completed_image, "webp"))
    add("encode label PNG (grey)", lambda: encode_grey_png(completion.label_map))
    add("render colour + encode RGB PNG", lambda: encode_image(colorize(completion.label_map), "png"))
    add("encode palette PNG (label + colour in one)", lambda: encode_palette_png(completion.label_map))

    width_col = max(len(stage) for stage, _, _ in rows)
    sizes = f"JPEG {len(jpeg) // 1000} KB, PNG {len(png) // 1000} KB"
    print(
        f"\nper-frame CPU ms, {width}x{height} camera frame ({sizes}), model sizes {args.sizes}, "
        f"{args.repeats} repeats, OpenCV 1 thread"
    )
    print(f"| {'stage':<{width_col}} | {'median ms':>9} | {'best ms':>7} |")
    print(f"|{'-' * (width_col + 2)}|{'-' * 11}|{'-' * 9}|")
    for stage, median, best in rows:
        print(f"| {stage:<{width_col}} | {median:>9.1f} | {best:>7.1f} |")
    if not args.no_png_table:
        table = png_settings_table(completion.completed_image, max(3, args.repeats // 3))
        name_col = max(len(name) for name, _, _ in table)
        print(f"\ncompleted image as PNG ({width}x{height}): CPU ms vs size")
        print(f"| {'settings':<{name_col}} | {'CPU ms':>6} | {'KB':>6} |")
        print(f"|{'-' * (name_col + 2)}|{'-' * 8}|{'-' * 8}|")
        for name, median, size_bytes in table:
            print(f"| {name:<{name_col}} | {median:>6.1f} | {size_bytes / 1000:>6.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
