"""Runtimes behind one predictor: torch (CPU fallback, precisions), ONNX Runtime and OpenVINO parity, auto."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from model.errors import FishDreamerError
from model.predictor import Predictor
from model.runtime import auto as auto_runtime
from model.runtime import openvino_runtime
from model.weights import EMBEDDED_DEFAULT


def parity_weights(compact_weights: Path) -> Path:
    # Trained weights give the meaningful parity figure; fall back to the seeded test weights.
    return EMBEDDED_DEFAULT if (EMBEDDED_DEFAULT / "model.safetensors").exists() else compact_weights


@pytest.fixture(scope="module")
def batch(compact_weights: Path) -> np.ndarray:
    size = Predictor.load(parity_weights(compact_weights), device="cpu").spec.input_size
    rng = np.random.default_rng(0)
    return rng.random((3, 3, size, size), dtype=np.float32)


@pytest.mark.parametrize("runtime", ["onnxruntime", "openvino"])
def test_exported_runtimes_match_torch(
    runtime: str, compact_weights: Path, tmp_path: Path, batch: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    if runtime == "openvino" and not openvino_runtime.openvino_available():
        pytest.skip("openvino is not installed (the openvino extra)")
    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    weights = parity_weights(compact_weights)
    torch_pred = Predictor.load(weights, runtime="torch", device="cpu")
    other = Predictor.load(weights, runtime=runtime, device="cpu")
    assert (other.spec.runtime, other.spec.precision) == (runtime, "fp32")
    for b in (1, 3):  # the exported graph has a dynamic batch axis
        ref_image, ref_logits = torch_pred.run_batch(batch[:b])
        image, logits = other.run_batch(batch[:b])
        assert image.shape == ref_image.shape and logits.shape == ref_logits.shape
        assert np.abs(image - ref_image).max() <= 1e-3
        assert (logits.argmax(1) == ref_logits.argmax(1)).mean() >= 0.995


def test_openvino_static_shapes_per_batch_size_and_dynamic_beyond(
    compact_weights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not openvino_runtime.openvino_available():
        pytest.skip("openvino is not installed (the openvino extra)")
    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    monkeypatch.setattr(openvino_runtime, "STATIC_BATCH_LIMIT", 2)
    torch_pred = Predictor.load(compact_weights, runtime="torch", device="cpu")
    ov_pred = Predictor.load(compact_weights, runtime="openvino", device="cpu")
    size = ov_pred.spec.input_size
    frames = np.random.default_rng(3).random((3, 3, size, size), dtype=np.float32)
    for b in (2, 1, 3, 2):  # static 2, static 1, dynamic 3, static 2 again
        image, logits = ov_pred.run_batch(frames[:b])
        ref_image, ref_logits = torch_pred.run_batch(frames[:b])
        assert image.shape == ref_image.shape and np.abs(image - ref_image).max() <= 1e-3
        assert (logits.argmax(1) == ref_logits.argmax(1)).mean() >= 0.995
    compiled = ov_pred.runtime._compiled
    assert sorted(compiled) == [0, 1, 2]  # 0: the dynamic-batch compile
    assert compiled[1].inputs[0].get_partial_shape().is_static and compiled[0].inputs[0].get_partial_shape().is_dynamic


def test_openvino_refuses_bf16_without_hardware_bf16(
    compact_weights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not openvino_runtime.openvino_available():
        pytest.skip("openvino is not installed (the openvino extra)")
    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    monkeypatch.setattr(openvino_runtime, "has_hardware_bf16", lambda: False)
    with pytest.raises(FishDreamerError, match="hardware bf16"):
        Predictor.load(compact_weights, runtime="openvino", device="cpu", precision="bf16")


@pytest.mark.parametrize("hardware_bf16", [False, True])
def test_auto_candidates_try_bf16_only_with_hardware_bf16(hardware_bf16: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(auto_runtime, "has_hardware_bf16", lambda: hardware_bf16)
    options, skipped = auto_runtime.candidates("cpu", "auto", cuda=False)
    precisions = {option.precision for option in options}
    assert precisions == ({"fp32", "bf16"} if hardware_bf16 else {"fp32"})
    assert {"torch", "onnxruntime"} <= {option.runtime for option in options}
    assert hardware_bf16 or any("bf16" in reason for reason in skipped)
    fixed, _ = auto_runtime.candidates("cpu", "fp32", cuda=False)
    assert {option.precision for option in fixed} == {"fp32"}


def test_auto_runtime_picks_a_measured_runtime_and_says_why(
    compact_weights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    with caplog.at_level(logging.INFO):
        predictor = Predictor.load(compact_weights, runtime="auto", device="cpu")
    spec = predictor.spec
    assert spec.runtime in ("torch", "onnxruntime", "openvino") and spec.precision == "fp32"
    assert spec.runtime_selection.startswith(f"{spec.runtime} fp32 was fastest")
    for tried in ("torch fp32", "onnxruntime fp32"):
        assert tried in spec.runtime_selection  # every candidate's measured ms is reported
    assert "runtime auto:" in caplog.text
    reference = Predictor.load(compact_weights, runtime="torch", device="cpu")
    x = np.random.default_rng(1).random((1, 3, 128, 128), dtype=np.float32)
    assert np.abs(predictor.run_batch(x)[0] - reference.run_batch(x)[0]).max() <= 1e-3


def test_auto_probe_is_remembered_per_machine_and_weights(
    compact_weights: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    # what is remembered, not whether this (maybe shared) machine was quiet: tests/test_runtime_probe.py
    monkeypatch.setattr(auto_runtime, "BUSY_SHARE", 1.0)
    monkeypatch.setattr(auto_runtime, "SPREAD_LIMIT", float("inf"))
    first = Predictor.load(compact_weights, runtime="auto", device="cpu").spec
    (record_file,) = tmp_path.glob("probe-*.json")
    record = json.loads(record_file.read_text())
    assert record["winner"] == f"{first.runtime} fp32" and record["reason"] == first.runtime_selection

    probed: list[str] = []
    real_probe = auto_runtime.probe
    monkeypatch.setattr(auto_runtime, "probe", lambda *a, **k: probed.append("probe") or real_probe(*a, **k))
    again = Predictor.load(compact_weights, runtime="auto", device="cpu").spec
    assert probed == [] and again.runtime == first.runtime
    assert f"remembered from {record['measured_at']} in {record_file}" in again.runtime_selection

    # another CPU (or thread count, weights, runtime versions) is another key: it is measured afresh
    monkeypatch.setattr(auto_runtime, "cpu_model", lambda: "another CPU")
    Predictor.load(compact_weights, runtime="auto", device="cpu")
    assert probed == ["probe"] and len(list(tmp_path.glob("probe-*.json"))) == 2

    # a record naming a runtime that is not a candidate any more is measured again, not trusted
    record_file.write_text(json.dumps({**record, "winner": "tensorrt fp32"}))
    monkeypatch.undo()
    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    monkeypatch.setattr(auto_runtime, "BUSY_SHARE", 1.0)
    monkeypatch.setattr(auto_runtime, "SPREAD_LIMIT", float("inf"))
    remeasured = Predictor.load(compact_weights, runtime="auto", device="cpu").spec
    assert "remembered" not in remeasured.runtime_selection
    assert json.loads(record_file.read_text())["winner"] == f"{remeasured.runtime} fp32"


def test_auto_probe_feeds_a_fill_variant_its_four_channels(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from model.registry import create_model, get_config
    from model.weights import save_weights

    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path / "cache"))
    config = get_config("fishdreamer-compact-fill", img_size=64)
    torch.manual_seed(0)
    weights = save_weights(create_model(config), config, tmp_path / "fill", {"source": "test"})
    spec = Predictor.load(weights, runtime="auto", device="cpu").spec
    assert spec.input_channels == 4 and "was fastest" in spec.runtime_selection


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
