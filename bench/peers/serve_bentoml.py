"""BentoML 1.4 serving FrameWork: one service worker whose adaptive batching (``batchable=True``) forms the batches.

    bench/peers/.venv-bentoml/bin/python bench/peers/serve_bentoml.py --weights W --port 8000

Run, this script puts its settings in the environment and becomes ``bentoml serve`` of its own
``FrameService``, which that server's worker imports again. ``POST /predict`` takes the multipart frame and
answers a list of one answer (a batchable API's request is a batch of its own); ``GET /readyz`` is BentoML's.
BentoML's batch window is adaptive, with no fixed wait to set: ``max_latency_ms`` is a deadline past which its
dispatcher drops a request (503), so it is the load generator's request timeout here, not the batch delay.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("BENTOML_DO_NOT_TRACK", "True")  # no usage report: the bench runs offline

import bentoml

from bench.peers.stages import FrameWork, PeerSettings, add_settings_arguments, settings_from

REPO = Path(__file__).resolve().parents[2]
SETTINGS_ENV = "FISHDREAMER_PEER_SETTINGS"
TIMEOUT_S = 600  # as the other peers' request timeout


def peer_settings() -> tuple[PeerSettings, int | None]:
    """The command line when run (and its port); the environment that run left when ``bentoml serve`` imports us."""
    if SETTINGS_ENV in os.environ:
        return PeerSettings(**json.loads(os.environ[SETTINGS_ENV])), None
    parser = argparse.ArgumentParser()
    add_settings_arguments(parser)
    args = parser.parse_args()
    settings = settings_from(args)
    os.environ[SETTINGS_ENV] = json.dumps(asdict(settings))
    return settings, args.port


SETTINGS, PORT = peer_settings()


@bentoml.service(workers=1, traffic={"timeout": TIMEOUT_S})
class FrameService:
    def __init__(self) -> None:
        self.work = FrameWork(SETTINGS)

    @bentoml.api(
        route="/predict", batchable=True, max_batch_size=SETTINGS.max_batch_size, max_latency_ms=TIMEOUT_S * 1000
    )
    def predict(self, image: list[Path]) -> list[dict[str, Any]]:
        return self.work.complete([path.read_bytes() for path in image])


def main() -> int:
    command = ["bentoml", "serve", "bench.peers.serve_bentoml:FrameService", "--working-dir", str(REPO),
               "--host", "127.0.0.1", "--port", str(PORT)]  # fmt: skip
    os.execv(sys.executable, [sys.executable, "-m", *command])  # the same process (group): stopping it stops all
    return 0


if __name__ == "__main__":
    sys.exit(main())
