"""A stride-1 convolution with few output channels, written as a strided one with r² × as many, then pixel-shuffled.

The outpainting head ends in a 7×7 convolution 16 → 3 at full resolution. CPU runtimes compute output
channels in vector-width blocks (OpenVINO on AVX2 pads 3 to 8 or 16), so most of that convolution's work
is padding. Output pixel (r·Y + a, r·X + b) is the window of the stride-r convolution at (Y, X) shifted by
(a, b), so one stride-r convolution with r²·3 output channels — the kernel zero-padded to (k + r − 1)² at
each shift — followed by ``pixel_shuffle(r)`` computes the same function (the same products; only float
rounding may differ), with the channel blocks filled (measured: ``bench/bench_model.py``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

FACTOR = 2  # as fast as 4 for the 7x7 head on an AVX2 core (OpenVINO), with 23 % of the kernel's taps zero, not 51 %


def subpixel_weights(conv: nn.Conv2d, factor: int = FACTOR) -> tuple[Tensor, Tensor | None]:
    """``conv``'s [O, C, k, k] kernel as [O·r², C, k + r − 1, k + r − 1], channel o·r² + a·r + b shifted by (a, b)."""
    # shapes from the module's attributes, not the tensor: python ints, so an ONNX export sees a static kernel
    out_channels, in_channels, size = conv.out_channels, conv.in_channels, conv.kernel_size[0]
    shifted = [
        F.pad(conv.weight, (b, factor - 1 - b, a, factor - 1 - a)) for a in range(factor) for b in range(factor)
    ]  # fmt: skip
    stacked = torch.stack(shifted, dim=1).reshape(
        out_channels * factor * factor, in_channels, size + factor - 1, conv.kernel_size[1] + factor - 1
    )
    bias = conv.bias
    if bias is not None:
        bias = bias[:, None].expand(out_channels, factor * factor).reshape(out_channels * factor * factor)
    return stacked, bias


def subpixel_conv(x: Tensor, conv: nn.Conv2d, factor: int = FACTOR) -> Tensor:
    """``conv(x)`` for a stride-1, unpadded, undilated, ungrouped ``conv`` (pad ``x`` first): the same function."""
    if conv.stride != (1, 1) or conv.padding != (0, 0) or conv.dilation != (1, 1) or conv.groups != 1:
        raise ValueError("subpixel_conv takes a stride-1, unpadded, undilated, ungrouped convolution")
    weight, bias = subpixel_weights(conv, factor)
    out_h, out_w = int(x.shape[-2]) - conv.kernel_size[0] + 1, int(x.shape[-1]) - conv.kernel_size[1] + 1
    need_h = (-(-out_h // factor) - 1) * factor + conv.kernel_size[0] + factor - 1  # rows the last window reaches
    need_w = (-(-out_w // factor) - 1) * factor + conv.kernel_size[1] + factor - 1
    extra_w, extra_h = max(0, need_w - int(x.shape[-1])), max(0, need_h - int(x.shape[-2]))
    if extra_w or extra_h:  # none for an even output side at factor 2 (the served model): no op in the export
        x = F.pad(x, (0, extra_w, 0, extra_h))
    return F.pixel_shuffle(F.conv2d(x, weight, bias, stride=factor), factor)[..., :out_h, :out_w]
