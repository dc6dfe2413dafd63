"""Named FishDreamer variants: one frozen config object each, in a registry (timm-style)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from torch import nn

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


_REGISTRY: dict[str, FishDreamerConfig] = {}


def register(config: FishDreamerConfig) -> FishDreamerConfig:
    if config.name in _REGISTRY:
        raise ValueError(f"variant {config.name!r} is registered twice")
    _REGISTRY[config.name] = config
    return config


def list_variants() -> list[str]:
    return sorted(_REGISTRY)


def get_config(name: str, **overrides: object) -> FishDreamerConfig:
    try:
        config = _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown variant {name!r}; known: {', '.join(list_variants())}") from None
    return config.replace(**overrides) if overrides else config


def create_model(name: str | FishDreamerConfig, **overrides: object) -> nn.Module:
    """Build a FishDreamer generator by variant name (``create_model("fishdreamer-s")``) or config."""
    from model.fishdreamer import FishDreamer

    config = name if isinstance(name, FishDreamerConfig) else get_config(name, **overrides)
    return FishDreamer(config)


# The released configuration (OFFICIAL.md, `fishdreamer_small`); its PPM follows the release's quirk.
FISHDREAMER_S = register(
    FishDreamerConfig(
        name="fishdreamer-s",
        ppm_mode="release",
        description="Released Swin-S configuration (280.1 M params); loads the authors' checkpoint.",
    )
)

# The paper's PPM (pooling scales 1/2/3/6) with otherwise released sizes, for our own training.
register(
    FISHDREAMER_S.replace(
        name="fishdreamer-s-paper",
        ppm_mode="paper",
        description="Swin-S with the paper's pyramid pooling module; for training from scratch.",
    )
)

# Compact CPU-serving design: every component of the method, narrow widths, window 8 (512/4 and 512/32
# tile exactly, so no padding at the serving size).
FISHDREAMER_COMPACT = register(
    FishDreamerConfig(
        name="fishdreamer-compact",
        swin=SwinConfig(embed_dim=32, depths=(2, 2, 2, 2), num_heads=(1, 2, 4, 8), window_size=8, drop_path_rate=0.1),
        head_channels=32,
        outpaint_channels=(128, 64, 32, 16),
        pca=PcaConfig(num_masks=4, fusion="bi", patch_size=8, dim=64, heads=4, dim_head=16),
        description="Compact CPU-serving variant: Swin 32-d 2-2-2-2, UPerNet C=32, 4-ring bidirectional PCA.",
    )
)


# The compact design with a classical fill as input and a residual image head (issue: completions that
# carry the border's colours on real photographs). Same backbone and heads; 4 input channels.
FISHDREAMER_COMPACT_FILL = register(
    FISHDREAMER_COMPACT.replace(
        name="fishdreamer-compact-fill",
        fill="radial",
        description="fishdreamer-compact fed a radial / push-pull fill + blind mask; predicts a residual on it.",
    )
)


def _ablation(base: FishDreamerConfig, suffix: str, **pca_changes: object) -> FishDreamerConfig:
    pca = dataclasses.replace(base.pca, **pca_changes)  # type: ignore[arg-type]
    name = f"{base.name}-{suffix}"
    return register(base.replace(name=name, pca=pca, description=f"Ablation of {base.name}: {suffix}"))


# The paper's ablations (Table 3): number of polar masks, fusion direction, no polar mask.
for _base in (FISHDREAMER_S, FISHDREAMER_COMPACT, FISHDREAMER_COMPACT_FILL):
    _ablation(_base, "masks2", num_masks=2)
    _ablation(_base, "masks8", num_masks=8)
    _ablation(_base, "s2p", fusion="s2p")
    _ablation(_base, "p2s", fusion="p2s")
    _ablation(_base, "nomask", num_masks=1)
