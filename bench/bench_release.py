"""The release checkpoint end to end: import-official -> fishdreamer serve -> POST /complete; ONNX export + parity.

    .venv/bin/python bench/bench_release.py                       # fixture weights, fp32 + bf16, 3 requests each
    .venv/bin/python bench/bench_release.py --checkpoint fishdreamer_small.ckpt --repeats 5

Without ``--checkpoint`` it writes the golden fixture's deterministic weights
(shared/reference/golden/release_weights.py, PPM included) as a Lightning ``.ckpt``: the authors'
checkpoint cannot be downloaded here, and time and memory do not depend on the weights' values.
Every step runs the real command in its own process; peak RSS is the process' VmHWM. Requests are
sequential (concurrency 1), so each runs at batch 1; the table gives the median of ``--repeats``.
The ONNX part compares ONNX Runtime with torch fp32 (the baseline) on the same inputs in this process.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.loadgen import fisheye_images, rss_mib, start_fishdreamer  # noqa: E402

CLI = [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())"]
FRAMES = ((512, 512), (1280, 960))


def run_measured(args: list[str]) -> tuple[float, float, str]:
    """(seconds, peak RSS MiB, stdout) of a CLI command; the peak is polled from /proc until it exits."""
    started = time.perf_counter()
    process = subprocess.Popen(CLI + args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = 0.0
    while process.poll() is None:
        try:
            peak = max(peak, rss_mib(process.pid, "VmHWM"))
        except (FileNotFoundError, ProcessLookupError):
            break
        time.sleep(0.1)
    out, err = process.communicate()
    if process.returncode:
        raise SystemExit(f"{' '.join(args)} failed ({process.returncode}): {err[-2000:]}")
    return time.perf_counter() - started, peak, out


def _golden_dir() -> Path:
    golden = Path(os.environ.get("FISHDREAMER_SHARED", REPO.parent / "shared")) / "reference" / "golden"
    return golden if golden.is_dir() else REPO.parent.parent / "shared" / "reference" / "golden"


def _release_weights_module() -> object | None:
    """The golden fixture's release_weights.py (weights and inputs), or None where shared/ is absent."""
    path = _golden_dir() / "release_weights.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("golden_release_weights", path)
    rw = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rw)
    return rw


def fixture_checkpoint(path: Path) -> tuple[Path, object]:
    """Write the golden fixture's weights as a .ckpt; returns (path, the fixture's release_weights module)."""
    rw = _release_weights_module()
    if rw is None:
        raise SystemExit(f"no golden fixture at {_golden_dir()}; pass --checkpoint or set FISHDREAMER_SHARED")
    golden = _golden_dir()
    tensors = rw.generate(rw.read_manifest(golden.parent / "official_generator_state.tsv"), rw.DEFAULT_SEED)
    rw.save(tensors, path, "ckpt")
    return path, rw


def serve_and_complete(
    weights: Path, precision: str, runtime: str, repeats: int, scratch: Path, timeout_s: float
) -> dict:
    frames = {size: fisheye_images(1, *size)[0] for size in FRAMES}
    started = time.perf_counter()
    # A 30 s deadline (the default) is too short for a 281 M-parameter model on a busy 2-core CPU.
    log_path = scratch / f"serve-{runtime}-{precision}.log"
    served = start_fishdreamer(str(weights), precision=precision, runtime=runtime, cache=scratch / "cache",
                               request_timeout_s=timeout_s, log_path=log_path)  # fmt: skip
    load_s = time.perf_counter() - started
    row = {"runtime": runtime, "precision": precision, "load_s": load_s}
    try:
        with httpx.Client(base_url=served.url, timeout=600) as client:
            for (width, height), data in frames.items():
                latencies, inference = [], []
                for _ in range(repeats):
                    began = time.perf_counter()
                    reply = client.post("/complete", files={"image": ("frame.png", data, "image/png")})
                    latencies.append(time.perf_counter() - began)
                    reply.raise_for_status()
                    body = reply.json()
                    assert (body["width"], body["height"]) == (width, height), body["width"]
                    inference.append(body["metrics"]["timings_ms"]["inference"])
                row[f"{width}x{height}"] = (1000 * statistics.median(latencies), statistics.median(inference))
        row["peak_rss_mib"] = rss_mib(served.process.pid, "VmHWM")
    finally:
        served.stop()
    return row


def onnx_parity(weights: Path, onnx_path: Path, inputs: list[np.ndarray], repeats: int) -> dict:
    import torch

    from model.runtime.onnx_runtime import OnnxRuntime
    from model.weights import load_weights

    model, _ = load_weights(weights)
    with torch.inference_mode():
        reference = [tuple(t.numpy() for t in model(torch.from_numpy(x))) for x in inputs]
        began = time.perf_counter()
        for _ in range(repeats):
            model(torch.from_numpy(inputs[0]))
        torch_ms = 1000 * (time.perf_counter() - began) / repeats
    del model
    started = time.perf_counter()
    ort = OnnxRuntime(onnx_path, device="cpu")
    load_s = time.perf_counter() - started
    outputs = [ort.run(x) for x in inputs]
    began = time.perf_counter()
    for _ in range(repeats):
        ort.run(inputs[0])
    ort_ms = 1000 * (time.perf_counter() - began) / repeats
    image = max(float(np.abs(o[0] - r[0]).max()) for o, r in zip(outputs, reference, strict=True))
    logits = max(float(np.abs(o[1] - r[1]).max()) for o, r in zip(outputs, reference, strict=True))
    agree = np.mean([(o[1].argmax(1) == r[1].argmax(1)).mean() for o, r in zip(outputs, reference, strict=True)])
    return {"load_s": load_s, "image": image, "logits": logits, "agree": float(agree), "torch_ms": torch_ms,
            "ort_ms": ort_ms}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=None, help="a release .ckpt (default: fixture weights)")
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-onnx", action="store_true")
    parser.add_argument("--request-timeout-s", type=float, default=300.0, help="the server's request deadline")
    parser.add_argument("--weights", type=Path, default=None, help="already imported weights: skip the import")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-release-") as tmp:
        scratch = Path(tmp)
        rw = None
        import_s = import_rss = float("nan")
        if args.weights is None and args.checkpoint is None:
            began = time.perf_counter()
            args.checkpoint, rw = fixture_checkpoint(scratch / "fishdreamer_small.ckpt")
            print(f"fixture checkpoint written in {time.perf_counter() - began:.1f} s", flush=True)
        if args.weights is None:
            weights = scratch / "fishdreamer-s"
            import_s, import_rss, out = run_measured(["import-official", str(args.checkpoint), str(weights)])
            print(out.strip(), flush=True)
            if rw is not None:
                args.checkpoint.unlink()
            print(f"\nimport-official: {import_s:.1f} s, peak RSS {import_rss:.0f} MiB", flush=True)
        else:
            weights = args.weights
            rw = _release_weights_module()

        rows = []
        for precision in args.precisions:
            rows.append(serve_and_complete(weights, precision, "torch", args.repeats, scratch, args.request_timeout_s))
            print(json.dumps(rows[-1]), flush=True)

        onnx = None
        if not args.skip_onnx:
            onnx_path = weights / "model.onnx"  # beside the weights, stamped: the served onnxruntime reuses it
            export_s, export_rss, out = run_measured(["export-onnx", str(weights), "--out", str(onnx_path)])
            print(out.strip(), flush=True)
            sizes = {p.name: round(p.stat().st_size / 2**20, 1) for p in weights.glob("model.onnx*")}
            print(f"export-onnx: {export_s:.1f} s, peak RSS {export_rss:.0f} MiB, files {sizes}", flush=True)
            if rw is not None:
                inputs = [t.numpy() for t in rw.make_inputs(7)[0]]
            else:
                inputs = [np.random.default_rng(i).random((1, 3, 512, 512), dtype=np.float32) for i in range(2)]
            onnx = onnx_parity(weights, onnx_path, inputs, args.repeats)
            print(json.dumps(onnx), flush=True)
            rows.append(
                serve_and_complete(weights, "fp32", "onnxruntime", args.repeats, scratch, args.request_timeout_s)
            )
            print(json.dumps(rows[-1]), flush=True)

    import torch

    print(f"\nfishdreamer-s release path, torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"median of {args.repeats} sequential requests (batch 1)\n")  # fmt: skip
    print("| runtime | precision | serve load → ready s | peak RSS MiB | 512×512 ms (model ms) | "
          "1280×960 ms (model ms) | vs torch fp32 (512) |")  # fmt: skip
    print("|---|---|---:|---:|---:|---:|---:|")
    base = next((r["512x512"][0] for r in rows if (r["runtime"], r["precision"]) == ("torch", "fp32")), None)
    for r in rows:
        ratio = f"{base / r['512x512'][0]:.2f}x" if base else "n/a"
        cells = [f"{r[f'{w}x{h}'][0]:.0f} ({r[f'{w}x{h}'][1]:.0f})" for w, h in FRAMES]
        print(f"| {r['runtime']} | {r['precision']} | {r['load_s']:.1f} | {r['peak_rss_mib']:.0f} | "
              f"{cells[0]} | {cells[1]} | {ratio} |")  # fmt: skip
    if args.weights is None:
        print(f"\nimport-official: {import_s:.1f} s, peak RSS {import_rss:.0f} MiB")
    if onnx:
        print(f"ONNX: export {export_s:.1f} s, peak RSS {export_rss:.0f} MiB; session load {onnx['load_s']:.1f} s; "
              f"vs torch fp32: image max |Δ| {onnx['image']:.2e}, logits max |Δ| {onnx['logits']:.2e}, "
              f"argmax agreement {100 * onnx['agree']:.4f} %; model-only ms/image ORT {onnx['ort_ms']:.0f} vs "
              f"torch {onnx['torch_ms']:.0f} ({onnx['torch_ms'] / onnx['ort_ms']:.2f}x)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
