"""ONNX export of a FishDreamer generator with a dynamic batch axis."""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import nn

log = logging.getLogger(__name__)

INPUT_NAME = "image"
OUTPUT_NAMES = ("predicted_image", "seg_logits")
OPSET = 17
# Weights above this go to one ``<name>.onnx.data`` file beside the graph: a protobuf cannot exceed 2 GB,
# and ONNX Runtime maps external data instead of copying it out of the parsed message.
EXTERNAL_DATA_BYTES = 256 << 20
# How the graph is expressed (the same function either way); part of an export's stamp, so a cached export of
# an older expression is made again. "tokens": the training code's; "folded": the PCA as convolutions;
# "lean": folded with the PCA's bias as an input channel, the 7x7 output conv as a stride-2 conv with 4x the
# channels (model.subpixel), and the logits upsampled one channel at a time (fishdreamer.resize_each_channel).
EXPRESSIONS = ("tokens", "folded", "lean")
EXPRESSION = "lean"


def external_data_path(onnx_path: str | Path) -> Path:
    onnx_path = Path(onnx_path)
    return onnx_path.with_name(onnx_path.name + ".data")


@contextlib.contextmanager
def expressed_as(model: nn.Module, expression: str) -> Iterator[None]:
    """The model's heads written as ``expression`` for the duration (models without the choice are unchanged)."""
    if expression not in EXPRESSIONS:
        raise ValueError(f"unknown expression {expression!r}; use one of {', '.join(EXPRESSIONS)}")
    decoder = getattr(model, "bi_decoder", None)
    previous = getattr(decoder, "expression", None)
    if previous is None:
        yield
        return
    decoder.expression = expression
    try:
        yield
    finally:
        decoder.expression = previous


def export_onnx(
    model: nn.Module, img_size: int, out_path: str | Path, opset: int = OPSET, expression: str = EXPRESSION
) -> Path:
    """Write ``out_path``; the input is ``image`` float32 [batch, C, S, S] (C = the config's input channels:
    3, or 4 for a fill variant), S fixed at ``img_size``.

    Large models (``fishdreamer-s``: 1.1 GB) keep their weights in ``external_data_path(out_path)``."""
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    data_path = external_data_path(out_path)
    data_path.unlink(missing_ok=True)  # onnx appends to an existing data file
    model = model.cpu().eval()
    weight_bytes = sum(t.numel() * t.element_size() for t in model.state_dict().values())
    channels = getattr(getattr(model, "config", None), "input_channels", 3)
    dummy = torch.zeros(2, channels, img_size, img_size)
    with warnings.catch_warnings(), torch.no_grad(), expressed_as(model, expression):
        warnings.simplefilter("ignore")  # tracer warnings about python-side shape arithmetic (constant here)
        torch.onnx.export(
            model, (dummy,), str(out_path), dynamo=False, opset_version=opset,
            input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES),
            dynamic_axes={INPUT_NAME: {0: "batch"}, **{name: {0: "batch"} for name in OUTPUT_NAMES}},
        )  # fmt: skip
    if weight_bytes > EXTERNAL_DATA_BYTES:
        _move_weights_to_external_data(out_path, data_path)
    log.info("exported ONNX model to %s", out_path)
    return out_path


def _move_weights_to_external_data(onnx_path: Path, data_path: Path) -> None:
    import onnx

    graph = onnx.load(str(onnx_path))
    onnx.save_model(graph, str(onnx_path), save_as_external_data=True, all_tensors_to_one_file=True,
                    location=data_path.name, size_threshold=1024)  # fmt: skip
