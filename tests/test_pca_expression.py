"""The exported expressions ("folded": the PCA heads; "lean": and the output conv and the logits' upsampling)
compute the training expression's function."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from model.export import expressed_as
from model.predictor import _onnx_is_current, onnx_stamp
from model.registry import create_model, get_config
from model.subpixel import subpixel_conv
from model.weights import load_weights
from tests.conftest import TEST_MODEL_SIZE


@pytest.mark.parametrize(
    "variant",
    [
        "fishdreamer-compact",
        "fishdreamer-compact-fill",
        "fishdreamer-compact-masks8",
        "fishdreamer-compact-nomask",
    ],
)
@pytest.mark.parametrize("expression", ["folded", "lean"])
def test_folded_pca_matches_the_token_expression(variant: str, expression: str) -> None:
    config = get_config(variant, img_size=TEST_MODEL_SIZE)
    torch.manual_seed(3)
    model = create_model(config).eval()
    for module in model.modules():  # trained-looking LayerNorm affine terms, not the identity init
        if isinstance(module, torch.nn.LayerNorm):
            torch.nn.init.normal_(module.weight, 1.0, 0.3)
            torch.nn.init.normal_(module.bias, 0.0, 0.3)
    x = torch.rand(2, config.input_channels, TEST_MODEL_SIZE, TEST_MODEL_SIZE)
    with torch.inference_mode():
        image, logits = model(x)
        with expressed_as(model, expression):
            assert model.bi_decoder.expression == expression
            folded_image, folded_logits = model(x)
    assert model.bi_decoder.expression == "tokens"  # restored: the torch runtime keeps the training expression
    assert (folded_image - image).abs().max() <= 1e-4
    assert (folded_logits - logits).abs().max() <= 1e-3
    assert (folded_logits.argmax(1) == logits.argmax(1)).float().mean() >= 0.999


def test_an_export_stamped_with_only_the_weights_is_made_again(compact_weights: Path, tmp_path: Path) -> None:
    _, info = load_weights(compact_weights)
    onnx_path = tmp_path / "model.onnx"
    onnx_path.write_bytes(b"an export")
    stamp = onnx_path.with_suffix(".sha256")
    stamp.write_text(info.sha256 + "\n")  # what the previous code wrote beside its token-expression export
    assert not _onnx_is_current(onnx_path, info)
    stamp.write_text(onnx_stamp(info) + "\n")
    assert _onnx_is_current(onnx_path, info) and onnx_stamp(info).endswith(" lean")


@pytest.mark.parametrize("side", [16, 17, 31])
def test_subpixel_conv_is_the_plain_convolution(side: int) -> None:
    torch.manual_seed(side)
    conv = torch.nn.Conv2d(16, 3, 7).requires_grad_(False)
    x = torch.randn(2, 16, side + 6, side + 6)
    expected = conv(x)
    for factor in (2, 3, 4):
        got = subpixel_conv(x, conv, factor)
        assert got.shape == expected.shape
        assert (got - expected).abs().max() <= 1e-5


def test_subpixel_conv_refuses_what_it_cannot_rewrite() -> None:
    with pytest.raises(ValueError, match="stride-1"):
        subpixel_conv(torch.zeros(1, 4, 9, 9), torch.nn.Conv2d(4, 3, 3, padding=1))
