"""Which gRPC call cap keeps health checks answered under a flood of big calls, and at what memory cost.

    .venv/bin/python bench/bench_grpc_limits.py                      # 40 calls × 8 MiB, cap 8, calls hold 2 s
    .venv/bin/python bench/bench_grpc_limits.py --calls 80 --message-mib 30

Three servers, each a child process with one slow method (it holds its request for --hold-s seconds,
like a call waiting for inference) and the standard health service:

- no cap: the baseline, every call received and held;
- ``maximum_concurrent_rpcs``: grpc's own server option, at the cap;
- ``CallLimiter``: this project's interceptor (``service/grpc/limits.py``) at the same cap, which
  counts only the slow method and refuses before the message is read.

Against each, the flood runs while a prober sends a health check every 50 ms. Printed: the flood's
outcomes, the share of health checks answered SERVING, and the server's peak RSS growth (VmHWM
after a clear_refs reset). Loopback only; not a test.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

METHOD = "/bench.Hold/Call"


def rss_mib(pid: int, field: str = "VmRSS") -> float:
    found = re.search(rf"^{field}:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text(), re.MULTILINE)
    return int(found.group(1)) / 1024 if found else float("nan")


async def serve(mode: str, port: int, cap: int, hold_s: float) -> None:
    import grpc
    from grpc_health.v1 import health, health_pb2, health_pb2_grpc

    from service.grpc.limits import CallLimiter

    async def hold(request: bytes, context: grpc.aio.ServicerContext) -> bytes:
        await asyncio.sleep(hold_s)
        return len(request).to_bytes(8, "big")

    options = [("grpc.max_receive_message_length", 64 * 1024 * 1024)]
    if mode == "maximum_concurrent_rpcs":
        server = grpc.aio.server(options=options, maximum_concurrent_rpcs=cap)
    elif mode == "no cap":
        server = grpc.aio.server(options=options)
    else:
        server = grpc.aio.server(options=options, interceptors=[CallLimiter(cap, ("/grpc.health.v1.Health/",))])
    server.add_generic_rpc_handlers(
        [grpc.method_handlers_generic_handler("bench.Hold", {"Call": grpc.unary_unary_rpc_method_handler(hold)})]
    )
    health_servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    await health_servicer.set("", health_pb2.HealthCheckResponse.SERVING)
    server.add_insecure_port(f"127.0.0.1:{port}")
    await server.start()
    print("listening", flush=True)
    await server.wait_for_termination()


async def attack(address: str, calls: int, message: bytes, pid: int) -> dict[str, object]:
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    outcomes: Counter[str] = Counter()
    probes: Counter[str] = Counter()
    done = asyncio.Event()

    async def one() -> None:
        async with grpc.aio.insecure_channel(address) as channel:
            try:
                await channel.unary_unary(METHOD)(message, timeout=60)
                outcomes["OK"] += 1
            except grpc.aio.AioRpcError as error:
                outcomes[error.code().name] += 1

    async def probe() -> None:
        async with grpc.aio.insecure_channel(address) as channel:
            stub = health_pb2_grpc.HealthStub(channel)
            while not done.is_set():
                try:
                    reply = await stub.Check(health_pb2.HealthCheckRequest(), timeout=2)
                    probes[health_pb2.HealthCheckResponse.ServingStatus.Name(reply.status)] += 1
                except grpc.aio.AioRpcError as error:
                    probes[error.code().name] += 1
                await asyncio.sleep(0.05)

    Path(f"/proc/{pid}/clear_refs").write_text("5")
    before = rss_mib(pid)
    prober = asyncio.create_task(probe())
    started = time.perf_counter()
    await asyncio.gather(*(one() for _ in range(calls)))
    wall = time.perf_counter() - started
    done.set()
    await prober
    return {"outcomes": outcomes, "probes": probes, "growth": rss_mib(pid, "VmHWM") - before, "wall": wall}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=40)
    parser.add_argument("--message-mib", type=float, default=8.0)
    parser.add_argument("--cap", type=int, default=8)
    parser.add_argument("--hold-s", type=float, default=2.0)
    parser.add_argument("--serve", nargs=2, metavar=("MODE", "PORT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        asyncio.run(serve(args.serve[0], int(args.serve[1]), args.cap, args.hold_s))
        return 0

    from bench.loadgen import free_port

    message = os.urandom(int(args.message_mib * 1024 * 1024))
    print(
        f"flood: {args.calls} concurrent calls × {args.message_mib:g} MiB; cap {args.cap}; calls hold "
        f"{args.hold_s:g} s; health probed every 50 ms\n"
    )
    print("| cap | flood outcomes | health checks SERVING | peak RSS growth MiB | flood wall s |")
    print("|---|---|---:|---:|---:|")
    for mode in ("no cap", "maximum_concurrent_rpcs", "CallLimiter"):
        port = free_port()
        server = subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--serve",
                mode,
                str(port),
                "--cap",
                str(args.cap),
                "--hold-s",
                str(args.hold_s),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert server.stdout is not None and server.stdout.readline().strip() == "listening"
            time.sleep(0.5)
            result = asyncio.run(attack(f"127.0.0.1:{port}", args.calls, message, server.pid))
        finally:
            server.terminate()
            server.wait(timeout=30)
        probes: Counter[str] = result["probes"]  # type: ignore[assignment]
        serving = probes.get("SERVING", 0)
        total = sum(probes.values())
        outcomes = ", ".join(f"{k} {n}" for k, n in sorted(result["outcomes"].items()))  # type: ignore[union-attr]
        print(
            f"| {mode} | {outcomes} | {serving}/{total} ({100 * serving / max(1, total):.0f} %) | "
            f"{result['growth']:.0f} | {result['wall']:.1f} |",
            flush=True,
        )
        if serving < total:
            print(f"|   | health failures: {dict((k, n) for k, n in probes.items() if k != 'SERVING')} | | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
