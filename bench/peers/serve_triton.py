"""Triton Inference Server (PyTriton 0.7.0) serving FrameWork: its DynamicBatcher forms the batches.

    bench/peers/.venv-triton/bin/python bench/peers/serve_triton.py --weights W --port 8000

One model instance, ``max_batch_size`` and ``max_queue_delay`` as the other peers'; requests are KServe
v2 (Open Inference Protocol) with one BYTES input (the encoded frame) and one BYTES output (the JSON
answer), sent with Triton's binary tensor extension.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import cv2
import numpy as np

if not hasattr(cv2, "IMWRITE_PNG_FILTER"):
    # PyTriton's Python backend stub is built for numpy 1.x, which holds OpenCV at 4.11 here: it has no PNG
    # filter choice and ignores the key, so this peer's PNGs use OpenCV's default filter (same pixels).
    cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP = 19, 32  # OpenCV >= 4.12's values
from pytriton.decorators import batch
from pytriton.model_config import DynamicBatcher, ModelConfig, Tensor
from pytriton.triton import Triton, TritonConfig

from bench.peers.stages import FrameWork, add_settings_arguments, settings_from


def main() -> int:
    parser = argparse.ArgumentParser()
    add_settings_arguments(parser)
    args = parser.parse_args()
    settings = settings_from(args)
    work = FrameWork(settings)

    @batch
    def infer(frame: np.ndarray) -> dict[str, np.ndarray]:
        answers = work.complete([bytes(row[0]) for row in frame])
        return {"answer": np.array([[json.dumps(a).encode()] for a in answers], dtype=np.object_)}

    config = TritonConfig(
        http_address="127.0.0.1", http_port=args.port, grpc_address="127.0.0.1", grpc_port=args.port + 1,
        metrics_port=args.port + 2, log_verbose=0,
    )  # fmt: skip
    with Triton(config=config) as triton:
        triton.bind(
            model_name="fishdreamer",
            infer_func=infer,
            inputs=[Tensor(name="frame", dtype=np.bytes_, shape=(1,))],
            outputs=[Tensor(name="answer", dtype=np.bytes_, shape=(1,))],
            config=ModelConfig(
                max_batch_size=settings.max_batch_size,
                batcher=DynamicBatcher(max_queue_delay_microseconds=int(settings.max_batch_delay_ms * 1000)),
            ),
            strict=False,
        )
        triton.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
