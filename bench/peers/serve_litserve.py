"""LitServe serving FrameWork: its API server process plus one inference worker that batches.

bench/peers/.venv-litserve/bin/python bench/peers/serve_litserve.py --weights W --port 8000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import litserve as ls

from bench.peers.stages import FrameWork, PeerSettings, add_settings_arguments, settings_from


class FrameAPI(ls.LitAPI):
    def __init__(self, settings: PeerSettings) -> None:
        super().__init__(max_batch_size=settings.max_batch_size, batch_timeout=settings.max_batch_delay_ms / 1000)
        self.settings = settings

    def setup(self, device: str) -> None:
        self.work = FrameWork(self.settings)

    # No annotations on decode_request's request nor encode_response's return: LitServe takes them for the
    # route's request and response types, and postponed annotations make them strings (FastAPI's 422 "query request").
    def decode_request(self, request):
        return self.work.prepare(request["image"].file.read())

    def batch(self, inputs: list[Any]) -> list[Any]:
        return inputs

    def predict(self, frames: list[Any]) -> list[Any]:
        return self.work.infer(frames)

    def unbatch(self, outputs: list[Any]) -> list[Any]:
        return outputs

    def encode_response(self, output: Any):
        return self.work.answer(output)


def main() -> int:
    parser = argparse.ArgumentParser()
    add_settings_arguments(parser)
    args = parser.parse_args()
    api = FrameAPI(settings_from(args))
    server = ls.LitServer(api, accelerator="cpu", devices=1, workers_per_device=1, timeout=300)
    server.run(host="127.0.0.1", port=args.port, log_level="warning", generate_client_file=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
