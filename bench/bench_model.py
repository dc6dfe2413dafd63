"""Model-only benchmark: ms/image and images/s per variant x runtime x precision x batch size.

    .venv/bin/python bench/bench_model.py                          # compact, both runtimes, batch 1/2/4/8
    .venv/bin/python bench/bench_model.py --variants fishdreamer-s --batch-sizes 1 --repeats 2

Weights are seeded and untrained (timing does not depend on their values). GFLOPs are counted once per
variant with torch.utils.flop_counter (multiply-adds x 2), at batch 1.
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
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.config import create_model, get_config
from model.errors import FishDreamerError
from model.predictor import Predictor
from model.weights import save_weights


def gflops(variant: str, size: int) -> float:
    config = get_config(variant, img_size=size)
    model = create_model(config).eval()
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(torch.zeros(1, config.input_channels, size, size))
    return counter.get_total_flops() / 1e9


def time_batch(predictor: Predictor, batch: np.ndarray, warmup: int, repeats: int) -> list[float]:
    for _ in range(warmup):
        predictor.run_batch(batch)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        predictor.run_batch(batch)
        times.append(time.perf_counter() - start)
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", nargs="+", default=["fishdreamer-compact"])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--runtimes", nargs="+", default=["torch", "onnxruntime"])
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 2, 4, 8])
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch / ORT intra-op threads (default: all)")
    args = parser.parse_args()

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for variant in args.variants:
            config = get_config(variant, img_size=args.size)
            torch.manual_seed(0)
            weights = save_weights(create_model(config), config, Path(tmp) / variant, {"source": "bench (untrained)"})
            flops = gflops(variant, args.size)
            for runtime in args.runtimes:
                for precision in args.precisions:
                    try:
                        predictor = Predictor.load(weights, runtime=runtime, device="auto", precision=precision,
                                                   threads=args.threads)
                    except FishDreamerError as exc:
                        print(f"skip {variant} {runtime} {precision}: {exc}", file=sys.stderr)
                        continue
                    for b in args.batch_sizes:
                        shape = (b, predictor.spec.input_channels, args.size, args.size)
                        batch = np.random.default_rng(0).random(shape, dtype=np.float32)
                        times = time_batch(predictor, batch, args.warmup, args.repeats)
                        median = statistics.median(times)
                        rows.append((variant, runtime, predictor.spec.device, precision, b, flops,
                                     1000 * median / b, b / median, 1000 * min(times) / b))

    header = ("variant", "runtime", "device", "precision", "batch", "GFLOPs/img", "ms/img (median)",
              "img/s", "ms/img (best)")
    print(f"\nFishDreamer model benchmark, {args.size}x{args.size}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, {args.repeats} repeats after {args.warmup} warm-up\n")
    print(" | ".join(header))
    print(" | ".join("---" for _ in header))
    for r in rows:
        print(f"{r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[5]:.2f} | {r[6]:.1f} | {r[7]:.2f} | {r[8]:.1f}")
    baseline = {(r[0], r[4]): r[6] for r in rows if r[1] == "torch" and r[3] == "fp32"}
    if baseline:
        print("\nspeed-up vs torch fp32 at the same batch size:")
        for r in rows:
            base = baseline.get((r[0], r[4]))
            if base and (r[1], r[3]) != ("torch", "fp32"):
                print(f"  {r[0]} {r[1]} {r[3]} batch {r[4]}: {base / r[6]:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
