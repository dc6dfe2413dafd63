"""derive: tiny fixtures in exactly the Cityscapes, KITTI-360 and folder layouts; determinism,
resumption, the manifest, the Dataset over the result and the CLI."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from model.data import DatasetError
from model.data.dataset import FisheyeDataset
from model.data.derive import derive
from model.data.distortion import FisheyeDistortion
from model.data.synthesize import synthesize, synthesize_derived
from model.labels import VOID
from service.cli import main as cli

SIZE = 48
SMALL = FisheyeDistortion(size=SIZE)
ROAD_ID, CAR_ID, EGO_ID = 7, 26, 1  # Cityscapes labelIds: road → trainId 0, car → 13, ego vehicle → void


def _scene(seed: int, width: int = 128, height: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """An image and a Cityscapes labelId map: top half 'car', bottom half 'road', an ego-vehicle strip."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    label_ids = np.full((height, width), ROAD_ID, dtype=np.uint8)
    label_ids[: height // 2] = CAR_ID
    label_ids[-2:] = EGO_ID
    return image, label_ids


def _write(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if array.ndim == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    assert cv2.imwrite(str(path), array)


@pytest.fixture()
def cityscapes(tmp_path: Path) -> Path:
    root = tmp_path / "cityscapes"
    for seed, (split, city, frame) in enumerate(
        [
            ("train", "aachen", "000000_000019"),
            ("train", "bremen", "000001_000019"),
            ("val", "frankfurt", "000000_000294"),
        ]
    ):
        image, label_ids = _scene(seed)
        stem = f"{city}_{frame}"
        _write(root / "leftImg8bit" / split / city / f"{stem}_leftImg8bit.png", image)
        _write(root / "gtFine" / split / city / f"{stem}_gtFine_labelIds.png", label_ids)
    _write(root / "leftImg8bit/test/berlin/berlin_000000_000019_leftImg8bit.png", _scene(9)[0])  # no labels: skipped
    return root


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_cityscapes_layout_derives_with_labelids_mapped_to_trainids(cityscapes, tmp_path):
    out = tmp_path / "bf"
    manifest = derive(cityscapes, out, "cityscapes", SMALL, workers=1, progress=False)
    assert {name: s["count"] for name, s in manifest["splits"].items()} == {"train": 2, "val": 1}
    folder = out / "val" / "frankfurt"
    image = cv2.imread(str(folder / "frankfurt_000000_000294_leftImg8bit.png"))
    label = cv2.imread(str(folder / "frankfurt_000000_000294_gtFine_labelTrainIds.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(folder / "frankfurt_000000_000294_mask.png"), cv2.IMREAD_UNCHANGED)
    assert image.shape == (SIZE, SIZE, 3) and label.shape == mask.shape == (SIZE, SIZE)
    assert set(np.unique(label)) <= {0, 13, VOID}
    assert label[SIZE // 4, SIZE // 2] == 13 and label[3 * SIZE // 4, SIZE // 2] == 0
    assert set(np.unique(mask)) == {0, 255} and mask[SIZE // 2, SIZE // 2] == 0 and mask[0, 0] == 255
    for entry in manifest["files"]:
        for kind, suffix in (("image", "leftImg8bit"), ("label", "gtFine_labelTrainIds"), ("mask", "mask")):
            path = out / entry["split"] / entry["city"] / f"{entry['stem']}_{suffix}.png"
            assert entry["sha256"][kind] == _sha(path)
        assert sum(entry["class_pixels"]) + entry["void_pixels"] == SIZE * SIZE
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk["distortion"] == SMALL.as_dict() and on_disk["source"]["layout"] == "cityscapes"


def test_derivation_is_deterministic_across_runs_and_worker_counts(cityscapes, tmp_path):
    one = derive(cityscapes, tmp_path / "a", "cityscapes", SMALL, workers=1, progress=False)
    two = derive(cityscapes, tmp_path / "b", "cityscapes", SMALL, workers=2, progress=False)
    assert one["files"] == two["files"]
    assert (tmp_path / "a/manifest.json").read_bytes() == (tmp_path / "b/manifest.json").read_bytes()


def test_derivation_resumes_and_regenerates_only_missing_outputs(cityscapes, tmp_path):
    out = tmp_path / "bf"
    first = derive(cityscapes, out, "cityscapes", SMALL, progress=False)
    missing = out / "train/aachen/aachen_000000_000019_mask.png"
    kept = out / "train/bremen/bremen_000001_000019_leftImg8bit.png"
    missing.unlink()
    kept_mtime = kept.stat().st_mtime_ns
    second = derive(cityscapes, out, "cityscapes", SMALL, progress=False)
    assert missing.is_file() and kept.stat().st_mtime_ns == kept_mtime
    assert first == second


def test_a_folder_derived_with_other_parameters_is_not_mixed(cityscapes, tmp_path):
    out = tmp_path / "bf"
    derive(cityscapes, out, "cityscapes", SMALL, progress=False)
    with pytest.raises(DatasetError, match="other parameters"):
        derive(cityscapes, out, "cityscapes", FisheyeDistortion(size=SIZE, k1=-0.1), progress=False)


def test_a_missing_label_is_named(cityscapes, tmp_path):
    (cityscapes / "gtFine/train/aachen/aachen_000000_000019_gtFine_labelIds.png").unlink()
    with pytest.raises(DatasetError, match="aachen_000000_000019_gtFine_labelIds"):
        derive(cityscapes, tmp_path / "bf", "cityscapes", SMALL, progress=False)


def _kitti360(root: Path, with_lists: bool) -> Path:
    sequences = {"2013_05_28_drive_0000_sync": 3, "2013_05_28_drive_0002_sync": 2}
    lines = {"train": [], "val": []}
    for seq, frames in sequences.items():
        for k in range(frames):
            image, label_ids = _scene(k + len(seq), width=176, height=47)  # KITTI-360's 1408×376 aspect
            name = f"{k * 10:010d}.png"
            image_rel = f"data_2d_raw/{seq}/image_00/data_rect/{name}"
            label_rel = f"data_2d_semantics/train/{seq}/image_00/semantic/{name}"
            _write(root / image_rel, image)
            _write(root / label_rel, label_ids)
            lines["val" if seq.endswith("0002_sync") else "train"].append(f"{image_rel} {label_rel}")
    if with_lists:
        for split, entries in lines.items():
            (root / f"data_2d_semantics/train/2013_05_28_drive_{split}_frames.txt").write_text(
                "\n".join(entries) + "\n"
            )
    return root


@pytest.mark.parametrize("with_lists", [True, False])
def test_kitti360_layout_derives(tmp_path, with_lists):
    root = _kitti360(tmp_path / "kitti360", with_lists)
    manifest = derive(root, tmp_path / "bf", "kitti360", SMALL, progress=False)
    counts = {name: s["count"] for name, s in manifest["splits"].items()}
    assert counts == ({"train": 3, "val": 2} if with_lists else {"train": 5})
    entry = manifest["files"][0]
    assert entry["city"] == "2013_05_28_drive_0000_sync"
    assert entry["stem"] == "2013_05_28_drive_0000_sync_0000000000"
    label = cv2.imread(
        str(tmp_path / "bf" / entry["split"] / entry["city"] / f"{entry['stem']}_gtFine_labelTrainIds.png"), 0
    )
    assert set(np.unique(label)) <= {0, 13, VOID} and {0, 13} <= set(np.unique(label))


def test_kitti360_every_nth_frame_of_the_lists(tmp_path):
    root = _kitti360(tmp_path / "kitti360", with_lists=True)
    manifest = derive(root, tmp_path / "bf", "kitti360", SMALL, every=2, progress=False)
    assert {name: s["count"] for name, s in manifest["splits"].items()} == {"train": 2, "val": 1}


def test_folder_layout_with_trainids_and_labelids(tmp_path):
    root = tmp_path / "folder"
    image, label_ids = _scene(5)
    _write(root / "images/frame_a.jpg", image)
    _write(root / "labels/frame_a.png", np.where(label_ids == CAR_ID, 13, 0).astype(np.uint8))
    manifest = derive(root, tmp_path / "bf", "folder", SMALL, progress=False)
    assert manifest["files"][0]["stem"] == "frame_a" and manifest["files"][0]["split"] == "train"
    assert (tmp_path / "bf/train/folder/frame_a_mask.png").is_file()
    with pytest.raises(DatasetError, match="label-format labelIds"):
        _write(root / "labels/frame_a.png", label_ids)  # labelIds (7, 26, 1) are not trainIds
        derive(root, tmp_path / "bf2", "folder", SMALL, progress=False)
    manifest = derive(root, tmp_path / "bf3", "folder", SMALL, label_format="labelIds", progress=False)
    assert manifest["splits"]["train"]["class_pixels"][13] > 0


def test_folder_layout_with_split_folders(tmp_path):
    root = tmp_path / "folder"
    for split in ("train", "val"):
        image, label_ids = _scene(len(split))
        _write(root / split / "images/x.png", image)
        _write(root / split / "labels/x.png", np.zeros(label_ids.shape, np.uint8))
    manifest = derive(root, tmp_path / "bf", "folder", SMALL, progress=False)
    assert set(manifest["splits"]) == {"train", "val"}


def test_synthstreet_bf_in_one_pass_equals_synth_then_derive(tmp_path):
    runs = [("train", 2, 0), ("val", 1, 1_000_000)]
    fused = synthesize_derived(tmp_path / "fused", runs, SMALL, width=256, height=128, progress=False)
    for split, count, seed in runs:
        synthesize(tmp_path / "two/source", count, seed, split, width=256, height=128, progress=False)
    two_step = derive(tmp_path / "two/source", tmp_path / "two", "cityscapes", SMALL, progress=False)
    assert fused["files"] == two_step["files"]


def test_dataset_returns_tensors_in_the_documented_format(cityscapes, tmp_path):
    out = tmp_path / "bf"
    derive(cityscapes, out, "cityscapes", SMALL, progress=False)
    dataset = FisheyeDataset(out, "train")
    assert len(dataset) == 2
    item = dataset[0]
    assert item["name"] == "aachen_000000_000019"
    assert item["image"].shape == (3, SIZE, SIZE) and item["image"].dtype == torch.float32
    assert float(item["image"].min()) >= 0.0 and float(item["image"].max()) <= 1.0
    assert item["label"].shape == (SIZE, SIZE) and item["label"].dtype == torch.int64
    assert item["mask"].shape == (1, SIZE, SIZE) and item["mask"].dtype == torch.float32
    assert float(item["mask"][0, 0, 0]) == 1.0 and float(item["mask"][0, SIZE // 2, SIZE // 2]) == 0.0
    assert set(torch.unique(item["label"]).tolist()) <= {0, 13, VOID}
    small = FisheyeDataset(out, "train", size=32)[0]
    assert small["image"].shape == (3, 32, 32) and small["label"].shape == (32, 32)
    assert set(torch.unique(small["mask"]).tolist()) == {0.0, 1.0}
    with pytest.raises(DatasetError, match="no split 'test'"):
        FisheyeDataset(out, "test")


def test_cli_derive_and_its_errors(cityscapes, tmp_path, capsys):
    code = cli(["derive", str(cityscapes), str(tmp_path / "bf"), "--size", "32", "--workers", "1", "--splits", "val"])
    assert code == 0 and "val 1" in capsys.readouterr().out
    assert cli(["derive", str(tmp_path / "nowhere"), str(tmp_path / "bf2")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert cli(["derive", str(cityscapes), str(tmp_path / "bf3"), "--k1", "-0.9"]) == 2
    assert "positive" in capsys.readouterr().err
