"""Fleet batch: ``fishdreamer batch --engine ray`` (1 and 2 actors) against the gRPC fleet client, same frames.

    .venv/bin/python bench/bench_batch.py                           # 64 frames of 640x480, embedded weights
    .venv/bin/python bench/bench_batch.py --frames 16 --image 320x240 --rounds 1     # smoke

All engines run the real CLI path (``service.cli.main(["batch", ...])``) in this process on the same
generated frames, writing the same outputs into fresh folders:

- gRPC: one local ``fishdreamer serve`` (auto batch, one torch thread), started and warmed before the
  clock starts, as a fleet's server would be; the client streams the folder over CompleteStream.
- Ray: a local Ray (``num_cpus`` = --ray-cpus, loopback) started before the clock; the clock includes
  what a Ray job pays every time: starting the actors and loading one model in each.

"frames/s" = frames / wall time of the command; "first output s" = when the first frame's metrics
JSON was written (Ray: actor start and model load); "steady frames/s" = frames after the first /
the time from the first output to the last (both engines hand results back per model batch).
Ratios are against the gRPC client measured in the same run. Loopback only; bounded. Not a test: it prints numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.loadgen import fisheye_images, start_fishdreamer, weights_for_bench  # noqa: E402


def run_batch(argv: list[str], out: Path) -> dict[str, float]:
    """One ``fishdreamer batch`` run: wall time, time to the first output, frames completed."""
    from service.cli import main

    started, started_at = time.perf_counter(), time.time()
    with contextlib.redirect_stderr(io.StringIO()):  # progress bars
        status = main([*argv, "--out", str(out)])
    wall = time.perf_counter() - started
    with (out / "metrics.csv").open(newline="") as handle:
        ok = sum(row["status"] == "ok" for row in csv.DictReader(handle))
    written = sorted(p.stat().st_mtime for p in out.glob("*_metrics.json"))
    steady = (len(written) - 1) / (written[-1] - written[0]) if len(written) > 1 else float("nan")
    return {"status": status, "ok": ok, "wall": wall, "first": written[0] - started_at, "steady": steady}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", help="weights directory (default: embedded, else seeded compact)")
    parser.add_argument("--size", type=int, default=256, help="model size of the seeded stand-in weights")
    parser.add_argument("--frames", type=int, default=64, help="frames in the folder (default 64)")
    parser.add_argument("--image", default="640x480", help="frame size WxH (default 640x480)")
    parser.add_argument("--replicas", nargs="+", type=int, default=[1, 2], help="Ray actor counts (default 1 2)")
    parser.add_argument(
        "--batch-size", type=int, default=2, help="Ray frames per model batch (default 2 = the server's CPU auto batch)"
    )
    parser.add_argument("--max-in-flight", type=int, default=8, help="gRPC client window (default 8)")
    parser.add_argument("--runtime", default="torch", help="the model runtime of every engine (default torch)")
    parser.add_argument("--ray-cpus", type=int, default=2, help="CPUs the local Ray offers (default 2)")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved repetitions; medians are shown")
    args = parser.parse_args()
    width, height = map(int, args.image.split("x"))

    from service.batch.ray_batch import LOOPBACK_ONLY

    os.environ.update(LOOPBACK_ONLY)
    import ray

    with tempfile.TemporaryDirectory(prefix="bench-batch-") as scratch_name:
        scratch = Path(scratch_name)
        weights, described = weights_for_bench(args.weights, args.size, scratch)
        frames = scratch / "frames"
        frames.mkdir()
        for index, image in enumerate(fisheye_images(args.frames, width, height)):
            (frames / f"frame{index:04d}.png").write_bytes(image)

        server = start_fishdreamer(weights, torch_threads=1, runtime=args.runtime)
        ray.init(num_cpus=args.ray_cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)
        engines = [
            ("gRPC client → 1 server", ["--grpc", server.grpc_address, "--max-in-flight", str(args.max_in_flight)])
        ]
        engines += [
            (
                f"Ray Data, {n} actor{'s' if n > 1 else ''}",
                [
                    "--engine",
                    "ray",
                    "--replicas",
                    str(n),
                    "--batch-size",
                    str(args.batch_size),
                    "--weights",
                    weights,
                    "--device",
                    "cpu",
                    "--torch-threads",
                    "1",
                    "--runtime",
                    args.runtime,
                ],
            )
            for n in args.replicas
        ]
        results: dict[str, list[dict[str, float]]] = {name: [] for name, _ in engines}
        try:
            for round_index in range(args.rounds):
                for engine_index, (name, engine_args) in enumerate(engines):
                    out = scratch / f"out-round{round_index}-engine{engine_index}"
                    result = run_batch(["batch", str(frames), *engine_args], out)
                    if result["ok"] != args.frames:
                        raise SystemExit(f"{name}: only {result['ok']}/{args.frames} frames completed")
                    results[name].append(result)
                    print(f"round {round_index + 1} {name}: {result['wall']:.2f} s", file=sys.stderr)
        finally:
            ray.shutdown()
            server.stop()

    print(
        f"\n{args.frames} frames of {width}×{height} px, weights: {described}, Ray batch {args.batch_size}, "
        f"gRPC window {args.max_in_flight}, local Ray with {args.ray_cpus} CPUs; medians of {args.rounds} round(s)\n"
    )
    print("| engine | wall s | first output s | frames/s | steady frames/s | frames/s vs gRPC | steady vs gRPC |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    baseline = steady_baseline = None
    for name, runs in results.items():
        wall = statistics.median(r["wall"] for r in runs)
        first = statistics.median(r["first"] for r in runs)
        steady = statistics.median(r["steady"] for r in runs)
        rate = args.frames / wall
        baseline, steady_baseline = baseline or rate, steady_baseline or steady
        print(
            f"| {name} | {wall:.2f} | {first:.2f} | {rate:.2f} | {steady:.2f} | {rate / baseline:.2f} | "
            f"{steady / steady_baseline:.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
