"""The FishDreamer configuration: one frozen object per variant (the named variants are in model/registry.py)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

Fusion = Literal["bi", "s2p", "p2s"]
PpmMode = Literal["paper", "release"]


@dataclass(frozen=True)
class SwinConfig:
    embed_dim: int = 96
    depths: tuple[int, ...] = (2, 2, 18, 2)
    num_heads: tuple[int, ...] = (3, 6, 12, 24)
    window_size: int = 7
    mlp_ratio: float = 4.0
    patch_size: int = 4
    drop_path_rate: float = 0.3

    @property
    def stage_channels(self) -> tuple[int, ...]:
        return tuple(self.embed_dim * 2**i for i in range(len(self.depths)))


@dataclass(frozen=True)
class PcaConfig:
    """Polar-aware Cross Attention: ring masks on the stride-4 map, patch tokens, multi-head attention."""

    num_masks: int = 4  # 1 = the "no polar mask" ablation
    fusion: Fusion = "bi"  # s2p: semantics guide painting; p2s: painting guides semantics; bi: both
    patch_size: int = 8
    dim: int = 512
    heads: int = 8
    dim_head: int = 64


@dataclass(frozen=True)
class FishDreamerConfig:
    name: str
    img_size: int = 512
    num_classes: int = 20  # Cityscapes trainIds 0-18 + void (19)
    swin: SwinConfig = field(default_factory=SwinConfig)
    head_channels: int = 384  # UPerNet "channels" C
    pool_scales: tuple[int, ...] = (1, 2, 3, 6)
    ppm_mode: PpmMode = "paper"
    outpaint_channels: tuple[int, int, int, int] = (1024, 512, 256, 128)  # conv1, conv2 (P), conv3, conv4
    pca: PcaConfig = field(default_factory=PcaConfig)
    dropout: float = 0.1
    # "none": the paper's input (the zeroed frame). "radial": the input is [composite RGB, blind mask]
    # with a classical fill in the blind area (model/fill.py) and the image head predicts a residual on it.
    fill: str = "none"
    description: str = ""

    @property
    def input_channels(self) -> int:
        from model.fill import input_channels

        return input_channels(self.fill)

    def replace(self, **changes: object) -> FishDreamerConfig:
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> FishDreamerConfig:
        data = dict(data)
        swin = SwinConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.pop("swin").items()})
        pca = PcaConfig(**data.pop("pca"))
        tuples = {k: tuple(v) for k, v in data.items() if isinstance(v, list)}
        return cls(**{**data, **tuples, "swin": swin, "pca": pca})
