"""OpenVINO: Intel's CPU runtime, compiled from the cached ONNX export (the ``openvino`` extra).

On this project's compact model it is the fastest fp32 CPU runtime measured (bench/bench_model.py).
Its CPU plugin would silently run bf16 on CPUs with AMX; the precision is always set explicitly so
``fp32`` means fp32, and ``bf16`` is refused where the CPU has no hardware bf16 (emulated bf16 was
measured 2-4× slower than fp32).

Batches of up to ``STATIC_BATCH_LIMIT`` frames get a static-shape compile per size, made on first use
(the server's warm-up runs every size it forms), larger ones the dynamic-batch compile. Measured on
the compact model at 256 px, 2 threads (``bench/bench_model.py --batch-sizes 1 2 4 --repeats 10``):
static 45.9 vs dynamic 52.0 ms/frame at batch 1, 46.8 vs 47.4 at batch 2 — so only batch 1 gets one;
each compile costs about 2 s of start-up and its own copy of the weights.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from model.errors import FishDreamerError
from model.runtime import RuntimeInfo
from model.runtime.cpu_features import has_hardware_bf16

_PRECISION_HINTS = {"fp32": "f32", "bf16": "bf16"}
STATIC_BATCH_LIMIT = 1  # larger batches share one dynamic-shape compile


def openvino_available() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


class OpenVinoRuntime:
    def __init__(
        self,
        onnx_path: str | Path,
        device: str = "auto",
        precision: str = "fp32",
        threads: int | None = None,
        static_batch_limit: int | None = None,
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
        self._core = ov.Core()
        self._config: dict[str, object] = {
            "INFERENCE_PRECISION_HINT": _PRECISION_HINTS[precision],
            "PERFORMANCE_HINT": "LATENCY",  # one stream: the batcher already sends one batch at a time
        }
        if threads:
            self._config["INFERENCE_NUM_THREADS"] = int(threads)
        self._model = self._core.read_model(str(onnx_path))
        self._static_limit = STATIC_BATCH_LIMIT if static_batch_limit is None else static_batch_limit
        self._compiled: dict[int, object] = {}  # batch size (0 = dynamic) -> compiled model
        self._compile_lock = threading.Lock()
        self._local = threading.local()  # an infer request is not thread-safe; one per calling thread
        used = self._compiled_for(1).get_property("INFERENCE_NUM_THREADS")
        self.info = RuntimeInfo(
            "openvino",
            "cpu",
            precision,
            f"OpenVINO {ov.get_version().split('-')[0]} CPU, {used} threads, static shapes up to batch "
            f"{self._static_limit}",
        )

    def _shape_key(self, batch_size: int) -> int:
        """The compile a batch runs on: its own static shape, or 0 (the dynamic-batch compile)."""
        return batch_size if batch_size <= self._static_limit else 0

    def _compiled_for(self, batch_size: int):
        key = self._shape_key(batch_size)
        compiled = self._compiled.get(key)
        if compiled is None:
            with self._compile_lock:
                compiled = self._compiled.get(key)
                if compiled is None:
                    model = self._model.clone()
                    if key:
                        shape = [key, *[int(d.get_length()) for d in model.inputs[0].get_partial_shape()[1:]]]
                        model.reshape({model.inputs[0]: shape})
                    compiled = self._compiled[key] = self._core.compile_model(model, "CPU", self._config)
        return compiled

    def _request(self, batch_size: int):
        requests = getattr(self._local, "requests", None)
        if requests is None:
            requests = self._local.requests = {}
        key = self._shape_key(batch_size)
        request = requests.get(key)
        if request is None:
            request = requests[key] = self._compiled_for(batch_size).create_infer_request()
        return request

    def run(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        request = self._request(len(batch))
        request.infer({0: np.ascontiguousarray(batch, dtype=np.float32)})
        images_output, logits_output = request.model_outputs[:2]
        # copies: the request's output buffers are reused by its next inference
        images = np.array(request.get_tensor(images_output).data, dtype=np.float32)
        logits = np.array(request.get_tensor(logits_output).data, dtype=np.float32)
        return images, logits
