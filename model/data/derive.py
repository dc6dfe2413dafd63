"""Derive a beyond-FoV fisheye set (Cityscapes-BF, KITTI360-BF, SynthStreet-BF) from a source layout.

Per sample, into ``OUT/<split>/<city>/``: the complete fisheye image, the complete fisheye trainId
map and the blind mask (see ``model.data``). Multi-process and deterministic (the output depends
only on the source files and the parameters), resumable (finished samples are kept and hashed), and
``OUT/manifest.json`` records counts, source, parameters, per-split class pixel counts and each
file's sha256. The manifest is written last, sorted, without timestamps: equal inputs give equal bytes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from model.data import IMAGE_SUFFIX, LABEL_SUFFIX, MANIFEST_NAME, MASK_SUFFIX, DatasetError
from model.data.distortion import FisheyeDistortion
from model.data.layouts import SourcePair, discover
from model.data.parallel import run_parallel
from model.data.pngio import encode_png, read_gray, read_rgb, sha256_file, write_atomic
from model.labels import CLASS_NAMES, NUM_CLASSES, VOID, label_ids_to_train_ids

MANIFEST_FORMAT = "fishdreamer-derived/1"


@dataclass(frozen=True)
class DeriveJob:
    out: Path
    source_root: Path
    distortion: FisheyeDistortion


def output_paths(out: Path, split: str, city: str, stem: str) -> dict[str, Path]:
    folder = Path(out) / split / city
    return {
        "image": folder / f"{stem}{IMAGE_SUFFIX}",
        "label": folder / f"{stem}{LABEL_SUFFIX}",
        "mask": folder / f"{stem}{MASK_SUFFIX}",
    }


def _derive_one(job: DeriveJob, pair: SourcePair) -> dict[str, object]:
    done = existing_record(job, pair)
    if done is not None:
        return done
    image = read_rgb(pair.image)
    raw = read_gray(pair.label)
    if raw.shape != image.shape[:2]:
        raise DatasetError(
            f"label {pair.label} is {raw.shape[1]}×{raw.shape[0]} px but image {pair.image} is "
            f"{image.shape[1]}×{image.shape[0]} px"
        )
    train_ids = label_ids_to_train_ids(raw) if pair.label_format == "labelIds" else _checked_train_ids(raw, pair)
    return derive_arrays(job, pair, image, train_ids)


def derive_arrays(job: DeriveJob, pair: SourcePair, image: np.ndarray, train_ids: np.ndarray) -> dict[str, object]:
    """Distort one perspective image + trainId map and write the sample; returns its manifest record."""
    paths = output_paths(job.out, pair.split, pair.city, pair.stem)
    fisheye, label, mask = job.distortion.apply(image, train_ids)
    assert label is not None
    hashes = {
        "label": write_atomic(paths["label"], encode_png(label)),
        "mask": write_atomic(paths["mask"], encode_png(mask)),
        "image": write_atomic(paths["image"], encode_png(fisheye, rgb=True)),  # last: marks the sample complete
    }
    return _record(pair, job.source_root, hashes, label, resumed=False)


def existing_record(job: DeriveJob, pair: SourcePair) -> dict[str, object] | None:
    """The record of an already derived sample, or None when it is not complete yet."""
    paths = output_paths(job.out, pair.split, pair.city, pair.stem)
    if not all(p.exists() for p in paths.values()):
        return None
    return _record(pair, job.source_root, _hashes(paths), read_gray(paths["label"]), resumed=True)


def _hashes(paths: dict[str, Path]) -> dict[str, str]:
    return {name: sha256_file(path) for name, path in paths.items()}


def _record(
    pair: SourcePair, source_root: Path, hashes: dict[str, str], label: np.ndarray, resumed: bool
) -> dict[str, object]:
    counts = np.bincount(label.ravel(), minlength=256)
    return {
        "split": pair.split,
        "city": pair.city,
        "stem": pair.stem,
        "source_image": _relative(pair.image, source_root),
        "source_label": _relative(pair.label, source_root),
        "sha256": hashes,
        "class_pixels": counts[:NUM_CLASSES].tolist(),
        "void_pixels": int(counts[NUM_CLASSES:].sum()),
        "resumed": resumed,
    }


def _checked_train_ids(raw: np.ndarray, pair: SourcePair) -> np.ndarray:
    bad = (raw >= NUM_CLASSES) & (raw != VOID)
    if bad.any():
        values = sorted(set(np.unique(raw[bad]).tolist()))[:5]
        raise DatasetError(
            f"label {pair.label} holds values {values} that are not trainIds (0-18, 255); "
            "if it holds Cityscapes labelIds, pass --label-format labelIds"
        )
    return raw


def _relative(path: Path, root: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(root).resolve()))
    except ValueError:
        return str(path)


def derive(
    source: Path,
    out: Path,
    layout: str = "cityscapes",
    distortion: FisheyeDistortion | None = None,
    workers: int = 1,
    splits: tuple[str, ...] | None = None,
    every: int = 1,
    limit: int | None = None,
    label_format: str = "trainIds",
    progress: bool = True,
    source_record: dict[str, object] | None = None,
) -> dict[str, object]:
    """Derive every pair of ``source`` into ``out``; returns the manifest (also written to disk).

    ``source_record`` replaces the manifest's default description of the source (path and layout).
    """
    distortion = distortion or FisheyeDistortion()
    out = Path(out)
    check_previous_parameters(out, distortion)
    pairs = discover(Path(source), layout, splits=splits, every=every, label_format=label_format)
    if limit is not None:
        pairs = pairs[:limit]
    job = DeriveJob(out, Path(source), distortion)
    records = list(run_parallel(partial(_derive_one, job), pairs, workers, f"derive {layout}", progress))
    source_record = source_record or {"path": str(source), "layout": layout}
    return write_manifest(records, source_record, distortion, out)


def write_manifest(
    records: list[dict[str, object]], source: dict[str, object], distortion: FisheyeDistortion, out: Path
) -> dict[str, object]:
    """Merge ``records`` with any earlier manifest in ``out`` and write ``out/manifest.json``."""
    manifest = _manifest(records, source, distortion, out)
    write_atomic(out / MANIFEST_NAME, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())
    return manifest


def check_previous_parameters(out: Path, distortion: FisheyeDistortion) -> None:
    manifest_path = out / MANIFEST_NAME
    if not manifest_path.is_file():
        return
    try:
        previous = json.loads(manifest_path.read_text()).get("distortion")
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{manifest_path} is unreadable ({exc}); remove it to re-derive") from exc
    if previous != distortion.as_dict():
        raise DatasetError(
            f"{out} was derived with other parameters ({previous}); derive into a new folder or delete it"
        )


def _manifest(
    records: list[dict[str, object]], source: dict[str, object], distortion: FisheyeDistortion, out: Path
) -> dict[str, object]:
    # merge with samples of earlier runs into the same folder (e.g. another split derived before)
    previous_files: dict[tuple[str, str, str], dict[str, object]] = {}
    manifest_path = out / MANIFEST_NAME
    if manifest_path.is_file():
        for entry in json.loads(manifest_path.read_text()).get("files", []):
            previous_files[(entry["split"], entry["city"], entry["stem"])] = entry
    for record in records:
        record = {k: v for k, v in record.items() if k != "resumed"}
        previous_files[(record["split"], record["city"], record["stem"])] = record  # type: ignore[index]
    files = [previous_files[key] for key in sorted(previous_files)]
    splits: dict[str, dict[str, object]] = {}
    for entry in files:
        summary = splits.setdefault(
            str(entry["split"]), {"count": 0, "class_pixels": [0] * NUM_CLASSES, "void_pixels": 0}
        )
        summary["count"] += 1  # type: ignore[operator]
        summary["class_pixels"] = [a + b for a, b in zip(summary["class_pixels"], entry["class_pixels"], strict=True)]  # type: ignore[arg-type]
        summary["void_pixels"] += entry["void_pixels"]  # type: ignore[operator]
    circle = distortion.fov_circle()
    return {
        "format": MANIFEST_FORMAT,
        "source": source,
        "distortion": distortion.as_dict(),
        "fov_circle": {"cx": circle.cx, "cy": circle.cy, "r": circle.r},
        "class_names": list(CLASS_NAMES),
        "splits": splits,
        "count": len(files),
        "files": files,
    }
