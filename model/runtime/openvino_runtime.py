"""OpenVINO: Intel's CPU runtime, compiled from the cached ONNX export (the ``openvino`` extra).

On this project's compact model it is the fastest fp32 CPU runtime measured (bench/bench_model.py).
Its CPU plugin would silently run bf16 on CPUs with AMX; the precision is always set explicitly so
``fp32`` means fp32, and ``bf16`` is refused where the CPU has no hardware bf16 (emulated bf16 was
measured 2-4× slower than fp32).
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from model.errors import FishDreamerError
from model.runtime import RuntimeInfo
from model.runtime.cpu_features import has_hardware_bf16

_PRECISION_HINTS = {"fp32": "f32", "bf16": "bf16"}


def openvino_available() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


class OpenVinoRuntime:
    def __init__(
        self, onnx_path: str | Path, device: str = "auto", precision: str = "fp32", threads: int | None = None
    ) -> None:
        try:
            import openvino as ov
        except ImportError:
            raise FishDreamerError(
                "runtime openvino needs the openvino package (pip install 'fishdreamer-serving[openvino]')"
            ) from None
        if device == "cuda":
            raise FishDreamerError("the openvino runtime runs on the CPU here; use device=auto or cpu")
        if precision not in _PRECISION_HINTS:
            raise FishDreamerError(f"the openvino runtime runs fp32 or bf16, not {precision!r}")
        if precision == "bf16" and not has_hardware_bf16():
            raise FishDreamerError(
                "bf16 on openvino needs a CPU with hardware bf16 (avx512_bf16 or amx_bf16 in /proc/cpuinfo); "
                "without it bf16 is emulated and slower than fp32: use precision fp32"
            )
        core = ov.Core()
        config: dict[str, object] = {
            "INFERENCE_PRECISION_HINT": _PRECISION_HINTS[precision],
            "PERFORMANCE_HINT": "LATENCY",  # one stream: the batcher already sends one batch at a time
        }
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        self._compiled = core.compile_model(core.read_model(str(onnx_path)), "CPU", config)
        self._output_images, self._output_logits = self._compiled.outputs[:2]
        self._local = threading.local()  # an infer request is not thread-safe; one per calling thread
        used = self._compiled.get_property("INFERENCE_NUM_THREADS")
        self.info = RuntimeInfo(
            "openvino", "cpu", precision, f"OpenVINO {ov.get_version().split('-')[0]} CPU, {used} threads"
        )

    def _request(self):
        request = getattr(self._local, "request", None)
        if request is None:
            request = self._local.request = self._compiled.create_infer_request()
        return request

    def run(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        request = self._request()
        request.infer({0: np.ascontiguousarray(batch, dtype=np.float32)})
        # copies: the request's output buffers are reused by its next inference
        images = np.array(request.get_tensor(self._output_images).data, dtype=np.float32)
        logits = np.array(request.get_tensor(self._output_logits).data, dtype=np.float32)
        return images, logits
