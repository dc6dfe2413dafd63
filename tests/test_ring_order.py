"""The polar ring order (outermost first) and the embedded default re-laid out for it, outputs unchanged."""

from __future__ import annotations

import hashlib
import json

import pytest
import torch
from safetensors.torch import save

import model.pca as pca_module
from model.config import create_model, get_config
from model.pca import reorder_pca_masks
from model.weights import CONFIG_FILE, EMBEDDED_DEFAULT, FORMAT_NAME, TENSORS_FILE, load_weights, state_sha256


def _inner_disc_first(monkeypatch: pytest.MonkeyPatch) -> None:
    """Run PCA with the mask list reversed: the order the embedded default was trained with."""
    outermost_first = pca_module.polar_rings
    monkeypatch.setattr(pca_module, "polar_rings", lambda *a, **k: outermost_first(*a, **k).flip(0))


def _reversed(config: object, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    pca = config.pca
    return reorder_pca_masks(
        state, pca.num_masks, config.head_channels, pca.patch_size, list(range(pca.num_masks))[::-1]
    )


def _canonical_metadata_order(data: bytes) -> bytes:
    """safetensors writes ``__metadata__`` from a hash map, so its key order changes from run to run; put the
    keys in sorted order (as the trained file has them) and re-pad the header as safetensors does."""
    size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + size])
    header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + data[8 + size :]


def test_embedded_default_was_re_laid_out_exactly_from_its_trained_file() -> None:
    # Undoing the permutation must give back the trained tensors exactly (their layout-free digest is
    # recorded) and the trained file byte for byte (its sha256 is recorded).
    meta = json.loads((EMBEDDED_DEFAULT / CONFIG_FILE).read_text())
    record = meta["provenance"]["polar_ring_order"]
    assert record["order"].startswith("outermost first")
    model, info = load_weights(EMBEDDED_DEFAULT)
    trained = _reversed(info.config, model.state_dict())  # state_dict order: the file layout follows it
    assert state_sha256(trained) == record["migrated_from_state_sha256"]
    assert state_sha256(model.state_dict()) != record["migrated_from_state_sha256"]
    data = _canonical_metadata_order(save(trained, metadata={"format": FORMAT_NAME, "variant": info.config.name}))
    assert hashlib.sha256(data).hexdigest() == record["migrated_from_sha256"]
    assert hashlib.sha256((EMBEDDED_DEFAULT / TENSORS_FILE).read_bytes()).hexdigest() == meta["sha256"]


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
