"""Start a run from trained weights: every tensor whose name and shape fit is copied.

A fill variant (``model.fill``) has one more input channel than the weights it starts from: the
patch embedding's first channels are copied and the extra ones start at zero, so at step 0 the
backbone sees exactly what it was trained on. Prefixes in ``reset`` keep their fresh
initialisation (e.g. the image head's output layer when it becomes a residual on the fill).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from model.errors import WeightsError


def warm_start(generator: nn.Module, weights_dir: str | Path, reset: tuple[str, ...] = ()) -> set[str]:
    """Load what fits from ``weights_dir`` into ``generator``; returns the names that keep their fresh
    initialisation (reset, or absent from the weights): they depend on the seed, not on ``weights_dir``."""
    from model.weights import load_state, read_weights_info

    info = read_weights_info(weights_dir)
    source = load_state(info.path)
    own = generator.state_dict()
    kept = set()
    for name, target in own.items():
        value = source.get(name)
        if value is None or name.startswith(tuple(reset)):
            kept.add(name)
            continue
        if value.shape == target.shape:
            own[name] = value.to(target.dtype)
        elif (
            value.dim() == 4
            and value.shape[0] == target.shape[0]
            and value.shape[2:] == target.shape[2:]
            and (value.shape[1] < target.shape[1])
        ):  # more input channels: the new ones start at zero
            widened = torch.zeros_like(target)
            widened[:, : value.shape[1]] = value
            own[name] = widened
        else:
            shapes = f"{tuple(value.shape)}, the model's is {tuple(target.shape)}"
            raise WeightsError(f"{weights_dir}: {name} is {shapes}; cannot warm-start from it")
    generator.load_state_dict(own)
    return kept
