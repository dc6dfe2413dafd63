"""Overload soak with mixed frame sizes and hostile clients: twice the sustainable rate against
``fishdreamer serve``, every accepted answer checked, memory against a bound measured for the mix.

    .venv/bin/python bench/bench_soak.py                                            # full: 60 s at 2x
    .venv/bin/python bench/bench_soak.py --duration 20 --calibrate-seconds 8 --mix 640x480:1  # short

1. Start the server (--max-queue, --max-request-memory-mib, short header/body timeouts, one torch
   thread), warm it up, check answers. Inputs are a mix of sizes (--mix, default 640×480 : 1920×1080 :
   4096×4096 = 6 : 3 : 1 by count).
2. Sustainable rate R: closed-loop throughput over the mix at concurrency 2 × max batch.
3. Warm idle RSS of the server (the RSS one idle connection costs was measured at start: 200 opened);
   the peak-RSS mark is reset (Linux clear_refs) right here.
4. Open loop at --factor × R (default 2) for --duration seconds over the mix, each answer classified
   (200 accepted / 429 rejected / other) and every accepted one checked (observed pixels preserved
   exactly), while hostile clients run beside it: slow bodies (1 byte/s, reopened when cut off),
   idle connections (reopened when closed), CompleteStreams that never read their answers, an HTTP/2
   rapid reset (HEADERS + RST_STREAM bursts on the gRPC port) and idle gRPC connections (reopened
   when the server closes them).
5. Memory bound, for the mix: idle RSS + what the server accounted at its peak (the body buffer and
   the admitted requests' memory, from its own gauges) + what is deliberately not accounted (the
   open HTTP and gRPC connections, and each unread stream's window of frames and answers). The accounting itself
   is checked against a traced measurement: one request of each size through every stage under
   tracemalloc (plus Pillow's untraced decode buffer and the answer as HTTP holds it) must not
   exceed what ``service.core.memory.request_footprint`` charges for it.
6. The server must still be ready, answer correctly, and exit 0 on SIGTERM.

Loopback only, bounded in time and count. Not a test: it prints numbers and PASS/FAIL lines.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import sys
import tempfile
import threading
import time
import tracemalloc
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.loadgen import (  # noqa: E402
    ImageChecker,
    LoadResult,
    closed_loop,
    fisheye_images,
    percentile,
    reset_peak_rss,
    rss_mib,
    start_fishdreamer,
    weights_for_bench,
)

MIB = 1024 * 1024
PNG = {"content-type": "image/png"}


def measured_footprint(weights: str, image: bytes, answer_bytes: int) -> list[tuple[str, int]]:
    """Bytes one request holds at its largest, stage by stage as the service runs it (no model call:
    the network's outputs are stand-in arrays of the real shapes)."""
    from PIL import Image

    from model.weights import read_weights_info
    from service.core.pipeline import CompletionRequest, OutputOptions, decode_stage, encode_stage, summarize_stage

    class _Shapes:  # what prepare/finish need from a predictor, without loading the model
        def __init__(self, size: int) -> None:
            from model.postprocess import finish_frame
            from model.preprocess import prepare_decoded

            self.size, self._prepare, self._finish = size, prepare_decoded, finish_frame

        def prepare(self, decoded_frame, circle, camera=None):
            return self._prepare(decoded_frame, self.size, circle)

        def finish(self, prepared, out_image, logits):
            return self._finish(prepared, out_image, logits)

    info = read_weights_info(weights)
    size, classes = info.input_size, info.config.num_classes
    shapes = _Shapes(size)
    rng = np.random.default_rng(0)
    tracemalloc.start()
    body = bytes(bytearray(image))  # the request body as the server holds it
    decoded = decode_stage(CompletionRequest(image=body), 4096 * 4096, size)
    prepared = shapes.prepare(decoded.frame, None)
    outputs = rng.random((3, size, size), dtype=np.float32), rng.standard_normal((classes, size, size), np.float32)
    completion = shapes.finish(prepared, *outputs)
    summarize_stage(shapes, completion, decoded)
    encoded = encode_stage(completion, OutputOptions())
    traced_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert encoded.completed_image_png
    width, height = Image.open(io.BytesIO(image)).size
    return [
        ("every stage, traced (body, arrays, model input/outputs, completion, PNGs)", traced_peak),
        ("Pillow's decoded image (untraced), W×H×3", width * height * 3),
        ("the answer held twice (base64 dict + JSON body)", 2 * answer_bytes),
    ]


async def slow_bodies(port: int, count: int, stop: asyncio.Event, cut_off: Counter[str]) -> None:
    """``count`` uploads declaring 1 MB and sending 1 byte/s; each one cut off is opened again."""

    async def one() -> None:
        while not stop.is_set():
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(
                b"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 1000000\r\n\r\n"
            )
            try:
                while not stop.is_set():
                    writer.write(b"\0")
                    await writer.drain()
                    try:
                        answer = await asyncio.wait_for(reader.read(200), 1.0)
                    except asyncio.TimeoutError:
                        continue
                    cut_off[answer.split(b"\r\n")[0].decode(errors="replace") or "closed"] += 1
                    break
            except (ConnectionError, OSError):
                cut_off["reset"] += 1
            finally:
                writer.close()

    await asyncio.gather(*(one() for _ in range(count)))


async def idle_connections(port: int, count: int, stop: asyncio.Event, closed: Counter[str]) -> None:
    """``count`` connections that never send a byte; each one the server closes is opened again."""

    async def one() -> None:
        while not stop.is_set():
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            try:
                while not stop.is_set():
                    try:
                        await asyncio.wait_for(reader.read(200), 1.0)
                    except asyncio.TimeoutError:
                        continue
                    closed["closed by the server"] += 1
                    break
            except (ConnectionError, OSError):
                closed["reset"] += 1
            finally:
                writer.close()

    await asyncio.gather(*(one() for _ in range(count)))


async def unread_streams(address: str, count: int, frame: bytes, stop: asyncio.Event, written: Counter[str]) -> None:
    """``count`` CompleteStreams that send frames and never read an answer (64 KiB receive window)."""
    import grpc
    from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
    from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

    from service.grpc.server import CLIENT_OPTIONS

    options = [*CLIENT_OPTIONS, ("grpc.http2.bdp_probe", 0), ("grpc.http2.lookahead_bytes", 65536)]

    async def one(stream: int) -> None:
        async with grpc.aio.insecure_channel(address, options=options) as channel:
            call = pb_grpc.FishDreamerStub(channel).CompleteStream()
            index = 0
            while not stop.is_set():
                message = pb.StreamFrame(frame_id=f"{stream}-{index}", request=pb.CompleteRequest(image=frame))
                write = asyncio.ensure_future(call.write(message))  # never cancelled: that would end the call
                while not write.done() and not stop.is_set():
                    if not (await asyncio.wait({write}, timeout=1.0))[0]:
                        written["seconds a write was blocked (back-pressure)"] += 1
                if not write.done():
                    break
                try:
                    write.result()
                except (grpc.aio.AioRpcError, asyncio.InvalidStateError) as error:
                    written[f"stream ended: {error}"[:60]] += 1
                    return
                written["frames written"] += 1
                index += 1
            call.cancel()

    await asyncio.gather(*(one(stream) for stream in range(count)))


async def rapid_resets(port: int, per_second: int, stop: asyncio.Event, tally: Counter[str]) -> None:
    """Every second, a fresh HTTP/2 connection sends ``per_second`` Health/Check HEADERS each reset at once."""
    from tests.h2_raw import CANCEL, END_HEADERS, HEADERS, RST_STREAM, RawH2, frame, grpc_request_headers

    head = grpc_request_headers("/grpc.health.v1.Health/Check")
    reset = CANCEL.to_bytes(4, "big")

    def burst() -> None:
        connection = RawH2("127.0.0.1", port)
        try:
            connection.pump(0.2)
            for _ in range(max(1, per_second // 500)):
                batch = b""
                for _ in range(min(500, per_second)):
                    stream = connection.new_stream()
                    batch += frame(HEADERS, END_HEADERS, stream, head) + frame(RST_STREAM, 0, stream, reset)
                if not connection.send(batch):
                    tally["connection closed by the server"] += 1
                    return
                tally["HEADERS + RST_STREAM sent"] += min(500, per_second)
                connection.pump(0.0)
            connection.pump(0.2)
            tally["streams refused by the server"] += len(connection.resets)
            tally["GOAWAY"] += connection.goaway
        finally:
            connection.close()

    while per_second and not stop.is_set():
        started = time.monotonic()
        await on_own_thread(burst)
        await asyncio.sleep(max(0.0, 1.0 - (time.monotonic() - started)))


async def on_own_thread(work: Callable[[], None]) -> None:
    """``work()`` on a thread of its own: blocking raw-socket clients must not take the default executor's few
    threads (the soak's answer checks run there)."""
    done = asyncio.get_running_loop().create_future()

    def run() -> None:
        try:
            work()
        finally:
            done.get_loop().call_soon_threadsafe(done.set_result, None)

    threading.Thread(target=run, daemon=True).start()
    await done


async def idle_grpc_connections(port: int, count: int, stop: asyncio.Event, closed: Counter[str]) -> None:
    """``count`` HTTP/2 connections that open (preface + SETTINGS) and start no call; reopened when closed."""
    from tests.h2_raw import RawH2

    def hold() -> None:
        while not stop.is_set():
            connection = RawH2("127.0.0.1", port)
            try:
                while not stop.is_set() and not connection.closed:
                    connection.pump(1.0)
                if connection.closed:
                    closed["GOAWAY" if connection.goaway else "closed by the server"] += 1
            finally:
                connection.close()

    await asyncio.gather(*(on_own_thread(hold) for _ in range(count)))


async def soak(
    url: str,
    images: list[bytes],
    order: list[int],
    checker: ImageChecker,
    rate: float,
    duration_s: float,
    pid: int,
    hostile: dict[str, object],
) -> dict[str, object]:
    import httpx

    outcomes: Counter[str] = Counter()
    accepted_s: list[float] = []
    rejected_s: list[float] = []
    wrong: list[str] = []
    samples: list[float] = []
    done = asyncio.Event()

    async def sample_rss() -> None:
        while not done.is_set():
            samples.append(rss_mib(pid))
            await asyncio.sleep(0.25)

    limits = httpx.Limits(max_connections=1024, max_keepalive_connections=256)
    async with httpx.AsyncClient(base_url=url, timeout=120, limits=limits) as client:

        async def one(index: int) -> None:
            image_index = order[index % len(order)]
            started = time.perf_counter()
            try:
                response = await client.post("/complete", content=images[image_index], headers=PNG)
            except httpx.HTTPError as exc:
                outcomes[f"transport error {type(exc).__name__}"] += 1
                return
            elapsed = time.perf_counter() - started
            if response.status_code == 200:
                problem = await asyncio.to_thread(checker.check, image_index, response.json())
                if problem:
                    wrong.append(problem)
                accepted_s.append(elapsed)
                outcomes["200 accepted"] += 1
            elif response.status_code == 429:
                rejected_s.append(elapsed)
                outcomes["429 rejected"] += 1
            else:
                outcomes[f"{response.status_code} {response.json().get('error', '')}"] += 1

        sampler = asyncio.create_task(sample_rss())
        stop_hostile = asyncio.Event()
        port = int(url.rsplit(":", 1)[1])
        tallies: dict[str, Counter[str]] = {
            "slow bodies": Counter(),
            "idle connections": Counter(),
            "unread streams": Counter(),
            "rapid reset": Counter(),
            "idle gRPC connections": Counter(),
        }
        grpc_port = int(str(hostile["grpc_address"]).rsplit(":", 1)[1])
        adversaries = [
            asyncio.create_task(slow_bodies(port, int(hostile["slow_bodies"]), stop_hostile, tallies["slow bodies"])),
            asyncio.create_task(
                idle_connections(port, int(hostile["idle_connections"]), stop_hostile, tallies["idle connections"])
            ),
            asyncio.create_task(
                unread_streams(
                    str(hostile["grpc_address"]),
                    int(hostile["unread_streams"]),
                    images[0],
                    stop_hostile,
                    tallies["unread streams"],
                )
            ),
            asyncio.create_task(
                rapid_resets(grpc_port, int(hostile["rapid_resets"]), stop_hostile, tallies["rapid reset"])
            ),
            asyncio.create_task(
                idle_grpc_connections(
                    grpc_port, int(hostile["idle_grpc_connections"]), stop_hostile, tallies["idle gRPC connections"]
                )
            ),
        ]
        tasks = []
        start = time.perf_counter()
        index = 0
        while (now := time.perf_counter()) - start < duration_s:
            due = start + index / rate
            if due > now:
                await asyncio.sleep(due - now)
            tasks.append(asyncio.create_task(one(index)))
            index += 1
        await asyncio.gather(*tasks)
        wall_s = time.perf_counter() - start
        stop_hostile.set()
        await asyncio.gather(*adversaries)
        done.set()
        await sampler
    return {
        "sent": index,
        "outcomes": outcomes,
        "accepted_s": accepted_s,
        "rejected_s": rejected_s,
        "wrong": wrong,
        "rss_samples": samples,
        "wall_s": wall_s,
        "hostile": tallies,
    }


def parse_mix(text: str) -> list[tuple[int, int, int]]:
    """ "640x480:6,1920x1080:3" → [(640, 480, 6), (1920, 1080, 3)]."""
    mix = []
    for part in text.split(","):
        size, _, weight = part.partition(":")
        width, height = (int(v) for v in size.lower().split("x"))
        mix.append((width, height, int(weight or 1)))
    return mix


def idle_connection_cost_mib(port: int, pid: int, count: int = 200) -> float:
    """RSS one idle HTTP connection costs the server (``count`` opened, measured, closed)."""
    import socket

    before = rss_mib(pid)
    sockets = [socket.create_connection(("127.0.0.1", port)) for _ in range(count)]
    time.sleep(1.0)
    cost = max(0.0, rss_mib(pid) - before) / count
    for sock in sockets:
        sock.close()
    return cost


def idle_grpc_connection_cost_mib(port: int, pid: int, count: int = 200) -> float:
    """RSS one idle HTTP/2 connection costs the server on the gRPC port (``count`` opened, measured, closed)."""
    from tests.h2_raw import RawH2

    before = rss_mib(pid)
    connections = [RawH2("127.0.0.1", port) for _ in range(count)]
    for connection in connections:
        connection.pump(0.01)
    time.sleep(1.0)
    cost = max(0.0, rss_mib(pid) - before) / count
    for connection in connections:
        connection.close()
    return cost


def server_gauge(url: str, name: str, account: str) -> float:
    import re

    import httpx

    text = httpx.get(url + "/metrics", timeout=10).text
    found = re.search(rf'^{name}{{account="{account}"}} (\S+)$', text, re.MULTILINE)
    return float(found.group(1)) if found else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: embedded, else seeded compact at --size)")
    parser.add_argument("--size", type=int, default=256, help="model size of the seeded stand-in weights")
    parser.add_argument(
        "--mix",
        default="640x480:6,1920x1080:3,4096x4096:1",
        help="input sizes and their share by count (default 640x480:6,1920x1080:3,4096x4096:1)",
    )
    parser.add_argument("--duration", type=float, default=60.0, help="overload seconds (default 60)")
    parser.add_argument("--factor", type=float, default=2.0, help="offered rate / sustainable rate (default 2)")
    parser.add_argument("--calibrate-seconds", type=float, default=30.0, help="closed-loop calibration (default 30)")
    parser.add_argument("--max-queue", type=int, default=16)
    parser.add_argument("--max-request-memory-mib", type=int, default=1024)
    parser.add_argument("--max-batch-size", type=int, default=0, help="0 = the service's auto default")
    parser.add_argument("--max-batch-delay-ms", type=float, default=5.0)
    parser.add_argument("--runtime", default="torch", help="the server's runtime (default torch, as in the README)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--slow-bodies", type=int, default=8, help="uploads at 1 byte/s (default 8)")
    parser.add_argument("--idle-connections", type=int, default=100, help="connections sending nothing (default 100)")
    parser.add_argument("--unread-streams", type=int, default=2, help="CompleteStreams never read (default 2)")
    parser.add_argument("--stream-window", type=int, default=8, help="the server's stream_max_in_flight (default 8)")
    parser.add_argument(
        "--rapid-resets", type=int, default=5000, help="HTTP/2 HEADERS + RST_STREAM per second, gRPC port (5000)"
    )
    parser.add_argument(
        "--idle-grpc-connections", type=int, default=50, help="HTTP/2 connections starting no call (default 50)"
    )
    parser.add_argument("--grpc-idle-s", type=float, default=5.0, help="the server's grpc_connection_idle_s (5)")
    args = parser.parse_args()

    mix = parse_mix(args.mix)
    images: list[bytes] = []
    sizes: list[tuple[int, int]] = []
    order: list[int] = []  # the request sequence: image indices interleaving the sizes by their weights
    for width, height, weight in mix:
        first = len(images)
        images += fisheye_images(2 if width * height <= 2_100_000 else 1, width, height)
        sizes += [(width, height)] * (len(images) - first)
        order += [first + k % (len(images) - first) for k in range(weight)]
    order = [order[k] for k in np.random.default_rng(0).permutation(len(order))]
    checker = ImageChecker(images)
    verdicts: list[bool] = []
    settings = dict(
        max_batch_size=args.max_batch_size,
        max_batch_delay_ms=args.max_batch_delay_ms,
        max_queue=args.max_queue,
        torch_threads=args.threads,
        runtime=args.runtime,
        request_timeout_s=120,
        max_request_memory_mib=args.max_request_memory_mib,
        http_header_timeout_s=5,
        http_body_timeout_s=10,
        stream_max_in_flight=args.stream_window,
        grpc_connection_idle_s=args.grpc_idle_s,
    )
    with tempfile.TemporaryDirectory() as scratch:
        weights, source = weights_for_bench(args.weights, args.size, Path(scratch))
        log_path = Path(scratch) / "server.log"
        served = start_fishdreamer(weights, log_path=log_path, **settings)
        pid = served.process.pid
        try:
            import httpx

            info = httpx.get(served.url + "/v1/model", timeout=10).json()
            capacity = info["batching"]["max_queue"]
            batch = info["batching"]["max_batch_size"]  # resolved by the server when --max-batch-size is 0
            model_size = info["input_size"]
            print(
                f"weights: {source} ({model_size} px); mix {args.mix} ({len(images)} distinct images); "
                f"{args.threads} torch thread(s); max batch {batch}, delay {args.max_batch_delay_ms} ms, max queue "
                f"{capacity}, request memory {args.max_request_memory_mib} MiB",
                flush=True,
            )

            async def checked_load(concurrency: int, requests: int, seconds: float) -> LoadResult:
                async with httpx.AsyncClient(base_url=served.url, timeout=300) as client:

                    async def send(slot: int) -> tuple[bool, int, str]:
                        index = order[slot]
                        response = await client.post("/complete", content=images[index], headers=PNG)
                        if response.status_code == 429:
                            await asyncio.sleep(0.5)  # closed loop: large frames may wait for request memory
                            return await send(slot)
                        if response.status_code != 200:
                            return False, 0, f"{response.status_code}: {response.text[:200]}"
                        problem = await asyncio.to_thread(checker.check, index, response.json())
                        return problem is None, response.json()["metrics"]["batch_size"], problem or ""

                    return await closed_loop(send, len(order), concurrency, requests, seconds)

            # Measured first, while the heap is tight (after large frames, freed memory the allocator keeps
            # would absorb new connections and hide their cost).
            per_connection = idle_connection_cost_mib(int(served.url.rsplit(":", 1)[1]), pid)
            per_grpc_connection = idle_grpc_connection_cost_mib(int(served.grpc_address.rsplit(":", 1)[1]), pid)
            warm = asyncio.run(checked_load(2, len(order), 600))
            if warm.failures:
                raise SystemExit(f"warm-up answers wrong: {warm.failures[0]}")
            answer_bytes = {}
            for index, image in enumerate(images):
                answer_bytes[sizes[index]] = len(
                    httpx.post(served.url + "/complete", content=image, headers=PNG, timeout=300).content
                )
            calibration = asyncio.run(checked_load(2 * batch, 10**6, args.calibrate_seconds))
            if calibration.failures:
                raise SystemExit(f"calibration answers wrong: {calibration.failures[0]}")
            sustainable = calibration.throughput
            print(
                f"sustainable rate (closed loop over the mix, concurrency {2 * batch}, "
                f"{args.calibrate_seconds:.0f} s): {sustainable:.2f} frames/s, mean batch "
                f"{np.mean(calibration.batch_sizes):.2f}",
                flush=True,
            )

            time.sleep(2.0)  # let the calibration's last answers drain
            idle = rss_mib(pid)
            peak_reset = reset_peak_rss(pid)
            rate = args.factor * sustainable
            print(
                f"warm idle RSS {idle:.1f} MiB; an idle connection costs {per_connection * 1024:.1f} KiB; offering "
                f"{rate:.2f} requests/s ({args.factor:g}x) for {args.duration:.0f} s with {args.slow_bodies} slow "
                f"bodies, {args.idle_connections} idle connections, {args.unread_streams} unread streams, "
                f"{args.rapid_resets} rapid resets/s, {args.idle_grpc_connections} idle gRPC connections (an idle "
                f"gRPC connection costs {per_grpc_connection * 1024:.1f} KiB)",
                flush=True,
            )
            hostile = {
                "slow_bodies": args.slow_bodies,
                "idle_connections": args.idle_connections,
                "unread_streams": args.unread_streams,
                "rapid_resets": args.rapid_resets,
                "idle_grpc_connections": args.idle_grpc_connections,
                "grpc_address": served.grpc_address,
            }
            result = asyncio.run(soak(served.url, images, order, checker, rate, args.duration, pid, hostile))
            peak = rss_mib(pid, "VmHWM") if peak_reset else max(result["rss_samples"])
            sampled_peak = max(result["rss_samples"])
            accounted = {
                account: server_gauge(served.url, "fishdreamer_held_peak_bytes", account) / MIB
                for account in ("body_buffer", "request_memory")
            }
            budgets = {
                account: server_gauge(served.url, "fishdreamer_budget_bytes", account) / MIB
                for account in ("body_buffer", "request_memory")
            }

            alive = served.process.poll() is None and httpx.get(served.url + "/readyz", timeout=10).status_code == 200
            after = httpx.post(served.url + "/complete", content=images[0], headers=PNG, timeout=300)
            after_ok = after.status_code == 200 and checker.check(0, after.json()) is None
        finally:
            exit_code = served.stop()
        if exit_code != 0:
            print(log_path.read_text()[-3000:])
        from service.core.memory import request_footprint

        traced = []
        for index, image in enumerate(images):
            if sizes[index] in {size for size, *_ in traced}:
                continue
            parts = measured_footprint(weights, image, answer_bytes[sizes[index]])
            pixels = sizes[index][0] * sizes[index][1]
            traced.append((sizes[index], sum(b for _, b in parts), request_footprint(len(image), pixels, model_size)))

    outcomes: Counter[str] = result["outcomes"]  # type: ignore[assignment]
    accepted, rejected = result["accepted_s"], result["rejected_s"]
    print()
    print(
        "| offered req/s | seconds | sent | accepted | rejected (429) | other | p50 accepted ms | "
        "p99 accepted ms | p50 rejected ms | accepted/s |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    other = sum(n for k, n in outcomes.items() if not k.startswith(("200", "429")))
    print(
        f"| {rate:.2f} | {result['wall_s']:.0f} | {result['sent']} | {len(accepted)} | {len(rejected)} | {other} | "
        f"{percentile(accepted, 50) * 1000:.0f} | {percentile(accepted, 99) * 1000:.0f} | "
        f"{percentile(rejected, 50) * 1000:.1f} | {len(accepted) / result['wall_s']:.2f} |"
    )
    if other:
        print(f"other outcomes: {dict((k, n) for k, n in outcomes.items() if not k.startswith(('200', '429')))}")
    print()
    for name, tally in result["hostile"].items():  # type: ignore[union-attr]
        print(f"{name}: {dict(tally) or 'none'}")
    print()
    print("| input | traced footprint MiB | accounted by the server MiB |")
    print("|---|---:|---:|")
    for (width, height), measured, charged in traced:
        print(f"| {width}×{height} | {measured / MIB:.1f} | {charged / MIB:.1f} |")
    streams_mib = args.unread_streams * args.stream_window * (len(images[0]) + answer_bytes[sizes[0]]) / MIB
    connections_mib = (args.idle_connections + args.slow_bodies) * per_connection
    connections_mib += args.idle_grpc_connections * per_grpc_connection
    bound = idle + accounted["body_buffer"] + accounted["request_memory"] + streams_mib + connections_mib
    ceiling = idle + budgets["body_buffer"] + budgets["request_memory"] + streams_mib + connections_mib
    print()
    print(
        f"memory bound = idle RSS + accounted peak (body buffer + request memory) + unread streams' windows + "
        f"connections = {idle:.1f} + ({accounted['body_buffer']:.1f} + {accounted['request_memory']:.1f}) + "
        f"{args.unread_streams} × {args.stream_window} × {(len(images[0]) + answer_bytes[sizes[0]]) / MIB:.2f} + "
        f"{args.idle_connections + args.slow_bodies} × {per_connection * 1024:.1f} KiB + "
        f"{args.idle_grpc_connections} × {per_grpc_connection * 1024:.1f} KiB = {bound:.1f} MiB"
    )
    print(
        f"configured ceiling (the same with the budgets {budgets['body_buffer']:.0f} + "
        f"{budgets['request_memory']:.0f} MiB in place of the accounted peaks) = {ceiling:.1f} MiB"
    )
    print(
        f"peak RSS {peak:.1f} MiB ({'VmHWM since the reset' if peak_reset else 'max of 4 Hz samples'}; "
        f"sampled max {sampled_peak:.1f} MiB); growth over idle {peak - idle:+.1f} MiB"
    )

    def verdict(ok: bool, text: str) -> None:
        verdicts.append(ok)
        print(f"{'PASS' if ok else 'FAIL'}  {text}")

    verdict(
        all(measured <= charged for _, measured, charged in traced),
        "the server's accounting covers the traced footprint of every input size",
    )
    verdict(peak <= bound, f"peak RSS {peak:.1f} MiB ≤ bound {bound:.1f} MiB")
    verdict(
        not result["wrong"],
        f"every accepted answer correct ({len(accepted) - len(result['wrong'])}/"
        f"{len(accepted)} with observed pixels preserved exactly)",
    )
    verdict(len(rejected) > 0 and other == 0, "overload answered with 429 only (no 5xx, no timeouts, no resets)")
    verdict(alive and after_ok, "server stayed up: ready and answering correctly after the soak")
    verdict(exit_code == 0, f"server exited {exit_code} on SIGTERM")
    return 0 if all(verdicts) else 1


if __name__ == "__main__":
    sys.exit(main())
