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
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.loadgen import fisheye_images, percentile, start_fishdreamer, weights_for_bench  # noqa: E402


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
        weights, source = weights_for_bench(args.weights, args.size, Path(tmp))
        batch_sizes = sorted({1, 2, 4, 8, args.max_batch_size})
        print(f"weights: {source}; images {width}x{height}; {args.threads} torch threads; "
              f"max batch {args.max_batch_size}, delay {args.max_batch_delay_ms} ms; {args.requests} requests each",
              flush=True)
        predictor = load_predictor(weights, args.threads)
        served = start_fishdreamer(weights, torch_threads=args.threads, max_batch_size=args.max_batch_size,
                                   max_batch_delay_ms=args.max_batch_delay_ms, max_queue=256)
        url, address = served.url, served.grpc_address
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
            served.stop()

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
