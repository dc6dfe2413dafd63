"""The FishDreamer generator: Swin backbone + bidirectional head (UPerNet, outpainting, two PCAs).

Module names follow the authors' release (``backbone``, ``bi_decoder.*``) so their checkpoint maps
one-to-one; see model/official.py for the mapping and the one gap (the PPM).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.config import FishDreamerConfig
from model.pca import PolarCrossAttention, native_pca_grid
from model.subpixel import subpixel_conv
from model.swin import SwinBackbone
from model.uper_head import ConvModule, PyramidPooling, init_conv_weights, resize


def resize_each_channel(x: Tensor, size: tuple[int, int]) -> Tensor:
    """``resize(x, size)`` with every channel a one-channel image: a CPU runtime computes a 20-channel map in
    channel blocks and then reorders the whole full-size output to planar (OpenVINO: 10 % of the model's
    time); one channel has the same memory in either layout, so only the small input is reordered."""
    flat = resize(x.reshape(-1, 1, *x.shape[2:]), size)
    return flat.reshape(-1, int(x.shape[1]), *size)  # the class count as a constant: only the batch is dynamic


def _deconv(cin: int, cout: int) -> nn.Sequential:
    # ConvT 3x3, stride 2, padding 1, output padding 1: exactly doubles the map (paper eq. 2).
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class BiDecoder(nn.Module):
    """Semantic branch (UPerNet) and outpainting branch, coupled by Polar-aware Cross Attention."""

    def __init__(self, config: FishDreamerConfig) -> None:
        super().__init__()
        stages = config.swin.stage_channels
        c = config.head_channels
        c1, c2, c3, c4 = config.outpaint_channels
        pca = config.pca
        grid = native_pca_grid(config.img_size, pca.patch_size)
        self.fusion = pca.fusion
        # "folded": the PCA as convolutions; "lean": that with its bias as an input channel, the output conv as
        # model.subpixel writes it and the logits upsampled per channel (model.export): the same function,
        # expressed for CPU runtimes
        self.expression = "tokens"

        # Outpainting entry: all stages at stride 8 -> 1x1 conv -> ConvT to stride 4 = feature P.
        self.conv1 = nn.Sequential(nn.Conv2d(sum(stages), c1, 1, bias=False), nn.BatchNorm2d(c1), nn.ReLU(inplace=True))
        self.conv2 = _deconv(c1, c2)

        # UPerNet: PPM on the deepest stage, laterals on the others, top-down FPN.
        self.psp_modules = PyramidPooling(stages[-1], c, config.pool_scales, config.ppm_mode)
        self.bottleneck = ConvModule(stages[-1] + len(config.pool_scales) * c, c, 3)
        self.lateral_convs = nn.ModuleList(ConvModule(ch, c, 1) for ch in stages[:-1])
        self.fpn_convs = nn.ModuleList(ConvModule(c, c, 3) for _ in stages[:-1])
        self.fpn_bottleneck = ConvModule(len(stages) * c, c, 3)
        self.dropout = nn.Dropout2d(config.dropout)
        self.conv_seg = nn.Conv2d(c, config.num_classes, 1)

        # PCA painting -> semantics (atten1) and semantics -> painting (atten2).
        if self.fusion in ("bi", "p2s"):
            self.conv8_1 = nn.Conv2d(c2, c, 1)
            self.atten1 = PolarCrossAttention(c, pca, grid)
            self.conv6 = nn.Conv2d(pca.num_masks * c, c, 1)
        if self.fusion in ("bi", "s2p"):
            self.conv8_2 = nn.Conv2d(c2, c, 1)
            self.atten2 = PolarCrossAttention(c, pca, grid)
            self.conv7 = nn.Conv2d(pca.num_masks * c, c2, 1)

        self.conv3 = _deconv(c2, c3)
        self.conv4 = _deconv(c3, c4)
        self.conv5 = nn.Sequential(nn.ReflectionPad2d(3), nn.Conv2d(c4, 3, 7))

        self.apply(init_conv_weights)
        # Both output layers start small (mmseg's conv_seg init): a Kaiming-initialised 7x7 output conv
        # emits +-10 noise that a short training run spends most of its steps unlearning.
        for head in (self.conv_seg, self.conv5[1]):
            nn.init.normal_(head.weight, std=0.01)
            nn.init.zeros_(head.bias)

    def _cross(self, attention: PolarCrossAttention, x: Tensor, y: Tensor, out_conv: nn.Conv2d) -> Tensor:
        if self.expression != "tokens":
            return attention.forward_into(x, y, out_conv, bias_channel=self.expression == "lean")
        return out_conv(attention(x, y))

    def forward(self, feats: list[Tensor]) -> tuple[Tensor, Tensor]:
        size8 = feats[1].shape[2:]
        painting = self.conv2(self.conv1(torch.cat([resize(f, size8) for f in feats], dim=1)))

        laterals = [conv(f) for conv, f in zip(self.lateral_convs, feats[:-1], strict=True)]
        laterals.append(self.bottleneck(self.psp_modules(feats[-1])))
        for i in range(len(laterals) - 1, 0, -1):
            laterals[i - 1] = laterals[i - 1] + resize(laterals[i], laterals[i - 1].shape[2:])
        fpn_outs = [conv(lat) for conv, lat in zip(self.fpn_convs, laterals[:-1], strict=True)]
        fpn_outs.append(laterals[-1])

        semantic = fpn_outs[0]
        if self.fusion in ("bi", "p2s"):
            semantic = semantic + self._cross(self.atten1, semantic, self.conv8_1(painting), self.conv6)
        fpn_outs[0] = semantic
        fused = self.fpn_bottleneck(torch.cat([resize(f, semantic.shape[2:]) for f in fpn_outs], dim=1))
        seg_logits = self.conv_seg(self.dropout(fused))

        if self.fusion in ("bi", "s2p"):
            painting = painting + self._cross(self.atten2, self.conv8_2(painting), fused, self.conv7)
        painting = self.conv4(self.conv3(painting))
        if self.expression == "lean":
            image = subpixel_conv(self.conv5[0](painting), self.conv5[1])
        else:
            image = self.conv5(painting)
        return image, seg_logits


class FishDreamer(nn.Module):
    """``forward(x)``: x is RGB in [0, 1], ``[B, 3, H, W]``, blind area zeroed, H and W multiples of 32.

    With ``config.fill != "none"`` x is ``[B, 4, H, W]``: the classically filled composite and the
    blind mask (``model.fill``), and the predicted image is that composite plus the image head's output.
    Returns ``(predicted_image [B, 3, H, W]`` unclipped, ``seg_logits [B, num_classes, H, W])``.
    """

    def __init__(self, config: FishDreamerConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = SwinBackbone(config.swin, config.input_channels)
        self.bi_decoder = BiDecoder(config)

    def forward_features(self, x: Tensor) -> list[Tensor]:
        return self.backbone(x)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        h, w = x.shape[2:]
        if h % 32 or w % 32:
            raise ValueError(f"FishDreamer needs H and W that are multiples of 32, got {h}x{w}")
        if x.shape[1] != self.config.input_channels:
            raise ValueError(f"{self.config.name} takes {self.config.input_channels} input channels, got {x.shape[1]}")
        image, seg_logits = self.bi_decoder(self.forward_features(x))
        image = resize(image, (h, w))
        if self.config.fill != "none":
            image = image + x[:, :3]  # a residual on the classical fill: its worst case is that fill
        if self.bi_decoder.expression == "lean":
            return image, resize_each_channel(seg_logits, (h, w))
        return image, resize(seg_logits, (h, w))
