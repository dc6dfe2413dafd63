"""What tracing costs: frames/s of one served configuration with OpenTelemetry tracing off and on.

Two ``fishdreamer serve`` processes with the same settings run side by side, one with tracing off
(no ``OTEL_*``), one exporting every request's spans over OTLP/HTTP to a receiver in this process
(it reads and acknowledges each export, as a collector's front door would). Rounds alternate
off/on in ABBA order, so drift of a shared machine falls on both alike; the idle server sleeps
while the other is measured. The table gives each round, the medians and on/off ratios, and each
server's CPU seconds per frame (from /proc: what a frame costs, whatever share of a shared machine the
process got). Last, the tracing work of one request alone, in this process: its server span, seven stage
spans, a batch span and their OTLP encoding, in CPU microseconds, against the traced server's CPU per frame.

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


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process, all threads (proc(5))."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tracing_cpu_us_per_request(requests: int = 3000) -> float:
    """CPU µs the tracing of one request costs: service.core.tracing's spans, exported through the SDK's batch
    processor to an exporter that does the OTLP protobuf encoding (the HTTP post of 512 spans is left out)."""
    import time

    from opentelemetry.exporter.otlp.proto.common.trace_encoder import encode_spans
    from opentelemetry.sdk.trace.export import SpanExporter, SpanExportResult

    from service.core.tracing import Tracing

    class EncodingExporter(SpanExporter):
        def export(self, spans):  # type: ignore[no-untyped-def]
            encode_spans(spans).SerializeToString()
            return SpanExportResult.SUCCESS

    tracing = Tracing(EncodingExporter())
    timings = {"decode_at": 0.0, "decode": 0.01, "prepare": 0.01, "queue_wait": 0.01, "inference": 0.1}
    timings |= {"postprocess_at": 0.2, "postprocess": 0.02, "encode": 0.02}
    carrier = {"traceparent": "00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01"}
    started = time.process_time()
    for index in range(requests):
        if index % 100 == 0:
            tracing.provider.force_flush()  # keep the processor's queue (2048 spans) from dropping any
        now = time.perf_counter()
        trace = tracing.request("http", "POST /complete", carrier)
        trace.stage("body receive", now, 0.001, body_bytes=200_000)
        trace.stages({**timings, "decode_at": now, "postprocess_at": now}, now)
        trace.set(frame_bytes=200_000, frame_width=1280, frame_height=960, batch_size=2, runtime="openvino")
        trace.set(fov_source="detected", camera_id="pole-1")
        trace.end(200, None)
        tracing.batch([trace.span_context], now, 0.1, 2)
    tracing.provider.force_flush()
    spent = time.process_time() - started
    tracing.shutdown()
    return 1e6 * spent / requests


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

        cpu_before = cpu_seconds(served.process.pid)
        result = await closed_loop(send, len(frames), concurrency, 10**9, seconds)
        cpu = cpu_seconds(served.process.pid) - cpu_before
    if result.failures:
        raise SystemExit(f"{len(result.failures)} requests failed, e.g. {result.failures[0]}")
    return {**result.summary(), "cpu_s_per_frame": cpu / max(1, len(result.latencies_s))}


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
    header = ("round", 5), ("tracing", 7), ("frames", 6), ("frames/s", 9), ("p50 ms", 8), ("p99 ms", 8), ("batch", 6)
    print(" ".join(f"{name:>{width}}" for name, width in header), f"{'CPU s/frame':>11}")
    for index, mode, summary in rows:
        print(
            f"{index:>5} {mode:>7} {summary['ok']:>6} {summary['throughput']:>9.2f} {summary['p50']:>8.0f} "
            f"{summary['p99']:>8.0f} {summary['mean_batch']:>6.2f} {summary['cpu_s_per_frame']:>11.3f}"
        )
    keys = ("throughput", "p50", "p99", "cpu_s_per_frame")
    modes = ("off", "on")
    medians = {
        mode: {key: statistics.median(r[key] for _, m, r in rows if m == mode) for key in keys} for mode in modes
    }
    for mode in ("off", "on"):
        m = medians[mode]
        print(
            f"{'med':>5} {mode:>7} {'':>6} {m['throughput']:>9.2f} {m['p50']:>8.0f} {m['p99']:>8.0f} {'':>6} "
            f"{m['cpu_s_per_frame']:>11.3f}"
        )
    ratio = medians["on"]["throughput"] / medians["off"]["throughput"]
    per_pair = [on["throughput"] / off["throughput"] for (_, _, off), (_, _, on) in _pairs(rows)]
    print(
        f"on/off frames/s: {ratio:.3f} (cost {100 * (1 - ratio):+.1f} %); per round pair: "
        + ", ".join(f"{r:.3f}" for r in per_pair)
    )
    cpu_ratio = medians["on"]["cpu_s_per_frame"] / medians["off"]["cpu_s_per_frame"]
    print(f"on/off CPU s per frame: {cpu_ratio:.3f}")
    per_request_us = tracing_cpu_us_per_request()
    share = per_request_us / 1e6 / medians["on"]["cpu_s_per_frame"]
    print(
        f"tracing work alone: {per_request_us:.0f} CPU µs per request (9 spans + OTLP encoding) = "
        f"{100 * share:.3f} % of the traced server's {medians['on']['cpu_s_per_frame']:.3f} CPU s per frame"
    )
    return 0


def _pairs(rows: list[tuple[int, str, dict[str, float]]]):
    by_round: dict[int, dict[str, tuple[int, str, dict[str, float]]]] = {}
    for row in rows:
        by_round.setdefault(row[0], {})[row[1]] = row
    return [(pair["off"], pair["on"]) for pair in by_round.values()]


if __name__ == "__main__":
    raise SystemExit(main())
