#!/usr/bin/env python3
"""KServe v2 through tritonclient vs our own API, in one run, against one ``fishdreamer serve``.

    .venv/bin/python bench/bench_v2.py                       # c=1 and c=16, 64 requests each, 2 rounds
    .venv/bin/python bench/bench_v2.py --requests 16 --rounds 1 --concurrency 1 4   # a smoke run

Four clients take turns on the same server, round after round (shared-machine noise hits all):
``POST /complete`` (httpx) and ``POST /v2/models/fishdreamer/infer`` (tritonclient.http.aio, binary
tensors) on the HTTP port; ``fishdreamer.v1.FishDreamer/Complete`` (grpc.aio) and
``inference.GRPCInferenceService/ModelInfer`` (tritonclient.grpc.aio) on the gRPC port. Every side
asks for the same outputs (completed image, label, label colour as PNG). The table shows medians over
the rounds, v2's throughput as a ratio of ours on the same port, and at c=1 the latency v2 adds.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from loadgen import closed_loop, fisheye_images, start_fishdreamer, weights_for_bench

MODEL = "fishdreamer"


def _frames_batch(parameters: dict) -> int:
    return json.loads(parameters["frames"])[0]["metrics"]["batch_size"]


async def run_ours_http(url: str, images: list[bytes], concurrency: int, requests: int, max_s: float):
    import httpx

    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=300, limits=limits) as client:

        async def send(index: int) -> tuple[bool, int, str]:
            response = await client.post("/complete", content=images[index], headers={"content-type": "image/png"})
            if response.status_code != 200:
                return False, 0, response.text[:200]
            return True, response.json()["metrics"]["batch_size"], ""

        return await closed_loop(send, len(images), concurrency, requests, max_s)


async def run_v2_http(url: str, images: list[bytes], concurrency: int, requests: int, max_s: float):
    import tritonclient.http.aio as triton_http

    client = triton_http.InferenceServerClient(url.removeprefix("http://"), conn_limit=concurrency, conn_timeout=300)
    try:

        async def send(index: int) -> tuple[bool, int, str]:
            tensor = triton_http.InferInput("IMAGE", [1], "BYTES")
            tensor.set_data_from_numpy(np.array([images[index]], dtype=np.object_))
            try:
                result = await client.infer(MODEL, [tensor])
            except Exception as exc:  # a failure is counted, not raised: the table says how many
                return False, 0, str(exc)[:200]
            return True, _frames_batch(result.get_response()["parameters"]), ""

        return await closed_loop(send, len(images), concurrency, requests, max_s)
    finally:
        await client.close()


async def run_ours_grpc(address: str, images: list[bytes], concurrency: int, requests: int, max_s: float):
    import grpc
    from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
    from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

    from service.grpc.server import CLIENT_OPTIONS

    async with grpc.aio.insecure_channel(address, options=CLIENT_OPTIONS) as channel:
        stub = pb_grpc.FishDreamerStub(channel)

        async def send(index: int) -> tuple[bool, int, str]:
            try:
                reply = await stub.Complete(pb.CompleteRequest(image=images[index]), timeout=300)
            except grpc.RpcError as exc:
                return False, 0, f"{exc.code().name}: {exc.details()}"
            return True, reply.metrics.batch_size, ""

        return await closed_loop(send, len(images), concurrency, requests, max_s)


async def run_v2_grpc(address: str, images: list[bytes], concurrency: int, requests: int, max_s: float):
    import tritonclient.grpc.aio as triton_grpc

    client = triton_grpc.InferenceServerClient(address)
    try:

        async def send(index: int) -> tuple[bool, int, str]:
            tensor = triton_grpc.InferInput("IMAGE", [1], "BYTES")
            tensor.set_data_from_numpy(np.array([images[index]], dtype=np.object_))
            try:
                result = await client.infer(MODEL, [tensor], client_timeout=300)
            except Exception as exc:
                return False, 0, str(exc)[:200]
            parameters = {k: v.string_param for k, v in result.get_response().parameters.items()}
            return True, _frames_batch(parameters), ""

        return await closed_loop(send, len(images), concurrency, requests, max_s)
    finally:
        await client.close()


SIDES = {  # (port, api) → runner
    ("http", "ours"): run_ours_http,
    ("http", "v2"): run_v2_http,
    ("grpc", "ours"): run_ours_grpc,
    ("grpc", "v2"): run_v2_grpc,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: embedded, else seeded compact)")
    parser.add_argument("--size", type=int, default=512, help="model size of the seeded stand-in weights")
    parser.add_argument("--image", default="640x480", help="input image WxH (default 640x480)")
    parser.add_argument("--images", type=int, default=16, help="distinct images (default 16)")
    parser.add_argument("--concurrency", nargs="+", type=int, default=[1, 16])
    parser.add_argument("--requests", type=int, default=64, help="requests per measurement (default 64)")
    parser.add_argument("--max-seconds", type=float, default=600.0, help="cap per measurement (default 600)")
    parser.add_argument("--max-batch-size", type=int, default=0, help="0 = the service's auto default (CPU: 2)")
    parser.add_argument("--max-batch-delay-ms", type=float, default=5.0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the server (default 1)")
    parser.add_argument(
        "--runtime", default="torch", help="the server's runtime (default torch; both APIs share it either way)"
    )
    parser.add_argument("--rounds", type=int, default=2, help="interleaved repetitions; medians are shown")
    args = parser.parse_args()

    width, height = (int(v) for v in args.image.lower().split("x"))
    images = fisheye_images(args.images, width, height)
    results: dict[tuple[str, str, int], list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        weights, source = weights_for_bench(args.weights, args.size, Path(tmp))
        settings = {
            "torch_threads": args.threads,
            "runtime": args.runtime,
            "max_batch_delay_ms": args.max_batch_delay_ms,
            "max_queue": 256,
        }
        if args.max_batch_size:
            settings["max_batch_size"] = args.max_batch_size
        print(
            f"weights: {source}; images {width}x{height}; {args.runtime}, {args.threads} thread(s); max batch "
            f"{args.max_batch_size or 'auto'}, delay {args.max_batch_delay_ms} ms; {args.requests} requests per "
            f"measurement, {args.rounds} round(s)",
            flush=True,
        )
        served = start_fishdreamer(weights, **settings)
        try:
            for round_index in range(args.rounds):
                for concurrency in args.concurrency:
                    for (port, api), runner in SIDES.items():
                        target = served.url if port == "http" else served.grpc_address
                        load = asyncio.run(runner(target, images, concurrency, args.requests, args.max_seconds))
                        summary = load.summary()
                        if load.failures:
                            print(
                                f"  {port}/{api} c={concurrency}: {len(load.failures)} failed, e.g. {load.failures[0]}",
                                flush=True,
                            )
                        results.setdefault((port, api, concurrency), []).append(summary)
                print(f"round {round_index + 1}/{args.rounds} done", flush=True)
        finally:
            served.stop()

    median = {key: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for key, runs in results.items()}
    print()
    print("| port | API | load | frames/s | p50 ms | p99 ms | mean batch | failed | v2/ours frames/s | v2 +ms p50 |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for concurrency in args.concurrency:
        for port in ("http", "grpc"):
            ours = median[(port, "ours", concurrency)]
            for api in ("ours", "v2"):
                r = median[(port, api, concurrency)]
                ratio = f"{r['throughput'] / ours['throughput']:.2f}" if api == "v2" else ""
                added = f"{r['p50'] - ours['p50']:+.1f}" if api == "v2" else ""
                name = {"ours": "POST /complete" if port == "http" else "Complete", "v2": "v2 (tritonclient)"}[api]
                print(
                    f"| {port} | {name} | c={concurrency} | {r['throughput']:.2f} | {r['p50']:.1f} | "
                    f"{r['p99']:.1f} | {r['mean_batch']:.2f} | {int(r['failed'])} | {ratio} | {added} |"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
