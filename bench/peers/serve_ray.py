"""Ray Serve serving FrameWork: one replica whose ``@serve.batch`` forms the batches, behind Serve's HTTP proxy.

    bench/peers/.venv-ray/bin/python bench/peers/serve_ray.py --weights W --port 8000

A local Ray (no dashboard) with one replica of ``max_batch_size`` / ``batch_wait_timeout_s`` as the other peers'
batch settings; ``POST /predict`` takes the multipart frame, ``GET /health`` answers once the replica is up.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report: the bench runs offline

import ray
from ray import serve
from starlette.requests import Request
from starlette.responses import JSONResponse, PlainTextResponse

from bench.peers.stages import FrameWork, PeerSettings, add_settings_arguments, settings_from


@serve.deployment(num_replicas=1, max_ongoing_requests=256)  # requests wait in the batch queue, not the router
class FrameDeployment:
    def __init__(self, settings: PeerSettings) -> None:
        self.work = FrameWork(settings)
        self.complete_batch.set_max_batch_size(settings.max_batch_size)
        self.complete_batch.set_batch_wait_timeout_s(settings.max_batch_delay_ms / 1000)

    @serve.batch
    async def complete_batch(self, frames: list[Any]) -> list[Any]:
        return self.work.infer(frames)

    async def __call__(self, request: Request) -> Any:
        if request.url.path.rstrip("/").endswith("/health"):
            return PlainTextResponse("ok")
        form = await request.form()
        frame = self.work.prepare(await form["image"].read())
        return JSONResponse(self.work.answer(await self.complete_batch(frame)))


def main() -> int:
    parser = argparse.ArgumentParser()
    add_settings_arguments(parser)
    args = parser.parse_args()
    settings = settings_from(args)
    # a cluster of its own ("local"), never one another process on this machine started
    ray.init(address="local", num_cpus=settings.threads, include_dashboard=False, log_to_driver=False)
    serve.start(http_options={"host": "127.0.0.1", "port": args.port}, logging_config={"log_level": "WARNING"})
    replica = FrameDeployment.options(ray_actor_options={"num_cpus": settings.threads})  # Ray's thread envs match
    serve.run(replica.bind(settings), route_prefix="/")
    threading.Event().wait()  # serve.run returned once the replica is up; serve until stopped
    return 0


if __name__ == "__main__":
    sys.exit(main())
