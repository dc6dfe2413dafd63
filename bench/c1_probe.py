"""One client, one request at a time: the service's c = 1 latency and where it goes, from the answers' timings.

    .venv/bin/python bench/c1_probe.py                      # 1280x960 JPEG, bench/peers/run.py's settings
    .venv/bin/python bench/c1_probe.py --frames 640x480 --requests 40

Starts ``fishdreamer serve`` (OpenVINO, 2 threads, max batch 2, 5 ms delay, as bench/peers), sends
``--requests`` frames one after another after 4 warm-up requests, and prints the client's p50 and mean and
the median of each ``metrics.timings_ms`` stage, so a c = 1 row of the peer table can be checked alone.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.loadgen import camera_frames, start_fishdreamer
from model.runtime.cpu_features import cpu_model
from model.weights import EMBEDDED_DEFAULT

WARMUP = 4


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", default="1280x960", help="WxH of the JPEG camera frames")
    parser.add_argument("--requests", type=int, default=20)
    args = parser.parse_args()
    import httpx

    width, height = (int(v) for v in args.frames.split("x"))
    frames = camera_frames(8, width, height, fmt="jpeg")
    served = start_fishdreamer(
        str(EMBEDDED_DEFAULT), runtime="openvino", torch_threads=2, max_batch_size=2, max_batch_delay_ms=5.0,
        max_queue=512, request_timeout_s=600,
    )  # fmt: skip
    latencies, timings = [], []
    try:
        with httpx.Client(base_url=served.url, timeout=600) as client:
            for index in range(WARMUP + args.requests):
                began = time.perf_counter()
                files = {"image": ("frame.jpg", frames[index % len(frames)], "image/jpeg")}
                response = client.post("/complete", files=files)
                response.raise_for_status()
                if index >= WARMUP:
                    latencies.append((time.perf_counter() - began) * 1000)
                    timings.append(response.json()["metrics"]["timings_ms"])
    finally:
        served.stop()
    print(f"# {cpu_model()}; {args.frames} JPEG, {args.requests} sequential requests after {WARMUP} warm-up")
    print(f"client p50 {statistics.median(latencies):.1f} ms, mean {statistics.mean(latencies):.1f} ms")
    print("server stages (median ms): " + ", ".join(
        f"{key} {statistics.median(t[key] for t in timings):.1f}" for key in timings[0]
    ))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
