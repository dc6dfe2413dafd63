"""One client, one request at a time: the service's c = 1 latency and where it goes, from the answers' timings.

    .venv/bin/python bench/c1_probe.py                      # 1280x960 JPEG, bench/peers/run.py's settings
    .venv/bin/python bench/c1_probe.py --frames 640x480 --requests 40
    .venv/bin/python bench/c1_probe.py --spare-threads 0 1 --rounds 3   # borrowed cores off vs on
    .venv/bin/python bench/c1_probe.py --spare-threads 0 1 --background-load 1   # with one core busy

Starts ``fishdreamer serve`` (OpenVINO, 2 threads, max batch 2, 5 ms delay, as bench/peers) once per
``--spare-threads`` value and round (values interleaved, so a busy spell hits both), sends ``--requests``
frames one after another after 4 warm-up requests, and prints per value the client's p50 and mean (median
over rounds, with the spread) and the median of each ``metrics.timings_ms`` stage, and each p50 against the
first value's, so a c = 1 row of the peer table can be checked alone.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.loadgen import camera_frames, start_fishdreamer
from bench.peers.run import cpu_description
from model.weights import EMBEDDED_DEFAULT

WARMUP = 4


def probe(frames: list[bytes], requests: int, spare_threads: int) -> tuple[list[float], list[dict[str, float]]]:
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
    finally:
        served.stop()
    return latencies, timings


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", default="1280x960", help="WxH of the JPEG camera frames")
    parser.add_argument("--requests", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--spare-threads", type=int, nargs="+", default=[1], help="values to compare (default 1)")
    parser.add_argument("--background-load", type=int, default=0, metavar="N", help="N busy-loop processes")
    args = parser.parse_args()

    width, height = (int(v) for v in args.frames.split("x"))
    frames = camera_frames(8, width, height, fmt="jpeg")
    rows: dict[int, dict[str, list]] = {n: {"p50": [], "mean": [], "timings": []} for n in args.spare_threads}
    background = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.background_load)]
    try:
        for _ in range(args.rounds):
            for spare in args.spare_threads:
                latencies, timings = probe(frames, args.requests, spare)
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
