"""Served vs in-process: HTTP and gRPC at concurrency 1, 4, 16 against the predictor called directly.

    .venv/bin/python bench/bench_service.py                                  # embedded default weights
    .venv/bin/python bench/bench_service.py --size 512 --requests 32         # seeded compact weights at 512
    .venv/bin/python bench/bench_service.py --weights DIR --concurrency 1 4 16 --max-batch-size 8   # not auto

Both sides do the same work per frame on the same generated fisheye images: decode the PNG,
prepare, run the model, finish, encode the three PNGs of the JSON response. In-process runs that
sequentially at batch sizes 1, 2, 4, 8 and --max-batch-size; the service is a real ``fishdreamer serve``
process on loopback, driven by closed-loop clients (each sends its next request when its last one
is answered). Printed: throughput, p50 and p99 latency, and served / best in-process throughput;
"+ms@c1" is the served p50 at concurrency 1 minus the in-process batch-1 p50.

Without --weights and without embedded weights, seeded untrained compact weights are written to a
temporary folder (timing does not depend on the weights' values). Not a test: it prints numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from model.weights import EMBEDDED_DEFAULT, TENSORS_FILE  # noqa: E402


def fisheye_images(count: int, width: int, height: int) -> list[bytes]:
    """Distinct textured discs on black, PNG-encoded (seeded)."""
    images = []
    yy, xx = np.mgrid[0:height, 0:width]
    inside = (xx + 0.5 - width / 2) ** 2 + (yy + 0.5 - height / 2) ** 2 <= (0.48 * min(width, height)) ** 2
    for seed in range(count):
        rng = np.random.default_rng(seed)
        base = rng.integers(40, 215, size=3)
        rgb = np.stack([base[c] + 40 * np.sin(xx / (5 + c + seed)) + 30 * np.cos(yy / (7 + c)) for c in range(3)], -1)
        rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 1, 255).astype(np.uint8) * inside[..., None]
        buffer = io.BytesIO()
        Image.fromarray(rgb.astype(np.uint8)).save(buffer, format="PNG", compress_level=1)
        images.append(buffer.getvalue())
    return images


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


# --- in-process ----------------------------------------------------------------------------------
def load_predictor(weights: str | None, threads: int):
    import torch

    from model.predictor import Predictor

    torch.set_num_threads(threads)
    return Predictor.load(weights, runtime="torch", device="cpu")


def bench_in_process(predictor, images: list[bytes], batch_sizes: list[int], requests: int,
                     max_pixels: int) -> dict[int, dict[str, float]]:
    from model.imageio import decode_image
    from service.batcher import InferenceResult
    from service.pipeline import (
        DecodedRequest,
        OutputOptions,
        encode_stage,
        finish_stage,
        summarize_stage,
    )

    options = OutputOptions()

    def one_batch(batch_images: list[bytes]) -> None:
        decoded = [DecodedRequest(decode_image(data, max_pixels), None, None) for data in batch_images]
        prepared = [predictor.prepare(d.image) for d in decoded]
        out_images, logits = predictor.run_batch(np.stack([p.model_input for p in prepared]))
        for index, frame in enumerate(prepared):
            completion = finish_stage(predictor, frame, InferenceResult(out_images[index], logits[index], 0, 0, 0))
            summarize_stage(predictor, completion, decoded[index])
            encode_stage(completion, options)

    results = {}
    for batch_size in batch_sizes:
        one_batch(images[:batch_size])  # warm-up: the first call at a new shape is slower
        latencies, done, started = [], 0, time.perf_counter()
        while done < requests:
            chunk = [images[(done + i) % len(images)] for i in range(batch_size)]
            t0 = time.perf_counter()
            one_batch(chunk)
            latencies.append(time.perf_counter() - t0)  # every frame of the batch waits for all of it
            done += batch_size
        wall = time.perf_counter() - started
        results[batch_size] = {"throughput": done / wall, "p50": percentile(latencies, 50) * 1000,
                               "p99": percentile(latencies, 99) * 1000}
    return results


# --- served --------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def start_server(weights: str | None, args: argparse.Namespace) -> tuple[subprocess.Popen, str, str]:
    import httpx

    http_port, grpc_port = free_port(), free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_")}
    env.update(FISHDREAMER_HTTP_PORT=str(http_port), FISHDREAMER_GRPC_PORT=str(grpc_port), FISHDREAMER_DEVICE="cpu",
               FISHDREAMER_TORCH_THREADS=str(args.threads), FISHDREAMER_MAX_BATCH_SIZE=str(args.max_batch_size),
               FISHDREAMER_MAX_BATCH_DELAY_MS=str(args.max_batch_delay_ms), FISHDREAMER_MAX_QUEUE="256",
               FISHDREAMER_LOG_LEVEL="warning")
    if weights:
        env["FISHDREAMER_WEIGHTS"] = weights
    process = subprocess.Popen([sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())",
                                "serve"], cwd=REPO, env=env)
    url = f"http://127.0.0.1:{http_port}"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"server exited with {process.returncode}")
        try:
            if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                return process, url, f"127.0.0.1:{grpc_port}"
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.kill()
    raise SystemExit("server not ready after 300 s")


async def closed_loop(send, images: list[bytes], concurrency: int, requests: int) -> dict[str, float]:
    latencies: list[float] = []
    batch_sizes: list[int] = []
    counter = iter(range(requests))

    async def worker() -> None:
        for index in counter:
            t0 = time.perf_counter()
            batch_sizes.append(await send(images[index % len(images)]))
            latencies.append(time.perf_counter() - t0)

    for image in images[: max(2, concurrency)]:  # warm the connections
        await send(image)
    started = time.perf_counter()
    await asyncio.gather(*(worker() for _ in range(concurrency)))
    wall = time.perf_counter() - started
    return {"throughput": requests / wall, "p50": percentile(latencies, 50) * 1000,
            "p99": percentile(latencies, 99) * 1000, "mean_batch": statistics.fmean(batch_sizes)}


async def bench_http(url: str, images: list[bytes], concurrency: int, requests: int) -> dict[str, float]:
    import httpx

    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=300, limits=limits) as client:

        async def send(image: bytes) -> int:
            response = await client.post("/complete", content=image, headers={"content-type": "image/png"})
            response.raise_for_status()
            return response.json()["metrics"]["batch_size"]

        return await closed_loop(send, images, concurrency, requests)


async def bench_grpc(address: str, images: list[bytes], concurrency: int, requests: int) -> dict[str, float]:
    import grpc

    from service.grpc_gen import fishdreamer_pb2 as pb
    from service.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
    from service.grpc_server import CLIENT_OPTIONS

    async with grpc.aio.insecure_channel(address, options=CLIENT_OPTIONS) as channel:
        stub = pb_grpc.FishDreamerStub(channel)

        async def send(image: bytes) -> int:
            return (await stub.Complete(pb.CompleteRequest(image=image), timeout=300)).metrics.batch_size

        return await closed_loop(send, images, concurrency, requests)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: embedded, else seeded compact)")
    parser.add_argument("--size", type=int, default=512, help="model size of the seeded stand-in weights")
    parser.add_argument("--image", default="640x480", help="input image WxH (default 640x480)")
    parser.add_argument("--images", type=int, default=16, help="distinct images (default 16)")
    parser.add_argument("--concurrency", nargs="+", type=int, default=[1, 4, 16])
    parser.add_argument("--requests", type=int, default=32, help="requests per measurement (default 32)")
    parser.add_argument("--max-batch-size", type=int, default=0,
                        help="the service's max batch; 0 = its auto default on the CPU (default)")
    parser.add_argument("--max-batch-delay-ms", type=float, default=5.0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads, both sides (default 1)")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved repetitions; medians are shown")
    parser.add_argument("--transports", nargs="+", default=["http", "grpc"], choices=["http", "grpc"])
    args = parser.parse_args()
    if not args.max_batch_size:  # what `fishdreamer serve` picks on the CPU this bench pins it to
        from service.settings import ServiceSettings

        args.max_batch_size = ServiceSettings().batch_size_for("cpu")

    width, height = (int(v) for v in args.image.lower().split("x"))
    images = fisheye_images(args.images, width, height)
    with tempfile.TemporaryDirectory() as tmp:
        weights = args.weights
        source = weights or "embedded default"
        if weights is None and not (EMBEDDED_DEFAULT / TENSORS_FILE).exists():
            import torch

            from model.config import create_model, get_config
            from model.weights import save_weights

            torch.manual_seed(0)
            config = get_config("fishdreamer-compact", img_size=args.size)
            weights = str(save_weights(create_model(config), config, Path(tmp) / "w", {"source": "bench, seeded"}))
            source = f"seeded untrained fishdreamer-compact @ {args.size}"
        batch_sizes = sorted({1, 2, 4, 8, args.max_batch_size})
        print(f"weights: {source}; images {width}x{height}; {args.threads} torch threads; "
              f"max batch {args.max_batch_size}, delay {args.max_batch_delay_ms} ms; {args.requests} requests each",
              flush=True)
        predictor = load_predictor(weights, args.threads)
        process, url, address = start_server(weights, args)
        rounds: list[list[tuple[str, str, dict[str, float]]]] = []
        try:
            for round_index in range(args.rounds):  # rounds interleave both sides: shared-machine noise hits both
                in_process = bench_in_process(predictor, images, batch_sizes, args.requests, 4096 * 4096)
                rows = [("in-process", f"batch {b}", r) for b, r in in_process.items()]
                for transport in args.transports:
                    for concurrency in args.concurrency:
                        runner = bench_http(url, images, concurrency, args.requests) if transport == "http" else (
                            bench_grpc(address, images, concurrency, args.requests))
                        rows.append((transport, f"c={concurrency}", asyncio.run(runner)))
                rounds.append(rows)
                print(f"round {round_index + 1}/{args.rounds} done", flush=True)
        finally:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=120)

    # Median over rounds, row by row.
    rows = [(path, load, {key: statistics.median(r[i][2][key] for r in rounds) for key in rounds[0][i][2]})
            for i, (path, load, _) in enumerate(rounds[0])]
    in_process = {int(load.split()[-1]): r for path, load, r in rows if path == "in-process"}
    best = max(in_process.values(), key=lambda r: r["throughput"])
    print()
    print(f"| {'path':<10} | {'load':<8} | {'frames/s':>8} | {'p50 ms':>8} | {'p99 ms':>8} | {'mean batch':>10} | "
          f"{'served/best':>11} | {'+ms@c1':>7} |")
    print("|" + "|".join("-" * (w + 2) for w in (10, 8, 8, 8, 8, 10, 11, 7)) + "|")
    for path, load, r in rows:
        ratio = f"{r['throughput'] / best['throughput']:.2f}" if path != "in-process" else ""
        added = f"{r['p50'] - in_process[1]['p50']:+.1f}" if load == "c=1" else ""
        batch = f"{r.get('mean_batch', int(load.split()[-1]) if path == 'in-process' else 0):.2f}"
        print(f"| {path:<10} | {load:<8} | {r['throughput']:>8.2f} | {r['p50']:>8.1f} | {r['p99']:>8.1f} | "
              f"{batch:>10} | {ratio:>11} | {added:>7} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
