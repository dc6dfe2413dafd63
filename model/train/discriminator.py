"""The patch discriminator D_ξ: pix2pixHD's NLayerDiscriminator as used by LaMa."""

from __future__ import annotations

from typing import Literal

from torch import Tensor, nn

Norm = Literal["batch", "instance", "none"]


def _norm(kind: Norm, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "instance":
        return nn.InstanceNorm2d(channels, affine=True)
    return nn.Identity()


class NLayerDiscriminator(nn.Module):
    """4×4 convolutions: ``num_layers`` strided ones, one more at stride 1, then a 1-channel logit map.

    Each logit judges one overlapping patch (70×70 px for 3 layers). ``forward`` returns the logits
    [B,1,h,w] and the intermediate activations (for feature matching).
    """

    def __init__(self, in_channels: int = 3, channels: int = 64, num_layers: int = 3, norm: Norm = "batch") -> None:
        super().__init__()
        kernel, padding = 4, 2
        stages: list[nn.Module] = [
            nn.Sequential(nn.Conv2d(in_channels, channels, kernel, 2, padding), nn.LeakyReLU(0.2))
        ]
        width = channels
        for _ in range(1, num_layers):
            previous, width = width, min(width * 2, 512)
            stages.append(
                nn.Sequential(nn.Conv2d(previous, width, kernel, 2, padding), _norm(norm, width), nn.LeakyReLU(0.2))
            )
        previous, width = width, min(width * 2, 512)
        stages.append(
            nn.Sequential(nn.Conv2d(previous, width, kernel, 1, padding), _norm(norm, width), nn.LeakyReLU(0.2))
        )
        self.stages = nn.ModuleList(stages)
        self.to_logits = nn.Conv2d(width, 1, kernel, 1, padding)

    def forward(self, image: Tensor) -> tuple[Tensor, list[Tensor]]:
        features: list[Tensor] = []
        x = image
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return self.to_logits(x), features
