"""Named FishDreamer variants in a registry (timm-style): the registry imports the model it builds.

``get_config("fishdreamer-compact")`` is a variant's frozen config; ``create_model(...)`` builds it.
model/config.py holds the config types alone, so the model's modules import them without a circle.
"""

from __future__ import annotations

import dataclasses

from torch import nn

from model.config import FishDreamerConfig, PcaConfig, SwinConfig
from model.fishdreamer import FishDreamer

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
