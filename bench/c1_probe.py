"""One client, one request at a time: the service's c = 1 latency and where it goes, from the answers' timings.

    .venv/bin/python bench/c1_probe.py                      # 1280x960 JPEG, bench/peers/run.py's settings
    .venv/bin/python bench/c1_probe.py --frames 640x480 --requests 40
    .venv/bin/python bench/c1_probe.py --spare-threads 0 1 --rounds 3   # borrowed cores off vs on
    .venv/bin/python bench/c1_probe.py --spare-threads 0 1 --background-load 1   # with one core busy
    .venv/bin/python bench/c1_probe.py --spare-threads 0 1 --rounds 4 --open-rate 3.5 6.0   # and open loop

Starts ``fishdreamer serve`` (OpenVINO, 2 threads, max batch 2, 5 ms delay, as bench/peers) once per
``--spare-threads`` value and round (values interleaved, so a busy spell hits both), sends ``--requests``
frames one after another after 4 warm-up requests, and prints per value the client's p50 and mean (median
over rounds, with the spread) and the median of each ``metrics.timings_ms`` stage, and each p50 against the
first value's, so a c = 1 row of the peer table can be checked alone. ``--open-rate R …`` then sends
``--open-requests`` frames at R/s on a fixed schedule to the same server (bench/peers' open loop: latency
from each request's scheduled time) and prints p50 / p99 per value and rate, as an open-loop row there.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.loadgen import camera_frames, start_fishdreamer
from bench.peers.run import cpu_description, make_sender, open_loop
from model.weights import EMBEDDED_DEFAULT

WARMUP = 4


async def open_rows(url: str, frames: list[bytes], rates: list[float], requests: int) -> dict[float, dict]:
    import httpx

    limits = httpx.Limits(max_connections=512, max_keepalive_connections=512)
    async with httpx.AsyncClient(base_url=url, timeout=600, limits=limits) as client:
        send = make_sender("fishdreamer", client, "/complete", frames, None)
        rows = {rate: await open_loop(send, len(frames), rate, requests) for rate in rates}
    for rate, row in rows.items():
        if row["failed"]:
            raise SystemExit(f"open loop at {rate}/s: {row['failed']} failed, e.g. {row['failure']}")
    return rows


def probe(frames: list[bytes], requests: int, spare_threads: int, rates: list[float], open_requests: int):
    import httpx

    served = start_fishdreamer(
        str(EMBEDDED_DEFAULT), runtime="openvino", torch_threads=2, max_batch_size=2, max_batch_delay_ms=5.0,
        max_queue=512, request_timeout_s=600, spare_threads=spare_threads,
    )  # fmt: skip
    latencies, timings = [], []
    try:
        with httpx.Client(base_url=served.url, timeout=600) as client:
            for index in range(WARMUP + requests):
                began = time.perf_counter()
                files = {"image": ("frame.jpg", frames[index % len(frames)], "image/jpeg")}
                response = client.post("/complete", files=files)
                response.raise_for_status()
                if index >= WARMUP:
                    latencies.append((time.perf_counter() - began) * 1000)
                    timings.append(response.json()["metrics"]["timings_ms"])
        opened = asyncio.run(open_rows(served.url, frames, rates, open_requests)) if rates else {}
    finally:
        served.stop()
    return latencies, timings, opened


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", default="1280x960", help="WxH of the JPEG camera frames")
    parser.add_argument("--requests", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--spare-threads", type=int, nargs="+", default=[1], help="values to compare (default 1)")
    parser.add_argument("--background-load", type=int, default=0, metavar="N", help="N busy-loop processes")
    parser.add_argument("--open-rate", type=float, nargs="*", default=[], metavar="R", help="open-loop rates, 1/s")
    parser.add_argument("--open-requests", type=int, default=96, help="requests per open-loop rate (bench/peers: 96)")
    args = parser.parse_args()

    width, height = (int(v) for v in args.frames.split("x"))
    frames = camera_frames(8, width, height, fmt="jpeg")
    rows: dict[int, dict[str, list]] = {
        n: {"p50": [], "mean": [], "timings": [], "open": []} for n in args.spare_threads
    }
    background = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.background_load)]
    try:
        for _ in range(args.rounds):
            for spare in args.spare_threads:
                latencies, timings, opened = probe(frames, args.requests, spare, args.open_rate, args.open_requests)
                rows[spare]["open"].append(opened)
                rows[spare]["p50"].append(statistics.median(latencies))
                rows[spare]["mean"].append(statistics.mean(latencies))
                rows[spare]["timings"].extend(timings)
    finally:
        for process in background:
            process.kill()
            process.wait()
    print(f"# {cpu_description()}")
    print(f"# {args.frames} JPEG, {args.requests} sequential requests after {WARMUP} warm-up, {args.rounds} round(s), "
          f"{args.background_load} busy-loop process(es)")  # fmt: skip
    base = statistics.median(rows[args.spare_threads[0]]["p50"])
    print("| spare threads | client p50 ms | client mean ms | p50 vs first | server stages (median ms) |")
    print("|---:|---:|---:|---:|---|")
    for spare, row in rows.items():
        p50, mean = statistics.median(row["p50"]), statistics.median(row["mean"])
        spread = max(row["p50"]) - min(row["p50"])
        stages = ", ".join(f"{k} {statistics.median(t[k] for t in row['timings']):.1f}" for k in row["timings"][0])
        print(f"| {spare} | {p50:.1f} ±{spread:.1f} | {mean:.1f} | {base / p50:.2f}× | {stages} |")
    if args.open_rate:
        print(f"\nopen loop, {args.open_requests} requests per rate; median over rounds (spread max - min)\n")
        print("| spare threads | rate /s | achieved /s | p50 ms | p99 ms |")
        print("|---:|---:|---:|---:|---:|")
        for rate in args.open_rate:
            for spare, row in rows.items():
                runs = [opened[rate] for opened in row["open"]]
                cells = []
                for key in ("throughput", "p50", "p99"):
                    values = [run[key] for run in runs]
                    digits = 2 if key == "throughput" else 0
                    cells.append(f"{statistics.median(values):.{digits}f} ±{max(values) - min(values):.{digits}f}")
                print(f"| {spare} | {rate:g} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
