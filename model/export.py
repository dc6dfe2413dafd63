"""ONNX export of a FishDreamer generator with a dynamic batch axis."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import torch
from torch import nn

log = logging.getLogger(__name__)

INPUT_NAME = "image"
OUTPUT_NAMES = ("predicted_image", "seg_logits")
OPSET = 17


def export_onnx(model: nn.Module, img_size: int, out_path: str | Path, opset: int = OPSET) -> Path:
    """Write ``out_path``; the input is ``image`` float32 [batch, C, S, S] (C = the config's input channels:
    3, or 4 for a fill variant), S fixed at ``img_size``."""
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    model = model.cpu().eval()
    channels = getattr(getattr(model, "config", None), "input_channels", 3)
    dummy = torch.zeros(2, channels, img_size, img_size)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings about python-side shape arithmetic (constant here)
        torch.onnx.export(
            model, (dummy,), str(out_path), dynamo=False, opset_version=opset,
            input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES),
            dynamic_axes={INPUT_NAME: {0: "batch"}, **{name: {0: "batch"} for name in OUTPUT_NAMES}},
        )
    log.info("exported ONNX model to %s", out_path)
    return out_path
