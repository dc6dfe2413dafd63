"""Periodic validation during training: run the generator on a split and score it with model.metrics."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, Subset

from model.fill import model_input_for
from model.metrics import CompletionMeter


def _to_uint8_hwc(images: Tensor) -> np.ndarray:
    return (images.clamp(0, 1) * 255.0).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()


@torch.no_grad()
def evaluate_generator(
    generator: nn.Module,
    dataset: Dataset,
    device: torch.device,
    batch_size: int = 8,
    max_samples: int = 0,
    autocast: Callable[[], AbstractContextManager] = nullcontext,
    fill: str = "none",
) -> dict[str, float]:
    """Scalar metrics of the completed images and label maps (observed pixels kept, as served).

    ``max_samples`` > 0 scores only the first that many samples (same ones every time).
    """
    if max_samples and max_samples < len(dataset):  # type: ignore[arg-type]
        dataset = Subset(dataset, range(max_samples))
    was_training = generator.training
    generator.eval()
    meter = CompletionMeter()
    try:
        for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            image = batch["image"].to(device, torch.float32)
            mask = batch["mask"].to(device, torch.float32)
            visible = image * (1.0 - mask)
            with autocast():
                predicted_image, seg_logits = generator(model_input_for(fill, visible, mask))
            completed = mask * predicted_image.float().clamp(0, 1) + visible
            predicted_label = seg_logits.float().argmax(1).to(torch.uint8).cpu().numpy()  # 19 = void
            references, completions = _to_uint8_hwc(image), _to_uint8_hwc(completed)
            labels = batch["label"].numpy()
            blind = batch["mask"][:, 0].numpy() > 0.5
            for i in range(len(references)):
                meter.update(references[i], completions[i], labels[i], predicted_label[i], blind[i])
    finally:
        generator.train(was_training)
    summary = meter.summary()
    return {k: float(v) for k, v in summary.items() if isinstance(v, (int, float)) and v is not None}
