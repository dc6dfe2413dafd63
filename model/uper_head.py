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


class PerImageBatchNorm(nn.BatchNorm2d):
    """A BatchNorm2d (same tensors) that always normalises each image with its own per-channel statistics
    over the map, then applies its affine weights; running statistics are kept but never used or updated.

    This is what the release's PPM BatchNorm computes at its batch size 1 (its PPM sits in a plain list,
    so ``eval()`` never reaches it and it normalises with batch statistics). At batch > 1 the release
    mixes the statistics of every image in the batch, so a frame's output would depend on its batch
    mates; we deliberately don't, so dynamic batching cannot change an answer.
    """

    def forward(self, x: Tensor) -> Tensor:
        return F.instance_norm(x, weight=self.weight, bias=self.bias, use_input_stats=True, eps=self.eps)


class PyramidPooling(nn.ModuleList):
    """PSPNet's pyramid pooling on the deepest stage, concatenated with its input.

    ``paper``: average-pool to each scale (1, 2, 3, 6), 1x1 conv + BatchNorm (running statistics) + ReLU,
    upsample back (PSPNet). Running statistics because the pooled maps are tiny (1x1 at scale 1, where
    an image's own statistics would erase the branch) and because the compact weights were trained so.
    ``release``: the authors' code pools nothing (the pooling is commented out), its convs are not
    registered (the checkpoint has no weights for them; model/official.py supplies them) and its
    BatchNorms normalise with batch statistics: here per image, whatever the batch (PerImageBatchNorm).
    """

    def __init__(self, cin: int, channels: int, scales: tuple[int, ...], mode: PpmMode) -> None:
        super().__init__(ConvModule(cin, channels, 1) for _ in scales)
        self.mode = mode
        self.scales = scales
        if mode == "release":
            for stage in self:
                stage.bn = PerImageBatchNorm(channels)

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
