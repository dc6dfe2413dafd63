"""UPerNet building blocks (Xiao et al. 2018): conv-BN-ReLU units and the pyramid pooling module."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.config import PpmMode


def resize(x: Tensor, size: tuple[int, int] | torch.Size) -> Tensor:
    if tuple(x.shape[2:]) == tuple(size):
        return x
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)


class ConvModule(nn.Module):
    """Conv (no bias) + BatchNorm + ReLU, named ``conv``/``bn`` like mmcv's ConvModule."""

    def __init__(self, cin: int, cout: int, kernel: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, padding=kernel // 2, bias=False)
        self.bn = nn.BatchNorm2d(cout)
        self.activate = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.activate(self.bn(self.conv(x)))


class PyramidPooling(nn.ModuleList):
    """PSPNet's pyramid pooling on the deepest stage, concatenated with its input.

    ``paper``: average-pool to each scale (1, 2, 3, 6), 1x1 conv, upsample back (PSPNet).
    ``release``: the authors' code pools nothing (the pooling is commented out) and its convs are not
    registered, so the checkpoint has no weights for them; here they are real modules whose weights
    come from a fixed seed at import time (see model/official.py), so a run is reproducible.
    """

    def __init__(self, cin: int, channels: int, scales: tuple[int, ...], mode: PpmMode) -> None:
        super().__init__(ConvModule(cin, channels, 1) for _ in scales)
        self.mode = mode
        self.scales = scales

    def forward(self, x: Tensor) -> Tensor:
        outs = [x]
        for scale, stage in zip(self.scales, self, strict=True):
            pooled = adaptive_avg_pool(x, scale) if self.mode == "paper" else x
            outs.append(resize(stage(pooled), x.shape[2:]))
        return torch.cat(outs, dim=1)


def _pooling_matrix(size: int, bins: int) -> Tensor:
    # Row i averages [floor(i*n/s), ceil((i+1)*n/s)): exactly adaptive_avg_pool's bins. Python ints, so an
    # ONNX trace records a constant (ONNX integer division truncates, unlike Python's floor division).
    rows = []
    for i in range(bins):
        start, end = (i * size) // bins, -((-(i + 1) * size) // bins)
        rows.append([1.0 / (end - start) if start <= j < end else 0.0 for j in range(size)])
    return torch.tensor(rows)


def adaptive_avg_pool(x: Tensor, bins: int) -> Tensor:
    """``adaptive_avg_pool2d`` as two small matmuls: identical values, and it exports to ONNX."""
    rows = _pooling_matrix(x.shape[2], bins).to(x)
    cols = _pooling_matrix(x.shape[3], bins).to(x)
    return rows @ x @ cols.T


def init_conv_weights(module: nn.Module) -> None:
    """mmcv's defaults: Kaiming-normal (fan-out, ReLU) convs, unit BatchNorm."""
    if isinstance(module, nn.Conv2d | nn.ConvTranspose2d):
        nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.BatchNorm2d):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)
