"""Import of the authors' Lightning checkpoint: safe loading, manifest checks, the PPM decision."""

from __future__ import annotations

import argparse
import io
import os
import pickle
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from model.errors import CheckpointError
from model.official import (
    GENERATOR_PREFIX,
    OfficialImport,
    extract_generator_state,
    extract_release_ppm,
    import_official,
    load_checkpoint_safely,
    make_checkpoint_from_manifest,
    read_manifest,
    verify_against_manifest,
)
from model.weights import load_weights


@pytest.fixture(scope="module")
def release_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    folder = tmp_path_factory.mktemp("ckpt")
    yield make_checkpoint_from_manifest(folder / "fishdreamer_small.ckpt", seed=3)
    shutil.rmtree(folder, ignore_errors=True)  # 1 GB: gone with the module, not at the session's end


@pytest.fixture(scope="module")
def seeded_import(release_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[OfficialImport]:
    folder = tmp_path_factory.mktemp("imported")
    yield import_official(release_checkpoint, folder / "fishdreamer-s")
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="module")
def imported(seeded_import: OfficialImport) -> Path:
    return seeded_import.out_dir


def test_import_keeps_generator_tensors_exactly(release_checkpoint: Path, imported: Path) -> None:
    source = torch.load(release_checkpoint, weights_only=True)["state_dict"]
    ours = load_file(str(imported / "model.safetensors"))
    for entry in read_manifest():
        assert torch.equal(ours[entry.key], source[GENERATOR_PREFIX + entry.key]), entry.key
    assert not any(k.startswith(("discriminator", "loss_")) for k in ours)


def test_imported_weights_load_and_carry_provenance(seeded_import: OfficialImport) -> None:
    model, info = load_weights(seeded_import.out_dir)
    assert info.variant == "fishdreamer-s" and info.input_size == 512
    assert info.provenance["imported_tensors"] == 472
    assert info.provenance["ppm"]["source"] == "seeded" and info.provenance["ppm"]["seed"] == 0
    assert seeded_import.ppm_note == "PPM: not in the checkpoint; 24 tensors seeded (--ppm-seed 0)"
    assert model.bi_decoder.psp_modules[0].conv.weight.std() > 0  # seeded, not left at zero


def _ppm_tensors(seed: int) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    tensors = {}
    for i in range(4):
        p = f"bi_decoder.psp_modules.{i}."
        tensors[p + "conv.weight"] = torch.randn(384, 768, 1, 1, generator=generator)
        for name in ("bn.weight", "bn.bias", "bn.running_mean", "bn.running_var"):
            tensors[p + name] = torch.randn(384, generator=generator)
        tensors[p + "bn.num_batches_tracked"] = torch.tensor(7)
    return tensors


def test_cli_takes_the_ppm_a_checkpoint_carries_and_says_so(
    release_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from service.cli import main

    checkpoint = torch.load(release_checkpoint, weights_only=True)
    checkpoint["release_ppm"] = _ppm_tensors(5)
    path = tmp_path / "with_ppm.ckpt"
    torch.save(checkpoint, path)
    del checkpoint
    assert main(["import-official", str(path), str(tmp_path / "out"), "--ppm-seed", "3"]) == 0
    printed = capsys.readouterr().out
    assert "PPM: 24 tensors taken from the checkpoint's top-level 'release_ppm' entry" in printed
    model, info = load_weights(tmp_path / "out")
    assert info.provenance["ppm"] == {
        "source": "checkpoint",
        "tensors": 24,
        "from": "the checkpoint's top-level 'release_ppm' entry",
    }
    assert info.provenance["imported_tensors"] == 472
    state = model.state_dict()
    for name, tensor in _ppm_tensors(5).items():
        assert torch.equal(state[name], tensor), name


def test_ppm_in_the_state_dict_with_the_releases_own_names_is_found() -> None:
    ppm = {
        k.replace("psp_modules.", "psp_modules.list.").replace(".conv.", ".0.conv.").replace(".bn.", ".0.bn."): v
        for k, v in _ppm_tensors(1).items()
    }
    generator = {"backbone.norm0.weight": torch.ones(96), **ppm}
    found, where = extract_release_ppm({"state_dict": {}}, generator)
    assert sorted(found) == sorted(_ppm_tensors(1)) and "state_dict" in where
    assert list(generator) == ["backbone.norm0.weight"]  # taken out before the manifest check
    assert extract_release_ppm({"state_dict": {}}, {"backbone.norm0.weight": torch.ones(96)}) is None


def test_incomplete_carried_ppm_is_refused_with_the_missing_names(release_checkpoint: Path, tmp_path: Path) -> None:
    checkpoint = torch.load(release_checkpoint, weights_only=True)
    ppm = _ppm_tensors(2)
    del ppm["bi_decoder.psp_modules.3.bn.bias"]
    ppm["bi_decoder.psp_modules.0.conv.weight"] = torch.zeros(384, 768, 3, 3)
    checkpoint["release_ppm"] = ppm
    path = tmp_path / "bad_ppm.ckpt"
    torch.save(checkpoint, path)
    del checkpoint
    with pytest.raises(CheckpointError, match=r"1 missing: bi_decoder\.psp_modules\.3\.bn\.bias; 1 mis-shaped"):
        import_official(path, tmp_path / "out")


def test_ppm_weights_are_seeded_and_reproducible() -> None:
    from model.official import seed_release_ppm
    from model.registry import create_model, get_config

    model = create_model(get_config("fishdreamer-s", img_size=64))
    key = "bi_decoder.psp_modules.2.conv.weight"
    draws = []
    for seed in (0, 0, 1):
        assert len(seed_release_ppm(model, seed)) == 24
        draws.append(model.state_dict()[key].clone())
    first, second, third = draws
    assert torch.equal(first, second) and not torch.equal(first, third)
    # mmcv's Kaiming-normal fan-out init: std = sqrt(2 / (out_channels * k * k)) = sqrt(2 / 384).
    assert abs(first.std().item() - (2 / 384) ** 0.5) < 0.002


def test_truncated_checkpoint_is_refused(release_checkpoint: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.ckpt"
    cut.write_bytes(release_checkpoint.read_bytes()[: 1 << 20])
    with pytest.raises(CheckpointError, match="truncated|not a PyTorch checkpoint"):
        import_official(cut, tmp_path / "out")


def _state(release_checkpoint: Path) -> dict:
    return extract_generator_state(torch.load(release_checkpoint, weights_only=True))


def test_wrong_shape_is_listed(release_checkpoint: Path) -> None:
    state = _state(release_checkpoint)
    state["bi_decoder.conv_seg.weight"] = torch.zeros(19, 384, 1, 1)
    with pytest.raises(CheckpointError, match=r"1 mis-shaped: bi_decoder\.conv_seg\.weight"):
        verify_against_manifest(state, read_manifest())


def test_missing_and_unexpected_are_listed(release_checkpoint: Path) -> None:
    state = _state(release_checkpoint)
    del state["backbone.norm3.weight"]
    state["bi_decoder.extra.weight"] = torch.zeros(1)
    with pytest.raises(CheckpointError) as err:
        verify_against_manifest(state, read_manifest())
    assert "1 missing: backbone.norm3.weight" in str(err.value)
    assert "1 unexpected: bi_decoder.extra.weight" in str(err.value)


def test_end_to_end_wrong_shape_checkpoint_is_refused(tmp_path: Path) -> None:
    ckpt = {"state_dict": {GENERATOR_PREFIX + "backbone.norm0.weight": torch.zeros(5)}}
    path = tmp_path / "bad.ckpt"
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match="471 missing.*mis-shaped: backbone.norm0.weight"):
        import_official(path, tmp_path / "out")


class _RunsCode:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (os.system, (f"touch {self.marker}",))


def test_pickle_that_runs_code_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "payload": _RunsCode(marker)}, path)
    with pytest.raises(CheckpointError, match="execute code"):
        load_checkpoint_safely(path)
    assert not marker.exists()


def test_plain_pickle_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "legacy.ckpt"
    path.write_bytes(pickle.dumps({"state_dict": {}}))
    with pytest.raises(CheckpointError, match="not a PyTorch checkpoint"):
        load_checkpoint_safely(path)


def test_lightning_hyperparameters_objects_do_not_block_import(tmp_path: Path) -> None:
    # Lightning pickles hparams objects; they are kept inert instead of refusing the whole file.
    buffer = io.BytesIO()
    torch.save(
        {
            "state_dict": {GENERATOR_PREFIX + "x": torch.ones(2)},
            "hyper_parameters": {"args": argparse.Namespace(lr=1e-3)},
        },
        buffer,
    )
    path = tmp_path / "hparams.ckpt"
    path.write_bytes(buffer.getvalue())
    checkpoint = load_checkpoint_safely(path)
    assert torch.equal(checkpoint["state_dict"][GENERATOR_PREFIX + "x"], torch.ones(2))
    assert type(checkpoint["hyper_parameters"]["args"]).__name__ == "Namespace"


def test_checkpoint_without_generator_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "disc.ckpt"
    torch.save({"state_dict": {"discriminator.w": torch.ones(1)}}, path)
    with pytest.raises(CheckpointError, match="no 'generator.' tensors"):
        import_official(path, tmp_path / "out")
