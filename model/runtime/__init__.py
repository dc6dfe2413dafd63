"""Runtimes: one interface (``run(batch) -> (images, logits)``) over PyTorch, ONNX Runtime and OpenVINO."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class RuntimeInfo:
    name: str  # "torch" | "onnxruntime" | "openvino"
    device: str  # "cpu" | "cuda"
    precision: str  # "fp32" | "bf16" | "fp16"
    detail: str = ""  # e.g. the execution providers or the CUDA device name


class Runtime(Protocol):
    info: RuntimeInfo

    def run(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``batch`` float32 [B, 3, S, S] -> (predicted images [B, 3, S, S], logits [B, K, S, S]), float32."""
        ...


RUNTIMES = ("torch", "onnxruntime", "openvino", "auto")  # auto: measured at start-up
DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("fp32", "bf16", "fp16", "auto")  # auto: fp32, or bf16/fp16 where native and faster
