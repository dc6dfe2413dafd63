"""One predictor interface over every runtime: prepare -> run_batch -> finish.

Callers (CLI, service, evaluation) never touch a runtime directly, so switching between PyTorch and
ONNX Runtime, CPU and CUDA, is a constructor argument.
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from model.errors import FishDreamerError
from model.frame import Completion, FovCircle, PreparedFrame
from model.runtime import DEVICES, PRECISIONS, RUNTIMES, Runtime
from model.weights import WeightsInfo, load_weights

log = logging.getLogger(__name__)

ONNX_FILE = "model.onnx"


@dataclass(frozen=True)
class ModelSpec:
    variant: str
    input_size: int
    num_classes: int
    input_channels: int  # 3 (the zeroed frame) or 4 (a fill variant: composite RGB + blind mask)
    class_names: list[str]
    palette: list[list[int]]
    runtime: str
    device: str
    precision: str
    runtime_detail: str
    weights_path: str
    weights_sha256: str
    parameters: int
    provenance: dict = field(default_factory=dict)


def onnx_cache_path(info: WeightsInfo) -> Path:
    """Where the ONNX export of these weights lives: a current export beside them, else the user cache.

    Never written into the weights directory, which for the embedded default is the installed package.
    """
    beside = info.path / ONNX_FILE
    if _onnx_is_current(beside, info):
        return beside
    cache = Path(os.environ.get("FISHDREAMER_CACHE", Path.home() / ".cache" / "fishdreamer"))
    # weights without a recorded hash are told apart by where they live
    key = info.sha256[:16] or hashlib.sha256(str(info.path.resolve()).encode()).hexdigest()[:16]
    return cache / f"{info.variant}-{key}.onnx"


def _onnx_is_current(onnx_path: Path, info: WeightsInfo) -> bool:
    stamp = onnx_path.with_suffix(".sha256")
    return onnx_path.exists() and stamp.exists() and stamp.read_text().strip() == info.sha256


def build_runtime(weights_path: str | Path | None, runtime: str, device: str, precision: str,
                  threads: int | None = None) -> tuple[Runtime, WeightsInfo]:
    if runtime not in RUNTIMES:
        raise FishDreamerError(f"unknown runtime {runtime!r}; use one of {', '.join(RUNTIMES)}")
    if device not in DEVICES:
        raise FishDreamerError(f"unknown device {device!r}; use one of {', '.join(DEVICES)}")
    if precision not in PRECISIONS:
        raise FishDreamerError(f"unknown precision {precision!r}; use one of {', '.join(PRECISIONS)}")
    if threads:
        import torch

        torch.set_num_threads(threads)
    model, info = load_weights(weights_path)
    if runtime == "torch":
        from model.runtime.torch_runtime import TorchRuntime

        return TorchRuntime(model, device, precision), info
    from model.export import export_onnx
    from model.runtime.onnx_runtime import OnnxRuntime

    onnx_path = onnx_cache_path(info)
    if not _onnx_is_current(onnx_path, info):
        log.info("exporting %s to ONNX at %s (once per weights file)", info.variant, onnx_path)
        export_onnx(model, info.input_size, onnx_path)
        onnx_path.with_suffix(".sha256").write_text(info.sha256 + "\n")
    return OnnxRuntime(onnx_path, device, precision, threads), info


class Predictor:
    """Loads weights into a runtime and runs the shared pre- and post-processing around it."""

    def __init__(self, runtime: Runtime, info: WeightsInfo) -> None:
        self.runtime = runtime
        self.info = info
        rt = runtime.info
        self.spec = ModelSpec(
            variant=info.variant, input_size=info.input_size, num_classes=info.config.num_classes,
            input_channels=info.config.input_channels,
            class_names=list(info.classes), palette=[list(c) for c in info.palette], runtime=rt.name,
            device=rt.device, precision=rt.precision, runtime_detail=rt.detail, weights_path=str(info.path),
            weights_sha256=info.sha256, parameters=info.parameters, provenance=dict(info.provenance),
        )

    @classmethod
    def load(cls, weights_path: str | Path | None = None, runtime: str = "torch", device: str = "auto",
             precision: str = "fp32", threads: int | None = None) -> Predictor:
        """``weights_path=None`` loads the embedded default weights."""
        rt, info = build_runtime(weights_path, runtime, device, precision, threads)
        return cls(rt, info)

    def prepare(self, image: Image.Image, fov_circle: FovCircle | None = None) -> PreparedFrame:
        from model.preprocess import prepare_frame

        return self._with_model_channels(prepare_frame(image, self.spec.input_size, fov_circle))

    def prepare_square(self, rgb: np.ndarray, blind_mask: np.ndarray | None = None) -> PreparedFrame:
        """A sample already in the release's geometry (see ``model.preprocess.prepare_square_sample``)."""
        from model.preprocess import prepare_square_sample

        return self._with_model_channels(prepare_square_sample(rgb, self.spec.input_size, blind_mask))

    def _with_model_channels(self, frame: PreparedFrame) -> PreparedFrame:
        """Fill variants are fed the classical fill + mask (model.fill); the others the zeroed frame."""
        fill = self.info.config.fill
        if fill != "none":
            from model.fill import fill_model_input

            frame.model_input = fill_model_input(frame.model_input, frame.blind_mask)
        return frame

    def run_batch(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        size, channels = self.spec.input_size, self.spec.input_channels
        if batch.ndim != 4 or batch.shape[1:] != (channels, size, size):
            raise FishDreamerError(f"a batch must be [B, {channels}, {size}, {size}], got {list(batch.shape)}")
        return self.runtime.run(batch)

    def finish(self, prepared: PreparedFrame, image: np.ndarray, logits: np.ndarray) -> Completion:
        from model.postprocess import finish_frame

        return finish_frame(prepared, image, logits)

    def complete(self, frames: list[PreparedFrame]) -> list[Completion]:
        if not frames:
            return []
        images, logits = self.run_batch(np.stack([f.model_input for f in frames]))
        return [self.finish(f, images[i], logits[i]) for i, f in enumerate(frames)]

    def warmup(self, batch_sizes: tuple[int, ...] = (1,)) -> None:
        size = self.spec.input_size
        for b in batch_sizes:
            self.run_batch(np.zeros((b, self.spec.input_channels, size, size), dtype=np.float32))
