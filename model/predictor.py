"""One predictor interface over every runtime: prepare -> run_batch -> finish.

Callers (CLI, service, evaluation) never touch a runtime directly, so switching between PyTorch,
ONNX Runtime and OpenVINO, CPU and CUDA, is a constructor argument (``runtime="auto"`` measures).
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Hashable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from model.blend import load_policy
from model.errors import FishDreamerError
from model.fov_cache import FovCircleCache
from model.frame import Completion, FovCircle, PreparedFrame
from model.frame_decode import DecodedFrame
from model.runtime import DEVICES, PRECISIONS, RUNTIMES, Runtime
from model.spare import SpareCores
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
    runtime_selection: str  # why this runtime: "as configured", or the start-up probe's measurements
    weights_path: str
    weights_sha256: str
    parameters: int
    provenance: dict = field(default_factory=dict)


def cache_dir() -> Path:
    """Where exports and probe results are kept (``FISHDREAMER_CACHE``, default ~/.cache/fishdreamer)."""
    return Path(os.environ.get("FISHDREAMER_CACHE", Path.home() / ".cache" / "fishdreamer"))


def weights_key(info: WeightsInfo) -> str:
    # weights without a recorded hash are told apart by where they live
    return info.sha256[:16] or hashlib.sha256(str(info.path.resolve()).encode()).hexdigest()[:16]


def onnx_cache_path(info: WeightsInfo) -> Path:
    """Where the ONNX export of these weights lives: a current export beside them, else the user cache.

    Never written into the weights directory, which for the embedded default is the installed package.
    """
    beside = info.path / ONNX_FILE
    if _onnx_is_current(beside, info):
        return beside
    return cache_dir() / f"{info.variant}-{weights_key(info)}.onnx"


def onnx_stamp(info: WeightsInfo) -> str:
    from model.export import EXPRESSION

    return f"{info.sha256} {EXPRESSION}"  # an export of the same weights in an older expression is made again


def _onnx_is_current(onnx_path: Path, info: WeightsInfo) -> bool:
    stamp = onnx_path.with_suffix(".sha256")
    return onnx_path.exists() and stamp.exists() and stamp.read_text().strip() == onnx_stamp(info)


def _onnx_file(model, info: WeightsInfo) -> Path:
    """The ONNX export of these weights, written once per weights file (ONNX Runtime and OpenVINO read it)."""
    from model.export import export_onnx

    onnx_path = onnx_cache_path(info)
    if not _onnx_is_current(onnx_path, info):
        log.info("exporting %s to ONNX at %s (once per weights file)", info.variant, onnx_path)
        export_onnx(model, info.input_size, onnx_path)
        onnx_path.with_suffix(".sha256").write_text(onnx_stamp(info) + "\n")
    return onnx_path


def _make_runtime(model, info: WeightsInfo, runtime: str, device: str, precision: str, threads: int | None) -> Runtime:
    if runtime == "torch":
        from model.runtime.torch_runtime import TorchRuntime

        return TorchRuntime(model, device, precision)
    if runtime == "openvino":
        from model.runtime.openvino_runtime import OpenVinoRuntime

        return OpenVinoRuntime(_onnx_file(model, info), device, precision, threads)
    from model.runtime.onnx_runtime import OnnxRuntime

    return OnnxRuntime(_onnx_file(model, info), device, precision, threads)


def build_runtime(
    weights_path: str | Path | None, runtime: str, device: str, precision: str, threads: int | None = None
) -> tuple[Runtime, WeightsInfo, str]:
    """The runtime, the weights' description and why this runtime (``runtime=auto``: the probe's result)."""
    if runtime not in RUNTIMES:
        raise FishDreamerError(f"unknown runtime {runtime!r}; use one of {', '.join(RUNTIMES)}")
    if device not in DEVICES:
        raise FishDreamerError(f"unknown device {device!r}; use one of {', '.join(DEVICES)}")
    if precision not in PRECISIONS:
        raise FishDreamerError(f"unknown precision {precision!r}; use one of {', '.join(PRECISIONS)}")
    import torch

    if threads:
        torch.set_num_threads(threads)
    model, info = load_weights(weights_path)
    if runtime != "auto":
        chosen = "fp32" if precision == "auto" else precision  # a fixed runtime: auto precision is fp32
        return _make_runtime(model, info, runtime, device, chosen, threads), info, f"{runtime} {chosen} as configured"
    from model.runtime.auto import cached_probe, candidates, probe_key

    options, skipped = candidates(device, precision, cuda=torch.cuda.is_available())
    chosen_runtime, reason = cached_probe(
        lambda option: _make_runtime(model, info, option.runtime, device, option.precision, threads),
        options,
        cache_dir() / f"probe-{probe_key(weights_key(info), options, device, threads)}.json",
        info.input_size,
        info.config.input_channels,
    )
    if skipped:
        reason += "; not tried: " + "; ".join(skipped)
    log.info("runtime auto: %s", reason)
    return chosen_runtime, info, reason


class Predictor:
    """Loads weights into a runtime and runs the shared pre- and post-processing around it."""

    def __init__(self, runtime: Runtime, info: WeightsInfo, selection: str = "") -> None:
        self.runtime = runtime
        self.info = info
        self.fov_cache = FovCircleCache()  # circles per camera / stream, for prepare(camera=...)
        self.blend = load_policy(info.path)  # how the model's image and the classical fill are mixed
        rt = runtime.info
        self.spec = ModelSpec(
            variant=info.variant,
            input_size=info.input_size,
            num_classes=info.config.num_classes,
            input_channels=info.config.input_channels,
            class_names=list(info.classes),
            palette=[list(c) for c in info.palette],
            runtime=rt.name,
            device=rt.device,
            precision=rt.precision,
            runtime_detail=rt.detail,
            runtime_selection=selection or f"{rt.name} {rt.precision} as configured",
            weights_path=str(info.path),
            weights_sha256=info.sha256,
            parameters=info.parameters,
            provenance=dict(info.provenance),
        )

    @classmethod
    def load(
        cls,
        weights_path: str | Path | None = None,
        runtime: str = "torch",
        device: str = "auto",
        precision: str = "fp32",
        threads: int | None = None,
    ) -> Predictor:
        """``weights_path=None`` loads the embedded default weights."""
        rt, info, selection = build_runtime(weights_path, runtime, device, precision, threads)
        return cls(rt, info, selection)

    def prepare(
        self,
        image: Image.Image | np.ndarray | DecodedFrame,
        fov_circle: FovCircle | None = None,
        camera: Hashable | None = None,
    ) -> PreparedFrame:
        """The model's canvas of one frame. With ``camera`` (a stream, a camera id) and no circle, the
        circle is detected once per camera and frame size and reused from ``fov_cache`` after that."""
        from model.fov import validate_fov_circle
        from model.imageio import rgb_array
        from model.preprocess import detect_decoded, prepare_decoded

        if not isinstance(image, DecodedFrame):
            rgb = rgb_array(image) if isinstance(image, Image.Image) else np.ascontiguousarray(image, dtype=np.uint8)
            if rgb.ndim != 3 or rgb.shape[2] != 3:
                raise ValueError(f"prepare needs RGB uint8 [H, W, 3], got shape {rgb.shape}")
            image = DecodedFrame(width=rgb.shape[1], height=rgb.shape[0], rgb=rgb)
        find_circle = None
        if camera is not None and fov_circle is None:

            def find_circle(frame: DecodedFrame) -> tuple[FovCircle, str]:
                found: dict[str, str] = {}
                width, height = frame.width, frame.height

                def detect() -> FovCircle:
                    circle, found["source"] = detect_decoded(frame)
                    return validate_fov_circle(circle, width, height)

                circle, cached = self.fov_cache.circle_for(camera, width, height, detect)
                source = "detected" if cached else found["source"]
                if source == "fallback":
                    self.fov_cache.reset(camera)  # no border found: detect again on the camera's next frame
                return circle, source

        return self._with_model_channels(
            prepare_decoded(image, self.spec.input_size, fov_circle, find_circle=find_circle)
        )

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
            frame.fill = fill
        return frame

    def run_batch(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        size, channels = self.spec.input_size, self.spec.input_channels
        if batch.ndim != 4 or batch.shape[1:] != (channels, size, size):
            raise FishDreamerError(f"a batch must be [B, {channels}, {size}, {size}], got {list(batch.shape)}")
        return self.runtime.run(batch)

    def finish(
        self, prepared: PreparedFrame, image: np.ndarray, logits: np.ndarray, spare: SpareCores | None = None
    ) -> Completion:
        from model.postprocess import finish_frame

        return finish_frame(prepared, image, logits, self.blend, spare)

    def set_blend_mode(self, mode: str) -> None:
        """``blend`` (the calibrated table), ``model`` (the model alone in the canvas) or ``fill`` (no model)."""
        self.blend = self.blend.with_mode(mode)

    def complete(self, frames: list[PreparedFrame]) -> list[Completion]:
        if not frames:
            return []
        images, logits = self.run_batch(np.stack([f.model_input for f in frames]))
        return [self.finish(f, images[i], logits[i]) for i, f in enumerate(frames)]

    def warmup(self, batch_sizes: tuple[int, ...] = (1,)) -> None:
        size = self.spec.input_size
        for b in batch_sizes:
            self.run_batch(np.zeros((b, self.spec.input_channels, size, size), dtype=np.float32))
