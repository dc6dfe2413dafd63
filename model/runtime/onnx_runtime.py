"""ONNX Runtime: CPU execution provider here, CUDA when onnxruntime-gpu and a device are present."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from model.errors import FishDreamerError
from model.export import INPUT_NAME
from model.runtime import RuntimeInfo

log = logging.getLogger(__name__)


def choose_providers(device: str) -> list[str]:
    import onnxruntime as ort

    available = ort.get_available_providers()
    if device in ("auto", "cuda") and "CUDAExecutionProvider" in available:
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    if device == "cuda":
        raise FishDreamerError("device=cuda needs onnxruntime-gpu with a CUDA device; use device=auto or cpu")
    if device == "auto":
        log.info("device=auto: no CUDA execution provider, ONNX Runtime runs on the CPU")
    return ["CPUExecutionProvider"]


class OnnxRuntime:
    def __init__(
        self, onnx_path: str | Path, device: str = "auto", precision: str = "fp32", threads: int | None = None
    ) -> None:
        import onnxruntime as ort

        if precision != "fp32":
            raise FishDreamerError(
                f"the onnxruntime runtime runs fp32 models; precision {precision!r} needs runtime=torch"
            )
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if threads:
            options.intra_op_num_threads = threads
        providers = choose_providers(device)
        self.session = ort.InferenceSession(str(onnx_path), sess_options=options, providers=providers)
        used = self.session.get_providers()
        self.info = RuntimeInfo("onnxruntime", "cuda" if used[0].startswith("CUDA") else "cpu", "fp32", ",".join(used))

    def run(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        images, logits = self.session.run(None, {INPUT_NAME: np.ascontiguousarray(batch, dtype=np.float32)})
        return images, logits
