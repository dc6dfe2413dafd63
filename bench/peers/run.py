"""One benchmark for every server a user might pick: the same model, runtime, threads and stage functions behind each.

    bench/peers/setup                                      # each peer's venv from its own lock (once)
    .venv/bin/python bench/peers/run.py --quick            # a short profile (a few minutes)
    .venv/bin/python bench/peers/run.py                    # the full profile
    .venv/bin/python bench/peers/run.py --peers fishdreamer triton --background-load 1
    .venv/bin/python bench/peers/run.py --frames 1280x960 --rounds 2   # one size, fewer rounds

Peers: ``fishdreamer`` (this service), ``triton`` (PyTriton 0.7.0: tritonserver + DynamicBatcher),
``litserve``, ``ray`` (Ray Serve, ``@serve.batch``), ``bentoml`` (BentoML 1.4, ``batchable=True``) and
``mlserver`` (MLServer 1.7, a custom MLModel with adaptive batching). Each serves bench/peers/stages.py's
FrameWork (the service pipeline's stage functions) with the same runtime, threads, max batch size and batch
delay (BentoML's batch window is its own adaptive one: it has no fixed delay to set). One server runs at a
time, started afresh each round (start-up to ready is measured), the order rotated between rounds; medians
over the rounds with their spread (max - min).

The load generator (this process, httpx on loopback) sends each server the same frames: closed loop
at each concurrency, then open loop at a fixed rate of 50 % and 90 % of the capacity that server just
showed (latency from each request's scheduled send time, so a stalled server cannot hide its queue:
no coordinated omission). Every warm-up answer is checked pixel for pixel (observed pixels preserved);
every timed answer must carry a completed image. CPU ms per frame and peak RSS are the server's whole
process tree (/proc: utime+stime, each process' VmHWM summed).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from bench.loadgen import (  # noqa: E402
    ImageChecker,
    Served,
    camera_frames,
    closed_loop,
    free_port,
    percentile,
    start_fishdreamer,
    wait_http_ready,
    weights_for_bench,
)
from bench.peers.stages import PeerSettings  # noqa: E402

PEERS_DIR = Path(__file__).resolve().parent
PEERS = ("fishdreamer", "triton", "litserve", "ray", "bentoml", "mlserver")
READY = {"triton": "/v2/models/fishdreamer/ready", "mlserver": "/v2/models/fishdreamer/ready", "bentoml": "/readyz"}
ROUTE = {"triton": "/v2/models/fishdreamer/infer", "mlserver": "/v2/models/fishdreamer/infer"}
THREE_PORTS = {"triton", "mlserver"}  # HTTP on p, gRPC on p+1, metrics on p+2
_TICKS = os.sysconf("SC_CLK_TCK")


# --- starting each peer ---------------------------------------------------------------------------
def peer_python(peer: str) -> Path:
    return PEERS_DIR / f".venv-{peer}" / "bin" / "python"


def start_peer(peer: str, settings: PeerSettings, scratch: Path) -> Served:
    if peer == "fishdreamer":
        return start_fishdreamer(
            settings.weights,
            log_path=scratch / "fishdreamer.log", runtime=settings.runtime, torch_threads=settings.threads,
            max_batch_size=settings.max_batch_size, max_batch_delay_ms=settings.max_batch_delay_ms,
            max_queue=512, request_timeout_s=600,
            # the peers admit every request; the default 1536 MiB budget answers 429 (retry in 1 s) to part of
            # 64 concurrent 1.2 MP frames, by design: here every request is served, as by the peers
            max_request_memory_mib=8192,
        )  # fmt: skip
    python = peer_python(peer)
    if not python.exists():
        raise SystemExit(f"{peer}: no venv at {python.parent.parent}; run bench/peers/setup {peer}")
    port = _three_free_ports() if peer in THREE_PORTS else free_port()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    process = subprocess.Popen(
        [str(python), str(PEERS_DIR / f"serve_{peer}.py"), *settings.argv(), "--port", str(port)],
        cwd=scratch, env=env, start_new_session=True,  # its own group: stopping it stops its children
        stdout=(scratch / f"{peer}.log").open("ab"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    wait_http_ready(process, url + READY.get(peer, "/health"), timeout=600)
    return Served(process, url, ROUTE.get(peer, "/predict"), group=True)


def _three_free_ports() -> int:
    """A port p with p+1 (gRPC) and p+2 (metrics) free too: Triton and MLServer open all three."""
    import socket

    for _ in range(50):
        port = free_port()
        try:
            for offset in (1, 2):
                with socket.socket() as sock:
                    sock.bind(("127.0.0.1", port + offset))
            return port
        except OSError:
            continue
    raise SystemExit("no three consecutive free ports")


# --- one request, in each peer's own protocol -----------------------------------------------------
def make_sender(peer: str, client, path: str, frames: list[bytes], checker: ImageChecker | None):
    async def send(index: int) -> tuple[bool, int, str]:
        data = frames[index]
        if peer == "triton":  # KServe v2 with the binary tensor extension: BYTES = 4-byte length + bytes
            header = json.dumps({
                "inputs": [{"name": "frame", "shape": [1, 1], "datatype": "BYTES",
                            "parameters": {"binary_data_size": 4 + len(data)}}],
                "outputs": [{"name": "answer", "parameters": {"binary_data": True}}],
            }).encode()  # fmt: skip
            response = await client.post(
                path, content=header + struct.pack("<I", len(data)) + data,
                headers={"Inference-Header-Content-Length": str(len(header)),
                         "Content-Type": "application/octet-stream"},
            )  # fmt: skip
            if response.status_code != 200:
                return False, 0, f"{response.status_code}: {response.text[:200]}"
            split = int(response.headers.get("Inference-Header-Content-Length", len(response.content)))
            tensor = response.content[split:]
            body = json.loads(tensor[4 : 4 + struct.unpack("<I", tensor[:4])[0]])
        elif peer == "mlserver":  # KServe v2 JSON (MLServer has no binary extension): the frame as base64 BYTES
            request = {"inputs": [{"name": "frame", "shape": [1], "datatype": "BYTES",
                                   "parameters": {"content_type": "base64"},
                                   "data": [base64.b64encode(data).decode("ascii")]}]}  # fmt: skip
            response = await client.post(path, json=request)
            if response.status_code != 200:
                return False, 0, f"{response.status_code}: {response.text[:200]}"
            body = json.loads(response.json()["outputs"][0]["data"][0])
        else:
            route = "/complete" if peer == "fishdreamer" else path
            response = await client.post(route, files={"image": ("frame.jpg", data, "image/jpeg")})
            if response.status_code != 200:
                return False, 0, f"{response.status_code}: {response.text[:200]}"
            body = response.json()
            if peer == "bentoml":  # a batchable API answers each request's own batch: a list of one answer
                body = body[0]
        if checker is not None:
            problem = checker.check(index, body)
            if problem:
                return False, 0, problem
        elif not body.get("completed_image_png"):
            return False, 0, "no completed image"
        return True, int(body["metrics"]["batch_size"]), ""

    return send


# --- the server's process tree: CPU time and peak memory ------------------------------------------
def process_tree(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, stack = [], [root]
    while stack:
        pid = stack.pop()
        found.append(pid)
        stack.extend(children.get(pid, []))
    return found


def tree_cpu_s(root: int) -> float:
    total = 0
    for pid in process_tree(root):
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime
        except (OSError, ValueError, IndexError):
            pass
    return total / _TICKS


def tree_peak_rss_mib(root: int) -> float:
    total = 0.0
    for pid in process_tree(root):
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    total += int(line.split()[1]) / 1024
        except OSError:
            pass
    return total


# --- load ----------------------------------------------------------------------------------------
async def open_loop(send: Callable[[int], Awaitable[tuple[bool, int, str]]], count: int, rate: float, n: int):
    """``n`` requests at ``rate``/s on a fixed schedule; latency from the scheduled time."""
    latencies: list[float] = []
    failures: list[str] = []
    began = time.perf_counter()

    async def one(i: int) -> None:
        scheduled = began + i / rate
        await asyncio.sleep(max(0.0, scheduled - time.perf_counter()))
        ok, _, problem = await send(i % count)
        (latencies.append(time.perf_counter() - scheduled) if ok else failures.append(problem))

    await asyncio.gather(*(one(i) for i in range(n)))
    wall = time.perf_counter() - began
    return {"throughput": len(latencies) / wall, "p50": percentile(latencies, 50) * 1000,
            "p99": percentile(latencies, 99) * 1000, "failed": len(failures),
            "failure": failures[0] if failures else ""}  # fmt: skip


@dataclass
class Profile:
    concurrency: tuple[int, ...]
    requests: dict[int, int]
    open_requests: int
    rounds: int
    max_seconds: float


QUICK = Profile((1, 16), {1: 6, 16: 24}, 12, 2, 60.0)
FULL = Profile((1, 16, 64), {1: 32, 16: 128, 64: 256}, 96, 3, 180.0)


async def measure_server(peer: str, served: Served, frames: list[bytes], profile: Profile, checker: ImageChecker):
    import httpx

    rows: dict[str, dict[str, float]] = {}
    limits = httpx.Limits(max_connections=512, max_keepalive_connections=512)
    async with httpx.AsyncClient(base_url=served.url, timeout=600, limits=limits) as client:
        checked = make_sender(peer, client, served.path, frames, checker)
        warm = await closed_loop(checked, len(frames), 2, len(frames), 600)  # every answer checked
        if warm.failures:
            raise SystemExit(f"{peer}: wrong answers in the warm-up, e.g. {warm.failures[0]}")
        send = make_sender(peer, client, served.path, frames, None)
        capacity = 0.0
        for c in profile.concurrency:
            cpu0, began = tree_cpu_s(served.process.pid), time.perf_counter()
            result = await closed_loop(send, len(frames), c, profile.requests[c], profile.max_seconds)
            if result.failures:
                raise SystemExit(f"{peer} c={c}: {len(result.failures)} failed, e.g. {result.failures[0]}")
            summary = result.summary()
            summary["cpu_ms"] = (tree_cpu_s(served.process.pid) - cpu0) * 1000 / max(1, summary["ok"])
            summary["wall_s"] = time.perf_counter() - began
            rows[f"closed c={c}"] = summary
            capacity = max(capacity, summary["throughput"])
        for share in (0.5, 0.9):
            cpu0 = tree_cpu_s(served.process.pid)
            summary = await open_loop(send, len(frames), share * capacity, profile.open_requests)
            if summary["failed"]:
                raise SystemExit(f"{peer} open {share:.0%}: {summary['failed']} failed, e.g. {summary['failure']}")
            summary["cpu_ms"] = (tree_cpu_s(served.process.pid) - cpu0) * 1000 / profile.open_requests
            summary["rate"] = share * capacity
            rows[f"open {share:.0%} ({share * capacity:.1f}/s)"] = summary
    return rows


def cpu_description() -> str:
    from model.runtime.cpu_features import available_cpus, cpu_flags, cpu_model

    simd = [f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16") if f in cpu_flags()]
    return f"{cpu_model()}, {available_cpus()} usable CPUs, flags: {' '.join(simd)}; loadavg {os.getloadavg()[0]:.2f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--peers", nargs="+", default=list(PEERS), choices=PEERS)
    parser.add_argument("--quick", action="store_true", help="short profile: c=1,16, 2 rounds, one frame size")
    parser.add_argument("--frames", nargs="+", help="WxH[:png] (default 1280x960 1920x1080 640x480; quick 1280x960)")
    parser.add_argument("--weights", help="weights directory (default: the embedded weights)")
    parser.add_argument("--runtime", default="openvino", choices=("torch", "onnxruntime", "openvino"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--max-batch-size", type=int, default=2)
    parser.add_argument("--max-batch-delay-ms", type=float, default=5.0)
    parser.add_argument("--distinct", type=int, default=8, help="distinct frames per size (default 8)")
    parser.add_argument("--background-load", type=int, default=0, metavar="N", help="N busy-loop processes")
    parser.add_argument("--rounds", type=int, help="rounds (default: the profile's, 2 quick / 3 full)")
    args = parser.parse_args()
    profile = QUICK if args.quick else FULL
    profile = replace(profile, rounds=args.rounds) if args.rounds else profile
    sizes = args.frames or (["1280x960"] if args.quick else ["1280x960", "1920x1080", "640x480"])

    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        os.environ["FISHDREAMER_CACHE"] = str(scratch / "cache")  # one ONNX export for every peer
        weights, source = weights_for_bench(args.weights, 256, scratch)
        settings = PeerSettings(weights, args.runtime, args.threads, args.max_batch_size, args.max_batch_delay_ms)
        from model.predictor import Predictor

        Predictor.load(weights, runtime=args.runtime, device="cpu")  # the export, before any start-up is timed
        print(f"# {cpu_description()}")
        print(f"# weights: {source}; runtime {args.runtime}, {args.threads} threads, max batch "
              f"{args.max_batch_size}, delay {args.max_batch_delay_ms} ms; {profile.rounds} rounds; "
              f"peers {' '.join(args.peers)}", flush=True)  # fmt: skip
        background = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.background_load)]
        results: dict[tuple[str, str, str], list[dict[str, float]]] = {}
        startups: dict[str, list[float]] = {peer: [] for peer in args.peers}
        try:
            for size in sizes:
                width, height = (int(v) for v in size.split(":")[0].split("x"))
                fmt = "png" if size.endswith(":png") else "jpeg"
                frames = camera_frames(args.distinct, width, height, fmt=fmt)
                checker = ImageChecker(frames)
                for round_index in range(profile.rounds):
                    shift = round_index % len(args.peers)
                    for peer in args.peers[shift:] + args.peers[:shift]:  # rotated: no peer always goes first
                        began = time.perf_counter()
                        served = start_peer(peer, settings, scratch)
                        startups[peer].append(time.perf_counter() - began)
                        try:
                            rows = asyncio.run(measure_server(peer, served, frames, profile, checker))
                            peak = tree_peak_rss_mib(served.process.pid)
                        finally:
                            served.stop()
                        for load, row in rows.items():
                            row["rss_mib"] = peak
                            results.setdefault((size, load.split(" (")[0], peer), []).append(row)
                            print(f"  {size} round {round_index + 1} {peer:<11} {load:<22} "
                                  f"{row['throughput']:6.2f} fr/s p50 {row['p50']:7.1f} p99 {row['p99']:7.1f} ms "
                                  f"cpu {row['cpu_ms']:6.1f} ms/fr rss {peak:6.0f} MiB", flush=True)  # fmt: skip
        finally:
            for process in background:
                process.kill()
                process.wait()
    print_table(results, startups)
    return 0


def _median_spread(values: list[float]) -> str:
    return f"{statistics.median(values):.1f} ±{(max(values) - min(values)) / 2:.1f}"


def print_table(results, startups) -> None:
    print("\n| frames | load | server | frames/s | p50 ms | p99 ms | CPU ms/frame | peak RSS MiB | start-up s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (size, load, peer), rows in results.items():
        cells = [_median_spread([r[k] for r in rows]) for k in ("throughput", "p50", "p99", "cpu_ms", "rss_mib")]
        print(f"| {size} | {load} | {peer} | " + " | ".join(cells) + f" | {_median_spread(startups[peer])} |")
    print("\nmedian over rounds ± half the spread (max - min)/2")


if __name__ == "__main__":
    sys.exit(main())
