"""The polar ring order (outermost first): a permutation of the PCA tensors gives the same model under the
other order (the embedded default is now trained in this order; the re-laid-out file it replaced is gone)."""

from __future__ import annotations

import pytest
import torch

import model.pca as pca_module
from model.pca import reorder_pca_masks
from model.registry import create_model, get_config
from model.weights import EMBEDDED_DEFAULT, load_weights


def _inner_disc_first(monkeypatch: pytest.MonkeyPatch) -> None:
    """Run PCA with the mask list reversed: the order the embedded default was trained with."""
    outermost_first = pca_module.polar_rings
    monkeypatch.setattr(pca_module, "polar_rings", lambda *a, **k: outermost_first(*a, **k).flip(0))


def _reversed(config: object, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    pca = config.pca
    return reorder_pca_masks(
        state, pca.num_masks, config.head_channels, pca.patch_size, list(range(pca.num_masks))[::-1]
    )


def test_embedded_default_outputs_unchanged_by_the_new_ring_order(monkeypatch: pytest.MonkeyPatch) -> None:
    model, info = load_weights(EMBEDDED_DEFAULT)
    size = info.input_size
    generator = torch.Generator().manual_seed(11)
    frames = torch.rand(3, 3, size, size, generator=generator)
    with torch.inference_mode():
        image, logits = model(frames)
    old = create_model(info.config).eval()
    old.load_state_dict(_reversed(info.config, model.state_dict()))
    _inner_disc_first(monkeypatch)
    with torch.inference_mode():
        old_image, old_logits = old(frames)
    assert (image - old_image).abs().max() <= 1e-5
    assert (logits - old_logits).abs().max() <= 1e-5
    # The order matters: the same weights with the masks reversed are a different model.
    old.load_state_dict(model.state_dict())
    with torch.inference_mode():
        mismatched, _ = old(frames)
    assert (image - mismatched).abs().max() > 1e-3


@pytest.mark.parametrize("variant", ["fishdreamer-compact-masks2", "fishdreamer-compact-masks8", "fishdreamer-compact"])
def test_reorder_pca_masks_is_the_same_model_for_permuted_masks(variant: str, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(0)
    config = get_config(variant, img_size=128)
    model = create_model(config).eval()
    frames = torch.rand(2, 3, 128, 128)
    with torch.inference_mode():
        image, logits = model(frames)
    old = create_model(config).eval()
    old.load_state_dict(_reversed(config, model.state_dict()))
    _inner_disc_first(monkeypatch)
    with torch.inference_mode():
        old_image, old_logits = old(frames)
    torch.testing.assert_close(old_image, image, atol=1e-5, rtol=0)
    torch.testing.assert_close(old_logits, logits, atol=1e-5, rtol=0)
