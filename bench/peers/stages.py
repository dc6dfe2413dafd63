"""The work every peer serves, per frame: the service pipeline's own stage functions around one batched model call.

Imported inside each peer's venv (the checkout on PYTHONPATH): decode the JPEG/PNG, find the FoV circle and
prepare the canvas, run the batch, composite, summarise, encode the three PNGs of the JSON answer — the same
answer `fishdreamer serve` gives, so one load generator checks every peer the same way.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Any

import numpy as np

MAX_PIXELS = 4096 * 4096


@dataclass
class PeerSettings:
    weights: str
    runtime: str
    threads: int
    max_batch_size: int
    max_batch_delay_ms: float

    def argv(self) -> list[str]:
        return [
            "--weights", self.weights, "--runtime", self.runtime, "--threads", str(self.threads),
            "--max-batch-size", str(self.max_batch_size), "--max-batch-delay-ms", str(self.max_batch_delay_ms),
        ]  # fmt: skip


def add_settings_arguments(parser) -> None:
    parser.add_argument("--weights", required=True)
    parser.add_argument("--runtime", default="openvino")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--max-batch-size", type=int, default=2)
    parser.add_argument("--max-batch-delay-ms", type=float, default=5.0)
    parser.add_argument("--port", type=int, required=True)


def settings_from(args) -> PeerSettings:
    return PeerSettings(args.weights, args.runtime, args.threads, args.max_batch_size, args.max_batch_delay_ms)


class FrameWork:
    """Load once, then ``prepare`` per request, ``complete`` per batch."""

    def __init__(self, settings: PeerSettings) -> None:
        import torch

        from model.predictor import Predictor

        torch.set_num_threads(settings.threads)
        self.predictor = Predictor.load(
            settings.weights, runtime=settings.runtime, device="cpu", threads=settings.threads
        )
        self.predictor.warmup(tuple(range(1, settings.max_batch_size + 1)))

    def prepare(self, data: bytes) -> tuple[Any, Any]:
        from service.core.pipeline import CompletionRequest, decode_stage, prepare_stage

        decoded = decode_stage(CompletionRequest(image=data), MAX_PIXELS)
        return decoded, prepare_stage(self.predictor, decoded, None)

    def infer(self, frames: list[tuple[Any, Any]]) -> list[tuple[Any, Any, Any]]:
        from service.core.batcher import InferenceResult

        images, logits = self.predictor.run_batch(np.stack([prepared.model_input for _, prepared in frames]))
        size = len(frames)
        return [
            (decoded, prepared, InferenceResult(images[i], logits[i], size, 0.0, 0.0))
            for i, (decoded, prepared) in enumerate(frames)
        ]

    def answer(self, output: tuple[Any, Any, Any]) -> dict[str, Any]:
        from service.core.pipeline import OutputOptions, encode_stage, finish_stage, summarize_stage

        decoded, prepared, inference = output
        completion = finish_stage(self.predictor, prepared, inference)
        summary = summarize_stage(self.predictor, completion, decoded)
        encoded = encode_stage(completion, OutputOptions())
        circle = completion.fov_circle

        def b64(data: bytes | None) -> str | None:
            return base64.b64encode(data).decode("ascii") if data is not None else None

        return {
            "width": int(completion.completed_image.shape[1]),
            "height": int(completion.completed_image.shape[0]),
            "fov_circle": {"cx": circle.cx, "cy": circle.cy, "r": circle.r},
            "completed_image_png": b64(encoded.completed_image_png),
            "label_png": b64(encoded.label_png),
            "label_color_png": b64(encoded.label_color_png),
            "metrics": {"batch_size": inference.batch_size, **summary},
        }

    def complete(self, payloads: list[bytes]) -> list[dict[str, Any]]:
        return [self.answer(output) for output in self.infer([self.prepare(data) for data in payloads])]
