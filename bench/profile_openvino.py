"""OpenVINO's per-node profile of the embedded model, one export expression at a time: where the time goes.

    .venv/bin/python bench/profile_openvino.py                  # the served expression
    .venv/bin/python bench/profile_openvino.py tokens folded lean --threads 1 --top 20

Per expression (``model.export.EXPRESSIONS``): the summed per-node time of one inference (mean of
``--runs``), by node type and kernel, the slowest nodes, and every layout reorder over 0.2 ms. The per-node
times are OpenVINO's own (``PERF_COUNT``), so their sum is below the wall time; compare expressions
within one run.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.export import EXPRESSION, EXPRESSIONS, export_onnx
from model.predictor import Predictor
from model.runtime.cpu_features import cpu_model
from model.weights import EMBEDDED_DEFAULT


def profile(model, size: int, channels: int, expression: str, threads: int, runs: int, scratch: Path):
    import openvino as ov

    path = export_onnx(model, size, scratch / f"{expression}.onnx", expression=expression)
    compiled = ov.Core().compile_model(str(path), "CPU", {"INFERENCE_NUM_THREADS": threads, "PERF_COUNT": True})
    request = compiled.create_infer_request()
    batch = np.random.default_rng(0).random((1, channels, size, size), dtype=np.float32)
    for _ in range(3):
        request.infer({0: batch})
    by_kind: collections.Counter = collections.Counter()
    by_node: collections.Counter = collections.Counter()
    for _ in range(runs):
        request.infer({0: batch})
        for info in request.profiling_info:
            ms = info.real_time.total_seconds() * 1000 / runs
            by_kind[(info.node_type, info.exec_type)] += ms
            by_node[(info.node_type, info.exec_type, info.node_name)] += ms
    return by_kind, by_node


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("expressions", nargs="*", default=[EXPRESSION], choices=EXPRESSIONS)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--top", type=int, default=12)
    args = parser.parse_args()
    predictor = Predictor.load(str(EMBEDDED_DEFAULT), runtime="torch", device="cpu", threads=args.threads)
    spec = predictor.spec
    print(f"# {cpu_model()}; embedded weights, {spec.input_size} px, batch 1, {args.threads} thread(s)")
    with tempfile.TemporaryDirectory() as tmp:
        for expression in args.expressions:
            by_kind, by_node = profile(
                predictor.runtime.model, spec.input_size, spec.input_channels, expression, args.threads,
                args.runs, Path(tmp),
            )  # fmt: skip
            total = sum(by_kind.values())
            print(f"\n## {expression}: {total:.1f} ms summed over nodes\n")
            print("| ms | share | node type | kernel |\n|---|---|---|---|")
            for (kind, kernel), ms in by_kind.most_common(args.top):
                print(f"| {ms:.2f} | {100 * ms / total:.1f} % | {kind} | {kernel} |")
            print("\n| ms | node type | kernel | node |\n|---|---|---|---|")
            for (kind, kernel, name), ms in by_node.most_common(args.top):
                print(f"| {ms:.2f} | {kind} | {kernel} | `{name[:90]}` |")
            reorders = [(ms, kernel, name) for (kind, kernel, name), ms in by_node.items() if kind == "Reorder"]
            print("\nreorders over 0.2 ms:")
            for ms, kernel, name in sorted(reorders, reverse=True):
                if ms > 0.2:
                    print(f"  {ms:5.2f} ms {kernel:<14} {name[:100]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
