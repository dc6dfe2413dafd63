"""Model-only benchmark: every runtime configuration timed round-robin in one process, with parity.

    .venv/bin/python bench/bench_model.py                                  # embedded weights, 256 px, batch 1
    .venv/bin/python bench/bench_model.py --size 512 --batch-sizes 1 2 --threads 2
    .venv/bin/python bench/bench_model.py --variants fishdreamer-s --size 512 --repeats 3   # seeded weights

Configurations: torch fp32 eager (the baseline), torch fp32 channels_last, ONNX Runtime fp32,
OpenVINO fp32 (static shapes per batch size, as served) and with one dynamic-batch compile, and
bf16 (torch autocast, OpenVINO) only where the CPU has hardware bf16 (avx512_bf16 / amx_bf16).
Each timed repeat runs every configuration once in turn (the order rotated every repeat, an idle
pause before each run so no runtime's spinning thread pool takes cores from the next), so load on
a shared machine hits all of them alike. Parity against torch fp32 eager on the same random
batch: image max |Δ| and argmax label agreement. GFLOPs from torch.utils.flop_counter
(multiply-adds × 2); achieved GFLOP/s from the median, and its fraction of the CPU's fp32 peak
(cores × FMA units × vector width × 2 × clock, bench/cpu_peak.py prints where each factor came from).
The GFLOPs are the training expression's for every row (the same function), so GFLOP/s compares speed.
``--previous-expression`` adds ONNX Runtime and OpenVINO on the exports as earlier code wrote them
(``tokens``: the PCA as token transposes; ``folded``: the PCA as convolutions) beside the served one
(``lean``: folded with the PCA bias as an input channel, the output conv as model.subpixel writes it, the
logits upsampled per channel), for old-vs-new ratios measured in one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.cpu_peak import fp32_peak
from model.errors import FishDreamerError
from model.predictor import Predictor
from model.registry import create_model, get_config
from model.runtime.cpu_features import cpu_model, has_hardware_bf16
from model.weights import EMBEDDED_DEFAULT, TENSORS_FILE, save_weights

Run = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
PREVIOUS_EXPRESSIONS = ("tokens", "folded")  # model.export: what earlier commits served


def gflops(variant: str, size: int) -> float:
    config = get_config(variant, img_size=size)
    model = create_model(config).eval()
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(torch.zeros(1, config.input_channels, size, size))
    return counter.get_total_flops() / 1e9


def channels_last(predictor: Predictor) -> Run:
    model = predictor.runtime.model.to(memory_format=torch.channels_last)

    def run(batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = torch.from_numpy(batch).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            images, logits = model(x)
        return images.float().numpy(), logits.float().numpy()

    return run


def configurations(weights: str, threads: int | None, previous_expression: bool, scratch: str) -> dict[str, Run]:
    found: dict[str, Run] = {}

    def add(name: str, runtime: str, precision: str = "fp32") -> Predictor | None:
        try:
            predictor = Predictor.load(weights, runtime=runtime, device="cpu", precision=precision, threads=threads)
        except FishDreamerError as exc:
            print(f"skip {name}: {exc}", file=sys.stderr)
            return None
        found[name] = predictor.run_batch
        return predictor

    add("torch fp32 eager", "torch")
    eager = Predictor.load(weights, runtime="torch", device="cpu", threads=threads)
    found["torch fp32 channels_last"] = channels_last(eager)
    add("onnxruntime fp32", "onnxruntime")
    ov = add("openvino fp32", "openvino")
    if ov is not None:  # the same runtime without its per-batch-size static shapes
        from model.predictor import onnx_cache_path
        from model.runtime.openvino_runtime import OpenVinoRuntime

        dynamic = OpenVinoRuntime(onnx_cache_path(ov.info), "cpu", "fp32", threads, static_batch_limit=0)
        found["openvino fp32 dynamic batch"] = dynamic.run
    if previous_expression:  # the exported graph as earlier code wrote it: same weights, same runtimes
        from model.export import export_onnx
        from model.runtime.onnx_runtime import OnnxRuntime
        from model.runtime.openvino_runtime import OpenVinoRuntime

        model, size = eager.runtime.model, eager.spec.input_size
        for expression in PREVIOUS_EXPRESSIONS:
            path = export_onnx(model, size, Path(scratch) / f"{expression}.onnx", expression=expression)
            found[f"onnxruntime fp32 [{expression} expression]"] = OnnxRuntime(path, "cpu", "fp32", threads).run
            if ov is not None:
                found[f"openvino fp32 [{expression} expression]"] = OpenVinoRuntime(path, "cpu", "fp32", threads).run
    if has_hardware_bf16():
        add("torch bf16 autocast", "torch", "bf16")
        add("openvino bf16", "openvino", "bf16")
    else:
        print("bf16 not measured: no avx512_bf16 / amx_bf16 in the CPU flags (it would be emulated)", file=sys.stderr)
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", nargs="+", default=["fishdreamer-compact"])
    parser.add_argument("--weights", help="weights directory (default: embedded for compact, else seeded)")
    parser.add_argument(
        "--size",
        type=int,
        default=256,
        help="model input size (default 256: the embedded weights; other sizes: seeded weights)",
    )
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[1])
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--gap-ms", type=float, default=200.0, help="idle pause before each timed run (default 200)")
    parser.add_argument("--threads", type=int, default=None, help="intra-op threads of every runtime (default: all)")
    parser.add_argument(
        "--previous-expression",
        action="store_true",
        help="also time ONNX Runtime / OpenVINO on the exports as earlier code wrote them (tokens, folded)",
    )
    parser.add_argument("--clock-ghz", type=float, help="clock for the fp32 peak (default: /proc/cpuinfo cpu MHz)")
    parser.add_argument("--fma-units", type=int, help="FMA units per core for the peak (default: by CPU family)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("FISHDREAMER_CACHE", str(Path(tmp) / "cache"))
        for variant in args.variants:
            if args.weights:
                weights = args.weights
            elif variant == "fishdreamer-compact" and args.size == 256 and (EMBEDDED_DEFAULT / TENSORS_FILE).exists():
                weights = str(EMBEDDED_DEFAULT)
            else:
                config = get_config(variant, img_size=args.size)
                torch.manual_seed(0)
                weights = str(save_weights(create_model(config), config, Path(tmp) / variant, {"source": "bench"}))
            spec = Predictor.load(weights, device="cpu").spec
            size, channels = spec.input_size, spec.input_channels
            flops = gflops(variant, size)
            runs = configurations(weights, args.threads, args.previous_expression, tmp)
            for b in args.batch_sizes:
                batch = np.random.default_rng(0).random((b, channels, size, size), dtype=np.float32)
                reference = runs["torch fp32 eager"](batch)
                parity = {}
                for name, run in runs.items():
                    for _ in range(args.warmup):
                        images, logits = run(batch)
                    parity[name] = (
                        float(np.abs(images - reference[0]).max()),
                        float((logits.argmax(1) == reference[1].argmax(1)).mean()),
                    )
                times: dict[str, list[float]] = {name: [] for name in runs}
                names = list(runs)
                for repeat in range(args.repeats):  # round-robin, the order rotated every repeat
                    for name in names[repeat % len(names) :] + names[: repeat % len(names)]:
                        # a pause first: a runtime's pool spins for a while after its run (OpenMP, ONNX
                        # Runtime) and would take cores from whichever configuration came next
                        time.sleep(args.gap_ms / 1000.0)
                        started = time.perf_counter()
                        runs[name](batch)
                        times[name].append((time.perf_counter() - started) * 1000.0 / b)
                base = statistics.median(times["torch fp32 eager"])
                for name in runs:
                    median = statistics.median(times[name])
                    rows.append((variant, size, name, b, median, min(times[name]), base / median, *parity[name], flops))

    peak = fp32_peak(args.threads, args.clock_ghz, args.fma_units)
    print(
        f"\nFishDreamer model benchmark, round-robin in one process; torch {torch.__version__}, "
        f"{args.threads or torch.get_num_threads()} threads, {args.repeats} repeats after {args.warmup} warm-up; "
        f"{cpu_model()}, hardware bf16: {'yes' if has_hardware_bf16() else 'no'}\n{peak.describe()}\n"
    )
    header = (
        "variant",
        "size",
        "configuration",
        "batch",
        "ms/img (median)",
        "ms/img (best)",
        "× torch eager",
        "image max \\|Δ\\|",  # escaped: the table is markdown
        "label agreement",
        "GFLOPs/img",
        "GFLOP/s",
        "% of fp32 peak",
    )
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for r in rows:
        achieved = r[9] * 1000 / r[4]  # GFLOPs per image / seconds per image
        print(
            f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]:.1f} | {r[5]:.1f} | {r[6]:.2f} | {r[7]:.2e} | "
            f"{100 * r[8]:.3f} % | {r[9]:.2f} | {achieved:.1f} | {100 * achieved / peak.gflops:.1f} % |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
