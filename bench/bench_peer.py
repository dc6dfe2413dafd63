"""Peer comparison: the same model and weights behind LitServe and behind ``fishdreamer serve``.

    .venv/bin/python bench/bench_peer.py                                        # full run (minutes)
    .venv/bin/python bench/bench_peer.py --size 256 --image 320x240 --requests 24 --rounds 1   # short
    .venv/bin/python bench/bench_peer.py --background-load 1       # another process holds one core

``--background-load N`` starts N processes that each keep one core busy (a bounded busy loop, pinned
to one core of this process' affinity mask, ended with the run), to measure both servers when cores
are scarce.

Both servers do the same work per frame with the same code — decode the PNG, find the FoV circle
and prepare the canvas, run the batched model, composite, summarise, encode the three PNGs of the
JSON answer (``service.core.pipeline``'s stages) — with the same batching (max batch size and delay)
and one torch thread each. Each runs its own architecture: ``fishdreamer serve`` is one process
(asyncio front end, stage thread pool, one inference thread); LitServe is its API server process
plus one inference worker process that decodes, predicts and encodes its batches in turn.

One load generator (this process, httpx on loopback) sends the same multipart request bodies to
both: closed-loop clients at each concurrency level, bounded by --requests and --max-seconds per
level, levels interleaved between the servers over --rounds (medians shown) so shared-machine
noise hits both. Every answer of the warm-up is checked (observed pixels preserved exactly);
timed answers must be 200 with a completed image. Not a test: it prints a table.

LitServe comes from the lock (the `bench` extra, part of `dev`):
without its ``uvicorn[standard]`` extra, so both servers run the same uvicorn (h11, asyncio loop).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.loadgen import (  # noqa: E402
    ImageChecker,
    Served,
    closed_loop,
    fisheye_images,
    free_port,
    start_fishdreamer,
    wait_http_ready,
    weights_for_bench,
)

MAX_PIXELS = 4096 * 4096


try:
    import litserve as ls
except ModuleNotFoundError:
    raise SystemExit("LitServe is missing: rebuild the venv from the lock (make clean venv)") from None


# --- the LitServe side (runs in its own process: `bench_peer.py --litserve-server ...`) -----------
class FishDreamerLitAPI(ls.LitAPI):
    """LitServe's stages mapped onto the service pipeline's stage functions."""

    def __init__(
        self, weights: str, threads: int, max_batch_size: int, batch_timeout_s: float, runtime: str = "torch"
    ) -> None:
        super().__init__(max_batch_size=max_batch_size, batch_timeout=batch_timeout_s)
        self.weights = weights
        self.threads = threads
        self.runtime = runtime

    def setup(self, device: str) -> None:
        import torch

        from model.predictor import Predictor

        torch.set_num_threads(self.threads)
        self.predictor = Predictor.load(self.weights, runtime=self.runtime, device="cpu", threads=self.threads)
        self.predictor.warmup((self.max_batch_size,))

    def decode_request(self, request):
        from service.core.pipeline import CompletionRequest, decode_stage, prepare_stage

        upload = request["image"]
        data = upload.file.read() if hasattr(upload, "file") else base64.b64decode(upload)
        decoded = decode_stage(CompletionRequest(image=data), MAX_PIXELS)
        return decoded, prepare_stage(self.predictor, decoded, None)

    def batch(self, inputs: list[Any]) -> list[Any]:
        return inputs

    def predict(self, frames: list[Any]) -> list[Any]:
        import numpy as np

        from service.core.batcher import InferenceResult

        images, logits = self.predictor.run_batch(np.stack([prepared.model_input for _, prepared in frames]))
        size = len(frames)
        return [
            (decoded, prepared, InferenceResult(images[i], logits[i], size, 0.0, 0.0))
            for i, (decoded, prepared) in enumerate(frames)
        ]

    def unbatch(self, outputs: list[Any]) -> list[Any]:
        return outputs

    def encode_response(self, output: Any) -> dict[str, Any]:
        from service.core.pipeline import OutputOptions, encode_stage, finish_stage, summarize_stage

        decoded, prepared, inference = output
        completion = finish_stage(self.predictor, prepared, inference)
        summary = summarize_stage(self.predictor, completion, decoded)
        encoded = encode_stage(completion, OutputOptions())
        circle = completion.fov_circle

        def b64(data: bytes | None) -> str | None:
            return base64.b64encode(data).decode("ascii") if data is not None else None

        return {
            "width": int(completion.completed_image.shape[1]),
            "height": int(completion.completed_image.shape[0]),
            "fov_circle": {"cx": circle.cx, "cy": circle.cy, "r": circle.r},
            "completed_image_png": b64(encoded.completed_image_png),
            "label_png": b64(encoded.label_png),
            "label_color_png": b64(encoded.label_color_png),
            "metrics": {"batch_size": inference.batch_size, **summary},
        }


def run_litserve(args: argparse.Namespace) -> int:
    api = FishDreamerLitAPI(
        args.weights, args.threads, args.max_batch_size, args.max_batch_delay_ms / 1000.0, args.runtime
    )
    server = ls.LitServer(api, accelerator="cpu", devices=1, workers_per_device=1, timeout=300)
    server.run(host="127.0.0.1", port=args.port, log_level="warning", generate_client_file=False)
    return 0


def start_litserve(weights: str, args: argparse.Namespace) -> Served:
    port = free_port()
    process = subprocess.Popen(
        [
            sys.executable,
            str(Path(__file__).resolve()),
            "--litserve-server",
            "--weights",
            weights,
            "--port",
            str(port),
            "--threads",
            str(args.threads),
            "--runtime",
            args.runtime,
            "--max-batch-size",
            str(args.max_batch_size),
            "--max-batch-delay-ms",
            str(args.max_batch_delay_ms),
        ],
        cwd=tempfile.gettempdir(),  # LitServe may write helper files into its working directory
        start_new_session=True,  # its own process group: stopping it stops its API server and worker too
    )
    url = f"http://127.0.0.1:{port}"
    wait_http_ready(process, url + "/health")
    return Served(process, url, "/predict", group=True)


# --- the load generator ---------------------------------------------------------------------------
async def measure(
    served: Served,
    images: list[bytes],
    concurrency: int,
    requests: int,
    max_seconds: float,
    checker: ImageChecker | None = None,
) -> dict[str, float]:
    import httpx

    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=served.url, timeout=600, limits=limits) as client:

        async def send(index: int) -> tuple[bool, int, str]:
            files = {"image": ("frame.png", images[index], "image/png")}
            response = await client.post(served.path, files=files)
            if response.status_code != 200:
                return False, 0, f"{response.status_code}: {response.text[:200]}"
            body = response.json()
            if checker is not None:
                problem = checker.check(index, body)
                if problem:
                    return False, 0, problem
            elif not body.get("completed_image_png"):
                return False, 0, "no completed image"
            return True, int(body["metrics"]["batch_size"]), ""

        result = await closed_loop(send, len(images), concurrency, requests, max_seconds)
    if result.failures:
        raise SystemExit(f"{served.url}: {len(result.failures)} failed answers, e.g. {result.failures[0]}")
    return result.summary()


BUSY_LOOP = """
import os, sys, time
os.sched_setaffinity(0, {int(sys.argv[2])})
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    pass
"""


def start_background_load(count: int, seconds: float) -> list[subprocess.Popen]:
    """``count`` busy loops, each pinned to one of the cores this process may use, for at most ``seconds``."""
    import os

    cores = sorted(os.sched_getaffinity(0))
    return [
        subprocess.Popen([sys.executable, "-c", BUSY_LOOP, str(seconds), str(cores[i % len(cores)])])
        for i in range(count)
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: embedded, else seeded compact at --size)")
    parser.add_argument("--size", type=int, default=512, help="model size of the seeded stand-in weights")
    parser.add_argument("--image", default="640x480", help="input image WxH (default 640x480)")
    parser.add_argument("--images", type=int, default=16, help="distinct images (default 16)")
    parser.add_argument("--concurrency", nargs="+", type=int, default=[1, 8, 32])
    parser.add_argument("--requests", type=int, default=64, help="requests per level (default 64)")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="time bound per level (default 120)")
    parser.add_argument(
        "--max-batch-size",
        type=int,
        default=0,
        help="both servers; 0 = the service's auto default on this machine's device",
    )
    parser.add_argument("--max-batch-delay-ms", type=float, default=5.0)
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads, both servers (default 1); 0 = the service's default for this machine",
    )
    parser.add_argument(
        "--runtime",
        default="torch",
        choices=("torch", "onnxruntime", "openvino"),
        help="the model runtime of both servers (default torch): the comparison is of the serving around it",
    )
    parser.add_argument(
        "--background-load",
        type=int,
        default=0,
        metavar="N",
        help="processes keeping N cores busy during the measurement (default 0)",
    )
    parser.add_argument("--rounds", type=int, default=2, help="interleaved repetitions; medians are shown")
    parser.add_argument("--litserve-server", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if not args.max_batch_size:  # LitServe needs a number: the one `fishdreamer serve` picks here
        import torch

        from service.core.settings import ServiceSettings

        args.max_batch_size = ServiceSettings().batch_size_for("cuda" if torch.cuda.is_available() else "cpu")
    if not args.threads:  # LitServe needs a number: the one `fishdreamer serve` picks on this machine
        from service.core.settings import ServiceSettings

        args.threads = ServiceSettings().inference_threads
    if args.litserve_server:
        return run_litserve(args)

    width, height = (int(v) for v in args.image.lower().split("x"))
    images = fisheye_images(args.images, width, height)
    with tempfile.TemporaryDirectory() as scratch:
        weights, source = weights_for_bench(args.weights, args.size, Path(scratch))
        print(
            f"weights: {source}; images {width}x{height} ({args.images} distinct); {args.threads} torch thread(s) "
            f"per server; max batch {args.max_batch_size}, delay {args.max_batch_delay_ms} ms; "
            f"{args.requests} requests or {args.max_seconds:.0f} s per level; {args.rounds} round(s)",
            flush=True,
        )
        servers = {
            "fishdreamer": start_fishdreamer(
                weights,
                max_batch_size=args.max_batch_size,
                max_batch_delay_ms=args.max_batch_delay_ms,
                max_queue=256,
                torch_threads=args.threads,
                runtime=args.runtime,
                request_timeout_s=600,
            ),
            "litserve": start_litserve(weights, args),
        }
        load_seconds = 2 * args.max_seconds * len(args.concurrency) * args.rounds * len(servers) + 600
        background = start_background_load(args.background_load, load_seconds)
        if background:
            print(f"background load: {len(background)} busy core(s) for the run", flush=True)
        try:
            checker = ImageChecker(images)
            for name, served in servers.items():  # warm-up, every answer checked pixel for pixel
                asyncio.run(measure(served, images, 2, len(images), 600, checker))
                print(f"{name}: warm-up answers correct (observed pixels preserved)", flush=True)
            rounds: list[dict[tuple[str, int], dict[str, float]]] = []
            for round_index in range(args.rounds):
                row: dict[tuple[str, int], dict[str, float]] = {}
                for concurrency in args.concurrency:
                    order = list(servers.items()) if round_index % 2 == 0 else list(reversed(servers.items()))
                    for name, served in order:
                        row[(name, concurrency)] = asyncio.run(
                            measure(served, images, concurrency, args.requests, args.max_seconds)
                        )
                        r = row[(name, concurrency)]
                        print(
                            f"  round {round_index + 1} {name:<11} c={concurrency:<3} {r['throughput']:7.2f} fr/s "
                            f"p50 {r['p50']:8.1f} ms  p99 {r['p99']:8.1f} ms  batch {r['mean_batch']:.2f}",
                            flush=True,
                        )
                rounds.append(row)
        finally:
            for process in background:
                process.kill()
                process.wait()
            for served in servers.values():
                served.stop()

    keys = list(rounds[0])
    table = {key: {m: statistics.median(r[key][m] for r in rounds) for m in rounds[0][key]} for key in keys}
    print()
    print(
        f"| {'server':<11} | {'conc':>4} | {'answers':>7} | {'frames/s':>8} | {'p50 ms':>8} | {'p99 ms':>8} | "
        f"{'mean batch':>10} |"
    )
    print("|" + "|".join("-" * (w + 2) for w in (11, 4, 7, 8, 8, 8, 10)) + "|")
    for (name, concurrency), r in table.items():
        print(
            f"| {name:<11} | {concurrency:>4} | {r['ok']:>7.0f} | {r['throughput']:>8.2f} | {r['p50']:>8.1f} | "
            f"{r['p99']:>8.1f} | {r['mean_batch']:>10.2f} |"
        )
    print()
    print(f"| {'conc':>4} | {'throughput ours/LitServe':>24} | {'p50 ours/LitServe':>17} | {'p99 ours/LitServe':>17} |")
    print("|" + "|".join("-" * (w + 2) for w in (4, 24, 17, 17)) + "|")
    for concurrency in args.concurrency:
        ours, peer = table[("fishdreamer", concurrency)], table[("litserve", concurrency)]
        print(
            f"| {concurrency:>4} | {ours['throughput'] / peer['throughput']:>24.2f} | "
            f"{ours['p50'] / peer['p50']:>17.2f} | {ours['p99'] / peer['p99']:>17.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
