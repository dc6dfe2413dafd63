"""Real camera frames through the service: per-stage CPU, around-model / inference, served frames/s.

    .venv/bin/python bench/bench_service.py                                    # 1280x960, JPEG + PNG
    .venv/bin/python bench/bench_service.py --input-size 1920x1080 --formats jpeg
    .venv/bin/python bench/bench_service.py --baseline HEAD~5                  # the speed-up as a ratio
    .venv/bin/python bench/bench_service.py --outputs jpeg                     # opt-in JPEG completed image

Inputs are SynthStreet-BF val scenes through the release's fisheye distortion, observed inside a
centred circle (diameter = the short side) and black outside it, sent as a camera would (JPEG q90)
or as PNG. Three measurements, on the same frames:

1. In-process, sequential, one frame at a time: CPU ms of each stage (``time.thread_time``: the
   work itself, not the waiting on a shared machine), the model's wall ms, and their ratio.
2. Served: a real ``fishdreamer serve`` on loopback, closed-loop clients at each concurrency
   over HTTP and gRPC: frames/s, p50/p99, the replies' own stage timings (median), and the server
   process' CPU ms per frame (all its threads, from /proc): on a shared machine frames/s follow the
   share of the cores the server got, CPU per frame does not.
3. ``--baseline REF``: the same served measurement against REF's code (``git archive`` into a
   temporary folder, the same weights and the same venv), so "frames/s now / REF" is measured in
   one run. Only one server is up at a time (each round starts and stops them in turn, the order
   alternating between rounds), so neither takes cores or cache from the other.

"+ms@c1" is the served p50 at concurrency 1 minus the in-process p50, both with the server's inference
thread count (``--threads``, default: what the server picks). Not a test: it prints tables.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.loadgen import camera_frames, percentile, start_fishdreamer, weights_for_bench  # noqa: E402

AROUND = ("decode", "prepare", "postprocess", "encode")  # the stages that are not the model
OUTPUT_CHOICES = {  # --outputs: what the caller asks for (default = the service's defaults)
    "default": {},
    "jpeg": {"image_format": "jpeg"},
    "webp": {"image_format": "webp"},
    "palette": {"label_format": "palette"},
    "jpeg+palette": {"image_format": "jpeg", "label_format": "palette"},
}


# --- in-process, per-stage CPU ---------------------------------------------------------------------
def bench_in_process(predictor: Any, images: list[bytes], outputs: dict[str, str], repeats: int) -> dict[str, float]:
    """Median per-stage CPU ms (decode, prepare, postprocess, encode), inference wall ms, frame wall ms."""
    from service.core.batcher import InferenceResult
    from service.core.pipeline import (
        CompletionRequest,
        OutputOptions,
        decode_stage,
        encode_stage,
        finish_stage,
        prepare_stage,
        summarize_stage,
    )

    options = OutputOptions(**outputs)
    size = predictor.spec.input_size
    samples: dict[str, list[float]] = {key: [] for key in (*AROUND, "inference", "inference_cpu", "frame")}

    def one(data: bytes) -> dict[str, float]:
        cpu: dict[str, float] = {}
        wall0 = time.perf_counter()
        t = time.thread_time()
        request = CompletionRequest(image=data, outputs=options)
        decoded = decode_stage(request, 4096 * 4096, size)
        cpu["decode"], t = time.thread_time() - t, time.thread_time()
        prepared = prepare_stage(predictor, decoded, None)
        cpu["prepare"] = time.thread_time() - t
        w, process_cpu = time.perf_counter(), time.process_time()
        images_out, logits = predictor.run_batch(prepared.model_input[None])
        cpu["inference"] = time.perf_counter() - w  # wall
        cpu["inference_cpu"] = time.process_time() - process_cpu  # every thread of this process: the runtime's
        t = time.thread_time()
        completion = finish_stage(predictor, prepared, InferenceResult(images_out[0], logits[0], 1, 0, 0))
        summarize_stage(predictor, completion, decoded)
        cpu["postprocess"], t = time.thread_time() - t, time.thread_time()
        encode_stage(completion, options)
        cpu["encode"] = time.thread_time() - t
        cpu["frame"] = time.perf_counter() - wall0
        return cpu

    one(images[0])  # warm-up
    for _ in range(repeats):
        for data in images:
            for key, value in one(data).items():
                samples[key].append(value * 1000.0)
    return {key: statistics.median(values) for key, values in samples.items()}


# --- served ----------------------------------------------------------------------------------------
def process_counters(pid: int) -> tuple[float, float, int]:
    """(user CPU s, system CPU s, minor page faults) of a process, all threads, from /proc (proc(5)).

    CPU per frame does not depend on how much of a shared machine the process got."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tick, int(fields[12]) / tick, int(fields[7])


async def closed_loop(send, images: list[bytes], concurrency: int, requests: int, pid: int) -> dict[str, float]:
    latencies: list[float] = []
    replies: list[dict[str, Any]] = []
    counter = iter(range(requests))

    async def worker() -> None:
        for index in counter:
            t0 = time.perf_counter()
            replies.append(await send(images[index % len(images)]))
            latencies.append(time.perf_counter() - t0)

    for image in images[: max(2, min(concurrency, len(images)))]:  # warm the connections
        await send(image)
    replies.clear()
    started, before = time.perf_counter(), process_counters(pid)
    await asyncio.gather(*(worker() for _ in range(concurrency)))
    wall = time.perf_counter() - started
    after = process_counters(pid)
    row = {
        "throughput": requests / wall,
        "cpu_ms": (after[0] + after[1] - before[0] - before[1]) * 1000.0 / requests,
        "sys_ms": (after[1] - before[1]) * 1000.0 / requests,
        "faults": (after[2] - before[2]) / requests,
        "p50": percentile(latencies, 50) * 1000,
        "p99": percentile(latencies, 99) * 1000,
        "mean_batch": statistics.fmean(r["batch_size"] for r in replies),
    }
    for key in (*AROUND, "inference"):
        row[key] = statistics.median(r["timings_ms"][key] for r in replies)
    return row


async def bench_http(
    url: str, images: list[bytes], content_type: str, outputs: dict[str, str], concurrency: int, requests: int, pid: int
) -> dict[str, float]:
    import httpx

    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=600, limits=limits) as client:

        async def send(image: bytes) -> dict[str, Any]:
            response = await client.post(
                "/complete", content=image, params=outputs, headers={"content-type": content_type}
            )
            response.raise_for_status()
            return response.json()["metrics"]

        return await closed_loop(send, images, concurrency, requests, pid)


async def bench_grpc(
    address: str, images: list[bytes], outputs: dict[str, str], concurrency: int, requests: int, pid: int
) -> dict[str, float]:
    import grpc
    from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
    from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

    from service.grpc.server import CLIENT_OPTIONS

    async with grpc.aio.insecure_channel(address, options=CLIENT_OPTIONS) as channel:
        stub = pb_grpc.FishDreamerStub(channel)

        async def send(image: bytes) -> dict[str, Any]:
            metrics = (await stub.Complete(pb.CompleteRequest(image=image, **outputs), timeout=600)).metrics
            timings = {key: getattr(metrics.timings_ms, key) for key in (*AROUND, "inference")}
            return {"batch_size": metrics.batch_size, "timings_ms": timings}

        return await closed_loop(send, images, concurrency, requests, pid)


def baseline_tree(ref: str, scratch: Path) -> Path:
    """REF's files in a folder of their own (``git archive``: reads the repository, changes nothing)."""
    archive = scratch / "baseline.tar"
    subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", "-o", str(archive), ref], check=True)
    tree = scratch / "baseline"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    if (tree / "scripts" / "gen_proto").is_file():  # REF's stubs may need another protobuf than this venv's
        subprocess.run([sys.executable, str(tree / "scripts" / "gen_proto")], check=True, cwd=tree)
    return tree


def start_server(weights: str, tree: Path, settings: dict[str, object]):
    return start_fishdreamer(weights, tree=tree, max_queue=256, request_timeout_s=600, **settings)


def serve_rows(
    code: str, served: Any, name: str, images: list[bytes], content_type: str, outputs: dict[str, str], args: Any
) -> list[tuple[str, str, str, str, dict[str, float]]]:
    """Every transport x concurrency measurement of one server on one input format."""
    rows = []
    for transport in args.transports:
        for concurrency in args.concurrency:
            pid = served.process.pid
            runner = (
                bench_http(served.url, images, content_type, outputs, concurrency, args.requests, pid)
                if transport == "http"
                else bench_grpc(served.grpc_address, images, outputs, concurrency, args.requests, pid)
            )
            r = asyncio.run(runner)
            rows.append((code, name, transport, f"c={concurrency}", r))
            print(
                f"  {code:<8} {name} {transport} c={concurrency}: "
                f"{r['throughput']:.2f} frames/s, p50 {r['p50']:.0f} ms",
                flush=True,
            )
    return rows


# --- output ----------------------------------------------------------------------------------------
def print_stage_table(rows: list[tuple[str, dict[str, float]]]) -> None:
    print("\nIn-process, one frame at a time: CPU ms per stage (median); the model in CPU ms and wall ms")
    print(
        f"| {'input':<14} | {'decode':>6} | {'prepare':>7} | {'post':>6} | {'encode':>6} | {'around':>6} | "
        f"{'model CPU':>9} | {'around/model CPU':>16} | {'model wall':>10} | {'frame wall':>10} |"
    )
    print("|" + "|".join("-" * (w + 2) for w in (14, 6, 7, 6, 6, 6, 9, 16, 10, 10)) + "|")
    for name, r in rows:
        around = sum(r[key] for key in AROUND)
        print(
            f"| {name:<14} | {r['decode']:>6.1f} | {r['prepare']:>7.1f} | {r['postprocess']:>6.1f} | "
            f"{r['encode']:>6.1f} | {around:>6.1f} | {r['inference_cpu']:>9.1f} | "
            f"{around / r['inference_cpu']:>16.2f} | {r['inference']:>10.1f} | {r['frame']:>10.1f} |"
        )


def print_served_table(
    rows: list[tuple[str, str, str, str, dict[str, float]]], in_process: dict[str, float], baseline: bool
) -> None:
    print("\nServed (closed loop; replies' stage timings are wall ms, medians)")
    header = [
        "code",
        "input",
        "transport",
        "load",
        "frames/s",
        "p50 ms",
        "p99 ms",
        "batch",
        "around ms",
        "model ms",
        "around/model",
        "+ms@c1",
        "server CPU ms/frame",
        "of it system ms",
        "page faults/frame",
    ]
    if baseline:
        header += ["frames/s now/baseline", "CPU/frame baseline/now"]
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    reference = {(i, t, c): r for code, i, t, c, r in rows if code == "baseline"}
    for code, name, transport, load, r in rows:
        around = sum(r[key] for key in AROUND)
        added = f"{r['p50'] - in_process[name]:+.1f}" if load == "c=1" and code == "now" and name in in_process else ""
        cells = [
            code,
            name,
            transport,
            load,
            f"{r['throughput']:.2f}",
            f"{r['p50']:.0f}",
            f"{r['p99']:.0f}",
            f"{r['mean_batch']:.2f}",
            f"{around:.0f}",
            f"{r['inference']:.0f}",
            f"{around / r['inference']:.2f}" if r["inference"] else "",
            added,
            f"{r['cpu_ms']:.0f}",
            f"{r['sys_ms']:.1f}",
            f"{r['faults']:.0f}",
        ]
        if baseline:
            base = reference.get((name, transport, load))
            now = code == "now" and base
            cells.append(f"{r['throughput'] / base['throughput']:.2f}" if now else "")
            cells.append(f"{base['cpu_ms'] / r['cpu_ms']:.2f}" if now and r["cpu_ms"] else "")
        print("| " + " | ".join(cells) + " |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: embedded, else seeded compact)")
    parser.add_argument("--size", type=int, default=256, help="model size of the seeded stand-in weights")
    parser.add_argument("--input-size", default="1280x960", help="camera frame WxH (default 1280x960)")
    parser.add_argument("--formats", nargs="+", default=["jpeg", "png"], choices=["jpeg", "png"])
    parser.add_argument("--images", type=int, default=6, help="distinct frames per format (default 6)")
    parser.add_argument("--outputs", default="default", choices=list(OUTPUT_CHOICES))
    parser.add_argument("--concurrency", nargs="+", type=int, default=[1, 16])
    parser.add_argument("--requests", type=int, default=32, help="requests per measurement (default 32)")
    parser.add_argument("--repeats", type=int, default=2, help="in-process passes over the frames (default 2)")
    parser.add_argument("--runtime", default="auto", help="the current code's --runtime (default auto)")
    parser.add_argument("--threads", type=int, default=0, help="inference threads, both servers; 0 = auto/default")
    parser.add_argument("--max-batch-size", type=int, default=0, help="0 = each server's auto default")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved repetitions; medians are shown")
    parser.add_argument("--transports", nargs="+", default=["http", "grpc"], choices=["http", "grpc"])
    parser.add_argument("--baseline", metavar="REF", help="also serve REF's code (a git ref) in the same run")
    parser.add_argument("--skip-in-process", action="store_true")
    args = parser.parse_args()

    width, height = (int(v) for v in args.input_size.lower().split("x"))
    outputs = OUTPUT_CHOICES[args.outputs]
    print(f"rendering {args.images} camera frames {width}x{height} per format ...", flush=True)
    inputs = {fmt: camera_frames(args.images, width, height, fmt) for fmt in args.formats}
    content_types = {"jpeg": "image/jpeg", "png": "image/png"}
    import httpx

    with tempfile.TemporaryDirectory() as tmp:
        weights, source = weights_for_bench(args.weights, args.size, Path(tmp))
        common = {"max_batch_size": args.max_batch_size, "torch_threads": args.threads}
        trees = {"now": (REPO, {**common, "runtime": args.runtime})}
        if args.baseline:
            trees["baseline"] = (baseline_tree(args.baseline, Path(tmp)), common)
        in_process: dict[str, dict[str, float]] = {}
        if not args.skip_in_process:
            from model.predictor import Predictor
            from service.core.settings import ServiceSettings

            # the server's own inference thread count, so "+ms@c1" is the service's cost, not a thread choice
            threads = args.threads or ServiceSettings(weights=weights).inference_threads
            predictor = Predictor.load(weights, runtime=args.runtime, device="cpu", threads=threads)
            print(
                f"in-process runtime: {predictor.spec.runtime} {predictor.spec.precision} "
                f"({predictor.spec.runtime_selection}), {threads} inference thread(s)",
                flush=True,
            )
            for fmt, images in inputs.items():
                in_process[f"{fmt} {width}x{height}"] = bench_in_process(predictor, images, outputs, args.repeats)
            del predictor
        rounds: list[list[tuple[str, str, str, str, dict[str, float]]]] = []
        for round_index in range(args.rounds):
            rows = []
            order = list(trees.items()) if round_index % 2 == 0 else list(trees.items())[::-1]
            for code, (tree, settings) in order:  # one server up at a time: nothing else shares the cores
                served = start_server(weights, tree, settings)
                try:
                    if round_index == 0 and code == "now":
                        selection = httpx.get(served.url + "/v1/model").json().get("runtime_selection")
                        print(f"served runtime: {selection}", flush=True)
                    for fmt, images in inputs.items():
                        name = f"{fmt} {width}x{height}"
                        rows += serve_rows(code, served, name, images, content_types[fmt], outputs, args)
                finally:
                    served.stop()
            # the same row order in every round, "now" before "baseline" in each measurement
            rounds.append(sorted(rows, key=lambda row: (row[1], row[2], int(row[3][2:]), row[0] != "now")))
    rows = [
        (code, name, transport, load, {key: statistics.median(r[i][4][key] for r in rounds) for key in rounds[0][i][4]})
        for i, (code, name, transport, load, _) in enumerate(rounds[0])
    ]
    print(
        f"\nweights: {source}; frames {width}x{height}; outputs {args.outputs} {outputs or ''}; "
        f"runtime now={args.runtime}{', baseline=' + args.baseline if args.baseline else ''}; "
        f"{args.requests} requests per row, {args.rounds} round(s)"
    )
    if in_process:
        print_stage_table(list(in_process.items()))
    print_served_table(rows, {name: r["frame"] for name, r in in_process.items()}, bool(args.baseline))
    return 0


if __name__ == "__main__":
    sys.exit(main())
