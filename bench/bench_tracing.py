"""What tracing costs: frames/s of one served configuration with OpenTelemetry tracing off and on.

Two ``fishdreamer serve`` processes with the same settings run side by side, one with tracing off
(no ``OTEL_*``), one exporting every request's spans over OTLP/HTTP to a receiver in this process
(it reads and acknowledges each export, as a collector's front door would). Rounds alternate
off/on in ABBA order, so drift of a shared machine falls on both alike; the idle server sleeps
while the other is measured. The table gives each round, the medians and on/off ratios.

    .venv/bin/python bench/bench_tracing.py                       # 1280x960 JPEG, c=16, 3 round pairs of 20 s
    .venv/bin/python bench/bench_tracing.py --rounds 2 --round-seconds 10 --size 640x480
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import statistics
import sys
import tempfile
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from loadgen import REPO, camera_frames, closed_loop, start_fishdreamer, weights_for_bench

sys.path.insert(0, str(REPO))

from model.runtime.cpu_features import cpu_model


class CollectorFrontDoor:
    """OTLP/HTTP ``POST /v1/traces``: read, count, answer 200 (decoding is the collector's cost, not ours)."""

    def __init__(self) -> None:
        self.exports = 0
        self.bytes = 0
        front = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                front.bytes += len(self.rfile.read(int(self.headers.get("content-length", "0"))))
                front.exports += 1
                self.send_response(200)
                self.send_header("content-type", "application/x-protobuf")
                self.send_header("content-length", "0")
                self.end_headers()

            def log_message(self, *args: object) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.endpoint = f"http://127.0.0.1:{self.server.server_address[1]}/v1/traces"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()


def cpu_flags() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            wanted = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16")
            return " ".join(f for f in wanted if f in flags) or "none of avx2/fma/avx512"
    return "unknown"


async def one_round(served, frames: list[bytes], concurrency: int, seconds: float) -> dict[str, float]:
    import httpx

    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=served.url, timeout=120, limits=limits) as client:

        async def send(index: int) -> tuple[bool, int, str]:
            response = await client.post(served.path, files={"image": ("frame.jpg", frames[index], "image/jpeg")})
            if response.status_code != 200:
                return False, 0, f"{response.status_code} {response.text[:120]}"
            return True, int(response.headers.get("x-batch-size", "0")), ""

        result = await closed_loop(send, len(frames), concurrency, 10**9, seconds)
    if result.failures:
        raise SystemExit(f"{len(result.failures)} requests failed, e.g. {result.failures[0]}")
    return result.summary()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: the embedded default)")
    parser.add_argument("--size", default="1280x960", help="frame size WxH (JPEG q90 camera frames)")
    parser.add_argument("--concurrency", type=int, default=16)
    parser.add_argument("--rounds", type=int, default=3, help="round pairs (off+on), after one warm-up pair")
    parser.add_argument("--round-seconds", type=float, default=20.0)
    parser.add_argument("--runtime", default="auto")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))
    frames = camera_frames(8, width, height)
    front = CollectorFrontDoor()
    with tempfile.TemporaryDirectory(prefix="bench-tracing-") as scratch:
        weights, weights_note = weights_for_bench(args.weights, 256, Path(scratch))
        settings = {"runtime": args.runtime, "max_queue": max(64, 2 * args.concurrency)}
        servers = {"off": start_fishdreamer(weights, **settings)}
        traced_env = {
            "OTEL_TRACES_EXPORTER": "otlp",
            "OTEL_EXPORTER_OTLP_TRACES_ENDPOINT": front.endpoint,
            "OTEL_SERVICE_NAME": "bench",
        }
        saved = {k: os.environ.get(k) for k in traced_env}
        os.environ.update(traced_env)
        try:
            servers["on"] = start_fishdreamer(weights, **settings)
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
        rows: list[tuple[int, str, dict[str, float]]] = []
        try:
            order = ["off", "on"]
            for mode in order:  # warm-up: allocator, caches, the exporter's connection
                asyncio.run(one_round(servers[mode], frames, args.concurrency, min(5.0, args.round_seconds)))
            for index in range(args.rounds):
                pair = order if index % 2 == 0 else order[::-1]  # ABBA
                for mode in pair:
                    summary = asyncio.run(one_round(servers[mode], frames, args.concurrency, args.round_seconds))
                    rows.append((index + 1, mode, summary))
        finally:
            for served in servers.values():
                served.stop()
    print(f"# bench/bench_tracing.py {' '.join(sys.argv[1:])}".rstrip())
    print(f"# CPU: {cpu_model()} ({platform.machine()}; {cpu_flags()}), {os.cpu_count()} logical CPUs")
    print(f"# weights: {weights_note}; runtime {args.runtime}; {width}x{height} JPEG q90, c={args.concurrency}")
    print(f"# OTLP exports received: {front.exports} ({front.bytes / 1e6:.1f} MB)")
    print(f"{'round':>5} {'tracing':>7} {'frames/s':>9} {'p50 ms':>8} {'p99 ms':>8} {'batch':>6}")
    for index, mode, summary in rows:
        print(
            f"{index:>5} {mode:>7} {summary['throughput']:>9.2f} {summary['p50']:>8.0f} {summary['p99']:>8.0f} "
            f"{summary['mean_batch']:>6.2f}"
        )
    medians = {
        mode: {key: statistics.median(s[key] for _, m, s in rows if m == mode) for key in ("throughput", "p50", "p99")}
        for mode in ("off", "on")
    }
    for mode in ("off", "on"):
        m = medians[mode]
        print(f"{'med':>5} {mode:>7} {m['throughput']:>9.2f} {m['p50']:>8.0f} {m['p99']:>8.0f}")
    ratio = medians["on"]["throughput"] / medians["off"]["throughput"]
    per_pair = [on["throughput"] / off["throughput"] for (_, _, off), (_, _, on) in _pairs(rows)]
    print(
        f"on/off frames/s: {ratio:.3f} (cost {100 * (1 - ratio):+.1f} %); per round pair: "
        + ", ".join(f"{r:.3f}" for r in per_pair)
    )
    return 0


def _pairs(rows: list[tuple[int, str, dict[str, float]]]):
    by_round: dict[int, dict[str, tuple[int, str, dict[str, float]]]] = {}
    for row in rows:
        by_round.setdefault(row[0], {})[row[1]] = row
    return [(pair["off"], pair["on"]) for pair in by_round.values()]


if __name__ == "__main__":
    raise SystemExit(main())
