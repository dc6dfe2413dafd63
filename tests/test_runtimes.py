"""Runtimes behind one predictor: torch (CPU fallback, precisions) and ONNX Runtime parity."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from model.errors import FishDreamerError
from model.predictor import Predictor
from model.weights import EMBEDDED_DEFAULT


def parity_weights(compact_weights: Path) -> Path:
    # Trained weights give the meaningful parity figure; fall back to the seeded test weights.
    return EMBEDDED_DEFAULT if (EMBEDDED_DEFAULT / "model.safetensors").exists() else compact_weights


@pytest.fixture(scope="module")
def batch(compact_weights: Path) -> np.ndarray:
    size = Predictor.load(parity_weights(compact_weights), device="cpu").spec.input_size
    rng = np.random.default_rng(0)
    return rng.random((3, 3, size, size), dtype=np.float32)


def test_onnx_runtime_matches_torch(
    compact_weights: Path, tmp_path: Path, batch: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    weights = parity_weights(compact_weights)
    torch_pred = Predictor.load(weights, runtime="torch", device="cpu")
    onnx_pred = Predictor.load(weights, runtime="onnxruntime", device="cpu")
    assert onnx_pred.spec.runtime == "onnxruntime"
    for b in (1, 3):  # the exported graph has a dynamic batch axis
        ref_image, ref_logits = torch_pred.run_batch(batch[:b])
        image, logits = onnx_pred.run_batch(batch[:b])
        assert image.shape == ref_image.shape and logits.shape == ref_logits.shape
        assert np.abs(image - ref_image).max() <= 1e-3
        assert (logits.argmax(1) == ref_logits.argmax(1)).mean() >= 0.995


def test_auto_device_falls_back_to_cpu(compact_weights: Path, caplog: pytest.LogCaptureFixture) -> None:
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present: auto picks it")
    with caplog.at_level(logging.INFO):
        predictor = Predictor.load(compact_weights, device="auto")
    assert predictor.spec.device == "cpu"
    assert "falling back to the CPU" in caplog.text


def test_unavailable_device_and_precision_are_clear_errors(compact_weights: Path) -> None:
    if not torch.cuda.is_available():
        with pytest.raises(FishDreamerError, match="no CUDA device"):
            Predictor.load(compact_weights, device="cuda")
    with pytest.raises(FishDreamerError, match="fp16 is not supported on the CPU"):
        Predictor.load(compact_weights, device="cpu", precision="fp16")
    with pytest.raises(FishDreamerError, match="unknown runtime"):
        Predictor.load(compact_weights, runtime="tensorrt")


def test_bf16_on_cpu_agrees_with_fp32(compact_weights: Path, batch: np.ndarray) -> None:
    weights = parity_weights(compact_weights)
    fp32 = Predictor.load(weights, device="cpu", precision="fp32")
    bf16 = Predictor.load(weights, device="cpu", precision="bf16")
    assert bf16.spec.precision == "bf16"
    ref_image, ref_logits = fp32.run_batch(batch[:1])
    image, logits = bf16.run_batch(batch[:1])
    assert image.dtype == np.float32
    assert np.abs(image - ref_image).max() < 0.25  # bf16 keeps ~3 significant digits
    assert (logits.argmax(1) == ref_logits.argmax(1)).mean() > 0.8


def test_batch_shape_is_checked(compact_weights: Path) -> None:
    predictor = Predictor.load(compact_weights, device="cpu")
    with pytest.raises(FishDreamerError, match=r"\[B, 3, 128, 128\]"):
        predictor.run_batch(np.zeros((1, 3, 64, 64), dtype=np.float32))


def test_large_weights_export_to_external_data_that_onnx_runtime_loads(
    compact_weights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # fishdreamer-s (1.1 GB) crosses the threshold; the compact test weights stand in with it lowered.
    import model.export
    from model.runtime.onnx_runtime import OnnxRuntime
    from service.cli import main

    monkeypatch.setattr(model.export, "EXTERNAL_DATA_BYTES", 0)
    out = tmp_path / "model.onnx"
    assert main(["export-onnx", str(compact_weights), "--out", str(out)]) == 0
    assert "weights in model.onnx.data beside it" in capsys.readouterr().out
    data = tmp_path / "model.onnx.data"
    assert data.stat().st_size > 4 * out.stat().st_size  # the weights live in the data file, not the graph
    x = np.random.default_rng(1).random((2, 3, 128, 128), dtype=np.float32)
    ref_image, ref_logits = Predictor.load(compact_weights, device="cpu").run_batch(x)
    image, logits = OnnxRuntime(out, device="cpu").run(x)
    assert np.abs(image - ref_image).max() <= 1e-3
    assert (logits.argmax(1) == ref_logits.argmax(1)).mean() >= 0.995
