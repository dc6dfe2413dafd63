"""What the fill design costs per frame: preparation (+ the classical fill) and the model, against
fishdreamer-compact measured in the same run (the CPU budget: 512 px ≤ 250 ms fp32 batch 1; at 256 px
no slower than the plain compact model + 20 %).

    .venv/bin/python bench/bench_fill.py                  # 256 and 512 px, torch fp32, batch 1
    .venv/bin/python bench/bench_fill.py --sizes 256 --repeats 20

Seeded, untrained weights (timing does not depend on their values); interleaved rounds, medians.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.predictor import Predictor
from model.registry import create_model, get_config
from model.weights import save_weights

VARIANTS = ("fishdreamer-compact", "fishdreamer-compact-fill")


def fisheye(size: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:size, 0:size]
    image = np.stack([xx % 200, yy % 180, (xx + yy) % 160], -1) + rng.integers(0, 30, (size, size, 3))
    image[np.hypot(xx - size / 2 + 0.5, yy - size / 2 + 0.5) > size / 2] = 0
    return np.clip(image, 0, 255).astype(np.uint8)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", type=int, default=[256, 512])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"fill design cost, torch {torch.__version__} fp32 CPU, {torch.get_num_threads()} threads, batch 1, "
        f"median of {args.repeats} interleaved rounds\n"
    )
    print("| size | variant | prepare ms | model ms | total ms | total / compact |")
    print("|---:|---|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            predictors = {}
            for variant in VARIANTS:
                config = get_config(variant, img_size=size)
                torch.manual_seed(0)
                weights = save_weights(create_model(config), config, Path(tmp) / f"{variant}-{size}", {})
                predictors[variant] = Predictor.load(weights, runtime="torch", device="cpu")
            rgb = fisheye(size)
            times: dict[str, dict[str, list[float]]] = {v: {"prepare": [], "model": []} for v in VARIANTS}
            for round_index in range(args.repeats + 2):
                for variant, predictor in predictors.items():
                    started = time.perf_counter()
                    frame = predictor.prepare_square(rgb)
                    prepared = time.perf_counter()
                    predictor.run_batch(frame.model_input[None])
                    done = time.perf_counter()
                    if round_index >= 2:  # two warm-up rounds
                        times[variant]["prepare"].append(prepared - started)
                        times[variant]["model"].append(done - prepared)
            medians = {v: {k: 1000 * statistics.median(t) for k, t in times[v].items()} for v in VARIANTS}
            base = sum(medians[VARIANTS[0]].values())
            for variant in VARIANTS:
                prepare, model = medians[variant]["prepare"], medians[variant]["model"]
                print(
                    f"| {size} | {variant} | {prepare:.1f} | {model:.1f} | {prepare + model:.1f} | "
                    f"{(prepare + model) / base:.2f} |"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
