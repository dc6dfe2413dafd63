"""The project's weights format: round trip, clear errors, the `info` command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from model.errors import WeightsError
from model.weights import load_weights, read_weights_info
from tests.conftest import make_weights


def test_round_trip_is_exact(compact_weights: Path) -> None:
    model, info = load_weights(compact_weights)
    again, _ = load_weights(compact_weights)
    assert info.variant == "fishdreamer-compact" and info.input_size == 128
    assert info.parameters == sum(p.numel() for p in model.parameters())
    assert len(info.classes) == 20 and info.classes[0] == "road" and info.classes[-1] == "void"
    assert info.palette[0] == [128, 64, 128]
    for (k, a), b in zip(model.state_dict().items(), again.state_dict().values(), strict=True):
        assert torch.equal(a, b), k


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="no weights at"):
        load_weights(tmp_path / "nope")


def test_directory_without_tensors(tmp_path: Path, compact_weights: Path) -> None:
    (tmp_path / "config.json").write_text((compact_weights / "config.json").read_text())
    with pytest.raises(WeightsError, match="has no model.safetensors"):
        load_weights(tmp_path)


def test_truncated_tensor_file(tmp_path: Path) -> None:
    out = make_weights(tmp_path / "w")
    data = (out / "model.safetensors").read_bytes()
    (out / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match="truncated"):
        load_weights(out)
    with pytest.raises(WeightsError, match="sha256"):
        read_weights_info(out, verify_hash=True)


def test_incompatible_config_lists_mismatches(tmp_path: Path) -> None:
    out = make_weights(tmp_path / "w")
    meta = json.loads((out / "config.json").read_text())
    meta["model"]["head_channels"] = 48  # the tensors were saved for 32
    (out / "config.json").write_text(json.dumps(meta))
    with pytest.raises(WeightsError, match="mis-shaped.*bi_decoder"):
        load_weights(out)


def test_foreign_json_and_future_version(tmp_path: Path) -> None:
    out = make_weights(tmp_path / "w")
    meta = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(WeightsError, match="version 99"):
        load_weights(out)
    (out / "config.json").write_text("{not json")
    with pytest.raises(WeightsError, match="not valid JSON"):
        load_weights(out)


def test_info_command_prints_variant_and_provenance(compact_weights: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", "info", str(compact_weights), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["variant"] == "fishdreamer-compact"
    assert summary["input_size"] == 128
    assert summary["parameters"] > 1_000_000
    assert summary["provenance"]["source"] == "tests (untrained)"


def test_info_command_error_is_one_line(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", "info", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert "no weights at" in result.stderr and "Traceback" not in result.stderr


def test_info_text_starts_with_a_one_line_summary() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "service.cli", "info"], capture_output=True, text=True, timeout=120
    )  # the embedded default, whose provenance is the long training record
    assert result.returncode == 0, result.stderr
    first = result.stdout.splitlines()[0]
    assert first.startswith("summary ") and "M parameters" in first and "px input" in first, first
    assert "validation mIoU" in first, first
