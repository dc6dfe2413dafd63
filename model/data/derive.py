"""Derive a beyond-FoV fisheye set (Cityscapes-BF, KITTI360-BF, SynthStreet-BF) from a source layout.

Per sample, into ``OUT/<split>/<city>/``: the complete fisheye image, the complete fisheye trainId
map and the blind mask (see ``model.data``). Multi-process and deterministic (the output depends
only on the source files and the parameters), resumable (finished samples are kept and hashed), and
``OUT/manifest.json`` records counts, source, parameters, per-split class pixel counts and each
file's sha256. The manifest is written last, sorted, without timestamps: equal inputs give equal bytes.

Image-only sources (a folder layout without labels, e.g. photographs) derive the image and the mask
only. With a ``LensVariation`` each sample gets its own seeded distortion (k1…k4, circle radius and
centre, clipped circles), recorded with its FoV circle in the sample's manifest entry.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from model.data import IMAGE_SUFFIX, LABEL_SUFFIX, MANIFEST_NAME, MASK_SUFFIX, DatasetError
from model.data.distortion import FisheyeDistortion
from model.data.layouts import SourcePair, discover
from model.data.lens import LensVariation
from model.data.parallel import run_parallel
from model.data.pngio import encode_png, read_gray, read_rgb, sha256_file, write_atomic
from model.labels import CLASS_NAMES, NUM_CLASSES, VOID, label_ids_to_train_ids

MANIFEST_FORMAT = "fishdreamer-derived/1"


@dataclass(frozen=True)
class DeriveJob:
    out: Path
    source_root: Path
    distortion: FisheyeDistortion
    lens: LensVariation | None = None
    source_size: tuple[int, int] | None = None  # (width, height) of every source, when known without reading

    def distortion_for(self, stem: str, source_width: int, source_height: int) -> FisheyeDistortion:
        if self.lens is None:
            return self.distortion
        return self.lens.draw(self.distortion, stem, source_width, source_height)


def output_paths(out: Path, split: str, city: str, stem: str, labelled: bool = True) -> dict[str, Path]:
    folder = Path(out) / split / city
    paths = {
        "image": folder / f"{stem}{IMAGE_SUFFIX}",
        "label": folder / f"{stem}{LABEL_SUFFIX}",
        "mask": folder / f"{stem}{MASK_SUFFIX}",
    }
    if not labelled:
        del paths["label"]
    return paths


def _derive_one(job: DeriveJob, pair: SourcePair) -> dict[str, object]:
    done = existing_record(job, pair)
    if done is not None:
        return done
    image = read_rgb(pair.image)
    if pair.label is None:
        return derive_arrays(job, pair, image, None)
    raw = read_gray(pair.label)
    if raw.shape != image.shape[:2]:
        raise DatasetError(
            f"label {pair.label} is {raw.shape[1]}×{raw.shape[0]} px but image {pair.image} is "
            f"{image.shape[1]}×{image.shape[0]} px"
        )
    train_ids = label_ids_to_train_ids(raw) if pair.label_format == "labelIds" else _checked_train_ids(raw, pair)
    return derive_arrays(job, pair, image, train_ids)


def derive_arrays(
    job: DeriveJob, pair: SourcePair, image: np.ndarray, train_ids: np.ndarray | None
) -> dict[str, object]:
    """Distort one perspective image (+ trainId map) and write the sample; returns its manifest record."""
    paths = output_paths(job.out, pair.split, pair.city, pair.stem, labelled=train_ids is not None)
    distortion = job.distortion_for(pair.stem, image.shape[1], image.shape[0])
    fisheye, label, mask = distortion.apply(image, train_ids)
    hashes = {}
    if label is not None:
        hashes["label"] = write_atomic(paths["label"], encode_png(label))
    hashes["mask"] = write_atomic(paths["mask"], encode_png(mask))
    hashes["image"] = write_atomic(paths["image"], encode_png(fisheye, rgb=True))  # last: marks the sample complete
    return _record(pair, job, hashes, label, resumed=False, distortion=distortion)


def existing_record(job: DeriveJob, pair: SourcePair) -> dict[str, object] | None:
    """The record of an already derived sample, or None when it is not complete yet."""
    paths = output_paths(job.out, pair.split, pair.city, pair.stem, labelled=pair.label is not None)
    if not all(p.exists() for p in paths.values()):
        return None
    label = read_gray(paths["label"]) if "label" in paths else None
    distortion = None
    if job.lens is not None:  # the draw needs the source's size: read its header only
        width, height = job.source_size or _image_size(pair.image)
        distortion = job.distortion_for(pair.stem, width, height)
    return _record(pair, job, _hashes(paths), label, resumed=True, distortion=distortion)


def _image_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as image:
        return image.size


def _hashes(paths: dict[str, Path]) -> dict[str, str]:
    return {name: sha256_file(path) for name, path in paths.items()}


def _record(
    pair: SourcePair, job: DeriveJob, hashes: dict[str, str], label: np.ndarray | None, resumed: bool,
    distortion: FisheyeDistortion | None = None,
) -> dict[str, object]:  # fmt: skip
    record: dict[str, object] = {
        "split": pair.split,
        "city": pair.city,
        "stem": pair.stem,
        "source_image": _relative(pair.image, job.source_root),
        "sha256": hashes,
        "resumed": resumed,
    }
    if label is not None:
        counts = np.bincount(label.ravel(), minlength=256)
        record["source_label"] = _relative(pair.label, job.source_root)  # type: ignore[arg-type]
        record["class_pixels"] = counts[:NUM_CLASSES].tolist()
        record["void_pixels"] = int(counts[NUM_CLASSES:].sum())
    else:
        record["source_label"] = None
    if job.lens is not None and distortion is not None:
        circle = distortion.fov_circle()
        record["distortion"] = distortion.as_dict()
        record["fov_circle"] = {"cx": circle.cx, "cy": circle.cy, "r": circle.r}
    return record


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
    lens: LensVariation | None = None,
    variants: int = 1,
) -> dict[str, object]:
    """Derive every pair of ``source`` into ``out``; returns the manifest (also written to disk).

    ``source_record`` replaces the manifest's default description of the source (path and layout).
    ``lens`` gives every sample its own seeded geometry around ``distortion``; with ``variants`` > 1
    each source is derived that many times, as ``<stem>-v<k>``, each with its own lens draw.
    """
    distortion = distortion or FisheyeDistortion()
    out = Path(out)
    if variants < 1 or (variants > 1 and lens is None):
        raise DatasetError(f"variants must be >= 1, and > 1 only with a lens variation (got {variants})")
    check_previous_parameters(out, distortion, lens)
    pairs = discover(Path(source), layout, splits=splits, every=every, label_format=label_format)
    if limit is not None:
        pairs = pairs[:limit]
    if variants > 1:
        pairs = [dataclasses.replace(p, stem=f"{p.stem}-v{k}") for p in pairs for k in range(variants)]
    job = DeriveJob(out, Path(source), distortion, lens)
    records = list(run_parallel(partial(_derive_one, job), pairs, workers, f"derive {layout}", progress))
    source_record = source_record or {"path": str(source), "layout": layout}
    return write_manifest(records, source_record, distortion, out, lens)


def write_manifest(
    records: list[dict[str, object]], source: dict[str, object], distortion: FisheyeDistortion, out: Path,
    lens: LensVariation | None = None,
) -> dict[str, object]:  # fmt: skip
    """Merge ``records`` with any earlier manifest in ``out`` and write ``out/manifest.json``."""
    manifest = _manifest(records, source, distortion, out)
    if lens is not None:
        manifest["lens_variation"] = lens.as_dict()
    write_atomic(out / MANIFEST_NAME, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())
    return manifest


def check_previous_parameters(out: Path, distortion: FisheyeDistortion, lens: LensVariation | None = None) -> None:
    manifest_path = out / MANIFEST_NAME
    if not manifest_path.is_file():
        return
    try:
        previous_manifest = json.loads(manifest_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{manifest_path} is unreadable ({exc}); remove it to re-derive") from exc
    previous = previous_manifest.get("distortion")
    previous_lens = previous_manifest.get("lens_variation")
    current_lens = json.loads(json.dumps(lens.as_dict())) if lens is not None else None  # tuples as lists
    if previous != distortion.as_dict() or previous_lens != current_lens:
        raise DatasetError(
            f"{out} was derived with other parameters ({previous}, lens variation {previous_lens}); "
            "derive into a new folder or delete it"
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
        if entry.get("class_pixels") is None:  # an image-only sample
            summary["image_only"] = int(summary.get("image_only", 0)) + 1  # type: ignore[call-overload]
            continue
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
