"""PyTorch runtime: CPU or CUDA, fp32 or autocast bf16/fp16 where the device supports it."""

from __future__ import annotations

import contextlib
import logging

import numpy as np
import torch
from torch import nn

from model.errors import FishDreamerError
from model.runtime import RuntimeInfo

log = logging.getLogger(__name__)

_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        log.info("device=auto: no CUDA device available, falling back to the CPU")
        return torch.device("cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise FishDreamerError("device=cuda was requested but no CUDA device is available; use device=auto or cpu")
    if device not in ("cpu", "cuda"):
        raise FishDreamerError(f"unknown device {device!r}; use auto, cpu or cuda")
    return torch.device(device)


def check_precision(precision: str, device: torch.device) -> None:
    if precision == "fp32":
        return
    if precision not in _DTYPES:
        raise FishDreamerError(f"unknown precision {precision!r}; use fp32, bf16 or fp16")
    if device.type == "cpu" and precision == "fp16":
        raise FishDreamerError("fp16 is not supported on the CPU; use fp32 or bf16")
    if device.type == "cuda" and precision == "bf16" and not torch.cuda.is_bf16_supported():
        raise FishDreamerError("this CUDA device does not support bf16; use fp16 or fp32")


class TorchRuntime:
    def __init__(self, model: nn.Module, device: str = "auto", precision: str = "fp32") -> None:
        self.device = resolve_device(device)
        check_precision(precision, self.device)
        self.precision = precision
        self.model = model.to(self.device).eval()
        cuda = self.device.type == "cuda"
        detail = torch.cuda.get_device_name(self.device) if cuda else f"{torch.get_num_threads()} threads"
        self.info = RuntimeInfo("torch", self.device.type, precision, detail)

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.precision == "fp32":
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=_DTYPES[self.precision])

    def run(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = torch.from_numpy(np.ascontiguousarray(batch, dtype=np.float32)).to(self.device, non_blocking=True)
        with torch.inference_mode(), self._autocast():
            images, logits = self.model(x)
        return images.float().cpu().numpy(), logits.float().cpu().numpy()
