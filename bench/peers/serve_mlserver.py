"""MLServer 1.7 serving FrameWork: a custom MLModel runtime whose adaptive batching forms the batches.

    bench/peers/.venv-mlserver/bin/python bench/peers/serve_mlserver.py --weights W --port 8000

One model, ``fishdreamer``, with ``max_batch_size`` / ``max_batch_time`` as the other peers' batch settings, in
MLServer's default one inference worker process. Requests are KServe v2 REST (JSON: MLServer has no binary
tensor extension): one BYTES input ``frame`` (the encoded frame, base64) and one BYTES output ``answer``
(the JSON answer). HTTP on ``--port``, gRPC on +1, metrics on +2.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from mlserver import MLModel, MLServer
from mlserver.codecs import Base64Codec, StringCodec
from mlserver.settings import ModelParameters, ModelSettings, Settings
from mlserver.types import InferenceRequest, InferenceResponse

from bench.peers.stages import FrameWork, PeerSettings, add_settings_arguments, settings_from

MODEL = "fishdreamer"


class FrameModel(MLModel):
    async def load(self) -> bool:
        self.work = FrameWork(PeerSettings(**self.settings.parameters.extra["peer"]))
        return True

    async def predict(self, payload: InferenceRequest) -> InferenceResponse:
        frames = Base64Codec.decode_input(payload.inputs[0])  # the whole adaptive batch, one frame per row
        answers = [json.dumps(answer) for answer in self.work.complete(frames)]
        return InferenceResponse(model_name=self.name, outputs=[StringCodec.encode_output("answer", answers)])


def model_settings(settings: PeerSettings) -> ModelSettings:
    return ModelSettings(
        name=MODEL,
        implementation="bench.peers.serve_mlserver.FrameModel",  # importable by the inference worker too
        max_batch_size=settings.max_batch_size,
        max_batch_time=settings.max_batch_delay_ms / 1000,
        parameters=ModelParameters(extra={"peer": asdict(settings)}),
    )


def main() -> int:
    parser = argparse.ArgumentParser()
    add_settings_arguments(parser)
    args = parser.parse_args()
    server = Settings(
        host="127.0.0.1", http_port=args.port, grpc_port=args.port + 1, metrics_port=args.port + 2,
        debug=False, load_models_at_startup=True,
    )  # fmt: skip
    asyncio.run(serve(server, model_settings(settings_from(args))))
    return 0


async def serve(server: Settings, model: ModelSettings) -> None:
    await MLServer(server).start([model])  # MLServer starts its inference pool on the running loop


if __name__ == "__main__":
    sys.exit(main())
