"""Overload soak: twice the sustainable rate against ``fishdreamer serve``, memory bound checked.

    .venv/bin/python bench/bench_soak.py                                            # full: 60 s at 2x
    .venv/bin/python bench/bench_soak.py --duration 20 --calibrate-seconds 8 --size 128 --image 320x240  # short

1. Start the server (--max-queue, --max-batch-size, one torch thread), warm it up, check answers.
2. Sustainable rate R: closed-loop throughput at concurrency 2 × max batch for --calibrate-seconds.
3. Warm idle RSS of the server process; its peak-RSS mark is reset (Linux clear_refs) right here.
4. Open loop at --factor × R (default 2) for --duration seconds: arrivals on a fixed schedule, each
   answer classified (200 accepted / 429 rejected / other); every accepted answer is checked
   (observed pixels preserved exactly); the server's RSS is sampled throughout.
5. Memory bound: peak RSS ≤ warm idle RSS + max queue × per-request footprint, where max queue is
   what admission control lets in (requests held anywhere: decoding, queued, in the model,
   encoding) and the footprint is measured: one request through every stage under tracemalloc,
   plus what tracemalloc cannot see (Pillow's decode buffer) and the answer as it is held
   (base64 strings and the JSON body).
6. The server must still be ready, answer correctly, and exit 0 on SIGTERM.

Loopback only, bounded in time and count. Not a test: it prints numbers and PASS/FAIL lines.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import sys
import tempfile
import time
import tracemalloc
from collections import Counter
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
    from service.pipeline import CompletionRequest, OutputOptions, decode_stage, encode_stage, summarize_stage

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


async def soak(url: str, images: list[bytes], checker: ImageChecker, rate: float, duration_s: float,
               pid: int) -> dict[str, object]:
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
            image_index = index % len(images)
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
        done.set()
        await sampler
    return {"sent": index, "outcomes": outcomes, "accepted_s": accepted_s, "rejected_s": rejected_s,
            "wrong": wrong, "rss_samples": samples, "wall_s": time.perf_counter() - start}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: embedded, else seeded compact at --size)")
    parser.add_argument("--size", type=int, default=256, help="model size of the seeded stand-in weights")
    parser.add_argument("--image", default="640x480", help="input image WxH (default 640x480)")
    parser.add_argument("--images", type=int, default=16, help="distinct images (default 16)")
    parser.add_argument("--duration", type=float, default=60.0, help="overload seconds (default 60)")
    parser.add_argument("--factor", type=float, default=2.0, help="offered rate / sustainable rate (default 2)")
    parser.add_argument("--calibrate-seconds", type=float, default=20.0, help="closed-loop calibration (default 20)")
    parser.add_argument("--max-queue", type=int, default=16)
    parser.add_argument("--max-batch-size", type=int, default=0, help="0 = the service's auto default")
    parser.add_argument("--max-batch-delay-ms", type=float, default=5.0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args()

    width, height = (int(v) for v in args.image.lower().split("x"))
    images = fisheye_images(args.images, width, height)
    checker = ImageChecker(images)
    verdicts: list[bool] = []
    with tempfile.TemporaryDirectory() as scratch:
        weights, source = weights_for_bench(args.weights, args.size, Path(scratch))
        log_path = Path(scratch) / "server.log"
        served = start_fishdreamer(weights, log_path=log_path, max_batch_size=args.max_batch_size,
                                   max_batch_delay_ms=args.max_batch_delay_ms, max_queue=args.max_queue,
                                   torch_threads=args.threads, request_timeout_s=120)
        pid = served.process.pid
        try:
            import httpx

            info = httpx.get(served.url + "/v1/model", timeout=10).json()
            capacity = info["batching"]["max_queue"]  # admission control holds at most this many requests
            batch = info["batching"]["max_batch_size"]  # resolved by the server when --max-batch-size is 0
            print(f"weights: {source}; images {width}x{height} ({args.images} distinct); {args.threads} torch "
                  f"thread(s); max batch {batch}, delay {args.max_batch_delay_ms} ms, max queue {capacity}",
                  flush=True)

            async def checked_load(concurrency: int, requests: int, seconds: float) -> LoadResult:
                async with httpx.AsyncClient(base_url=served.url, timeout=300) as client:

                    async def send(index: int) -> tuple[bool, int, str]:
                        response = await client.post("/complete", content=images[index], headers=PNG)
                        if response.status_code != 200:
                            return False, 0, f"{response.status_code}: {response.text[:200]}"
                        problem = await asyncio.to_thread(checker.check, index, response.json())
                        return problem is None, response.json()["metrics"]["batch_size"], problem or ""

                    return await closed_loop(send, len(images), concurrency, requests, seconds)

            warm = asyncio.run(checked_load(2, len(images), 600))
            if warm.failures:
                raise SystemExit(f"warm-up answers wrong: {warm.failures[0]}")
            answer_bytes = len(httpx.post(served.url + "/complete", content=images[0], headers=PNG, timeout=120)
                               .content)
            calibration = asyncio.run(checked_load(2 * batch, 10**6, args.calibrate_seconds))
            if calibration.failures:
                raise SystemExit(f"calibration answers wrong: {calibration.failures[0]}")
            sustainable = calibration.throughput
            print(f"sustainable rate (closed loop, concurrency {2 * batch}, "
                  f"{args.calibrate_seconds:.0f} s): {sustainable:.2f} frames/s, mean batch "
                  f"{np.mean(calibration.batch_sizes):.2f}", flush=True)

            time.sleep(2.0)  # let the calibration's last answers drain
            idle = rss_mib(pid)
            peak_reset = reset_peak_rss(pid)
            rate = args.factor * sustainable
            print(f"warm idle RSS {idle:.1f} MiB; offering {rate:.2f} requests/s ({args.factor:g}x) for "
                  f"{args.duration:.0f} s", flush=True)
            result = asyncio.run(soak(served.url, images, checker, rate, args.duration, pid))
            peak = rss_mib(pid, "VmHWM") if peak_reset else max(result["rss_samples"])
            sampled_peak = max(result["rss_samples"])

            alive = served.process.poll() is None and httpx.get(served.url + "/readyz", timeout=10).status_code == 200
            after = httpx.post(served.url + "/complete", content=images[1], headers=PNG, timeout=120)
            after_ok = after.status_code == 200 and checker.check(1, after.json()) is None
        finally:
            exit_code = served.stop()
        if exit_code != 0:
            print(log_path.read_text()[-3000:])
        footprint = measured_footprint(weights, images[0], answer_bytes)

    per_request = sum(b for _, b in footprint)
    outcomes: Counter[str] = result["outcomes"]  # type: ignore[assignment]
    accepted, rejected = result["accepted_s"], result["rejected_s"]
    print()
    print("| offered req/s | seconds | sent | accepted | rejected (429) | other | p50 accepted ms | "
          "p99 accepted ms | p50 rejected ms | accepted/s |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    other = sum(n for k, n in outcomes.items() if not k.startswith(("200", "429")))
    print(f"| {rate:.2f} | {result['wall_s']:.0f} | {result['sent']} | {len(accepted)} | {len(rejected)} | {other} | "
          f"{percentile(accepted, 50) * 1000:.0f} | {percentile(accepted, 99) * 1000:.0f} | "
          f"{percentile(rejected, 50) * 1000:.1f} | {len(accepted) / result['wall_s']:.2f} |")
    if other:
        print(f"other outcomes: {dict((k, n) for k, n in outcomes.items() if not k.startswith(('200', '429')))}")
    print()
    print("per-request footprint (measured on one request, see measured_footprint):")
    for what, size in footprint:
        print(f"  {size / MIB:8.2f} MiB  {what}")
    print(f"  {per_request / MIB:8.2f} MiB  total")
    bound = idle + capacity * per_request / MIB
    print(f"memory bound = warm idle RSS + max queue × footprint = {idle:.1f} + {capacity} × "
          f"{per_request / MIB:.2f} = {bound:.1f} MiB")
    print(f"peak RSS {peak:.1f} MiB ({'VmHWM since the reset' if peak_reset else 'max of 4 Hz samples'}; "
          f"sampled max {sampled_peak:.1f} MiB); growth over idle {peak - idle:+.1f} MiB")

    def verdict(ok: bool, text: str) -> None:
        verdicts.append(ok)
        print(f"{'PASS' if ok else 'FAIL'}  {text}")

    verdict(peak <= bound, f"peak RSS {peak:.1f} MiB ≤ bound {bound:.1f} MiB")
    verdict(not result["wrong"], f"every accepted answer correct ({len(accepted) - len(result['wrong'])}/"
                                 f"{len(accepted)} with observed pixels preserved exactly)")
    verdict(len(rejected) > 0 and other == 0, "overload answered with 429 only (no 5xx, no timeouts, no resets)")
    verdict(alive and after_ok, "server stayed up: ready and answering correctly after the soak")
    verdict(exit_code == 0, f"server exited {exit_code} on SIGTERM")
    return 0 if all(verdicts) else 1


if __name__ == "__main__":
    sys.exit(main())
