"""grpc core's HTTP/2 guards measured on a bare grpc.aio health server: rapid reset and stalled messages.

    .venv/bin/python bench/bench_grpc_h2.py                 # no channel args, then the service's
    .venv/bin/python bench/bench_grpc_h2.py --resets 20000  # smaller bursts

Per option set, a fresh server process (grpc.aio + grpc_health only, as in issue 22's baseline):
two bursts of ``--resets`` HEADERS + RST_STREAM on one connection each (server RSS, CPU seconds, a
health check 1 s after), then ``--stalls`` Health/Check calls on their own connections, each sending
a ``--stall-mib`` message up to 1 KiB before its end (server RSS). Loopback only, bounded. Not a test.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.h2_raw import (  # noqa: E402
    CANCEL,
    END_HEADERS,
    HEADERS,
    RST_STREAM,
    RawH2,
    frame,
    grpc_request_headers,
)
from tests.service_support import free_port  # noqa: E402

SERVER = """
import asyncio, json, sys
import grpc
from grpc_health.v1 import health, health_pb2_grpc
async def main():
    server = grpc.aio.server(options=[tuple(o) for o in json.loads(sys.argv[2])])
    health_pb2_grpc.add_HealthServicer_to_server(health.aio.HealthServicer(), server)
    server.add_insecure_port(f"127.0.0.1:{sys.argv[1]}")
    await server.start()
    print("up", flush=True)
    await server.wait_for_termination()
asyncio.run(main())
"""
CHECK = "/grpc.health.v1.Health/Check"
OPTION_SETS = {
    "none": [],
    "service (max_concurrent_streams 48)": [("grpc.max_concurrent_streams", 48)],
}


def rss_mib(pid: int) -> float:
    return int(re.search(r"VmRSS:\s+(\d+)", Path(f"/proc/{pid}/status").read_text()).group(1)) / 1024


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100


def health_ms(port: int) -> str:
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    started = time.perf_counter()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
            health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=5)
    except grpc.RpcError as error:
        return error.code().name
    return f"{(time.perf_counter() - started) * 1000:.0f} ms"


def burst(port: int, count: int) -> None:
    connection = RawH2("127.0.0.1", port)
    connection.pump(0.2)
    head, reset = grpc_request_headers(CHECK), CANCEL.to_bytes(4, "big")
    batch = b""
    for _ in range(count):
        stream = connection.new_stream()
        batch += frame(HEADERS, END_HEADERS, stream, head) + frame(RST_STREAM, 0, stream, reset)
        if len(batch) > 60000:
            if not connection.send(batch):
                break
            batch = b""
            connection.pump(0.0)
    connection.send(batch)
    connection.pump(0.5)
    connection.close()


def stall(port: int, calls: int, message: int, seconds: float) -> int:
    connections = [RawH2("127.0.0.1", port) for _ in range(calls)]
    sent = [0] * calls

    def one(index: int) -> None:
        connection = connections[index]
        connection.pump(0.2)
        stream = connection.new_stream()
        connection.send(frame(HEADERS, END_HEADERS, stream, grpc_request_headers(CHECK)))
        sent[index] = connection.send_message_prefix(stream, message, seconds)

    threads = [threading.Thread(target=one, args=(index,)) for index in range(calls)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return sum(sent)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resets", type=int, default=50000, help="HEADERS + RST_STREAM per burst (default 50000)")
    parser.add_argument("--stalls", type=int, default=24, help="stalled Health/Check calls (default 24)")
    parser.add_argument("--stall-mib", type=int, default=31, help="each stalled message's size (default 31)")
    args = parser.parse_args()
    for name, options in OPTION_SETS.items():
        port = free_port()
        options = [("grpc.max_receive_message_length", 32 * 1024 * 1024), *options]
        command = [sys.executable, "-c", SERVER, str(port), json.dumps(options)]
        server = subprocess.Popen(command, stdout=subprocess.PIPE)
        try:
            server.stdout.readline()  # type: ignore[union-attr]
            time.sleep(0.5)
            print(f"{name}: idle RSS {rss_mib(server.pid):.0f} MiB, health {health_ms(port)}")
            for index in range(2):
                before, cpu = rss_mib(server.pid), cpu_s(server.pid)
                burst(port, args.resets)
                time.sleep(1.0)
                health = health_ms(port)
                time.sleep(3.0)
                print(
                    f"  rapid reset burst {index + 1} ({args.resets}): RSS {rss_mib(server.pid) - before:+.0f} MiB, "
                    f"server CPU {cpu_s(server.pid) - cpu:.1f} s, health 1 s after: {health}"
                )
            before = rss_mib(server.pid)
            sent = stall(port, args.stalls, args.stall_mib << 20, 6.0)
            print(
                f"  {args.stalls} stalled {args.stall_mib} MiB Health/Check messages: {sent >> 20} MiB sent, "
                f"RSS {rss_mib(server.pid) - before:+.0f} MiB"
            )
        finally:
            server.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
