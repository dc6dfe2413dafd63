"""Find (perspective image, label map) pairs in the source layouts ``derive`` accepts.

- ``cityscapes``: the official layout, ``leftImg8bit/<split>/<city>/<stem>_leftImg8bit.png`` with
  ``gtFine/<split>/<city>/<stem>_gtFine_labelIds.png`` (preferred; mapped to trainIds with
  cityscapesscripts' table) or ``<stem>_gtFine_labelTrainIds.png``. Splits ``train`` and ``val``
  by default (Cityscapes' test labels are withheld). SynthStreet writes this layout too.
- ``kitti360``: ``data_2d_raw/<seq>/image_00/data_rect/<frame>.png`` with
  ``data_2d_semantics/train/<seq>/image_00/semantic/<frame>.png`` (KITTI-360 semantic ids are
  Cityscapes labelIds). When ``data_2d_semantics/train/*_train_frames.txt`` / ``*_val_frames.txt``
  exist they define the splits (lines ``<image path> <label path>``); otherwise every pair is
  ``train``. ``every=5`` keeps every fifth frame of each list, which gives about the paper's
  KITTI360-BF counts (9,800 / 2,455) from the official lists — the paper does not state how it
  subsampled, so this is an approximation.
- ``folder``: ``SRC/images/<name>.(png|jpg|jpeg)`` with ``SRC/labels/<name>.png``, or the same under
  ``SRC/<split>/``; labels are trainIds (255 void) unless ``label_format="labelIds"``. A folder
  without ``labels/`` is image-only (e.g. real photographs): its samples get no label map, and
  evaluation scores only the image metrics.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from model.data import DatasetError

LAYOUTS = ("cityscapes", "kitti360", "folder")
LABEL_FORMATS = ("labelIds", "trainIds")
_IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True)
class SourcePair:
    image: Path
    label: Path | None  # None: an image-only sample (no label map)
    label_format: str  # "labelIds" | "trainIds"
    split: str
    city: str  # the folder the derived sample goes into
    stem: str  # the derived sample's name, without suffix


def discover(
    root: Path,
    layout: str,
    splits: tuple[str, ...] | None = None,
    every: int = 1,
    label_format: str = "trainIds",
) -> list[SourcePair]:
    """All pairs of ``root`` in ``layout``, sorted by (split, city, stem)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"source folder {root} does not exist")
    if every < 1:
        raise DatasetError(f"every must be at least 1, got {every}")
    if layout == "cityscapes":
        pairs = _cityscapes(root, splits or ("train", "val"))
    elif layout == "kitti360":
        pairs = _kitti360(root, splits, every)
    elif layout == "folder":
        if label_format not in LABEL_FORMATS:
            raise DatasetError(f"label format {label_format!r} is unknown; use one of {LABEL_FORMATS}")
        pairs = _folder(root, splits, label_format)
    else:
        raise DatasetError(f"layout {layout!r} is unknown; use one of {LAYOUTS}")
    if layout != "kitti360" and every > 1:
        pairs = [p for i, p in enumerate(pairs) if i % every == 0]
    if not pairs:
        raise DatasetError(f"no images found in {root} for the {layout} layout (see --help)")
    stems = [(p.split, p.city, p.stem) for p in pairs]
    if len(set(stems)) != len(stems):
        raise DatasetError(f"two source images in {root} would derive to the same name")
    return sorted(pairs, key=lambda p: (p.split, p.city, p.stem))


def _cityscapes(root: Path, splits: tuple[str, ...]) -> list[SourcePair]:
    image_root, label_root = root / "leftImg8bit", root / "gtFine"
    if not image_root.is_dir():
        raise DatasetError(f"{root} is not in the Cityscapes layout: {image_root} is missing")
    pairs = []
    for split in splits:
        for image in sorted((image_root / split).glob("*/*_leftImg8bit.png")):
            city = image.parent.name
            stem = image.name[: -len("_leftImg8bit.png")]
            label_dir = label_root / split / city
            label_ids = label_dir / f"{stem}_gtFine_labelIds.png"
            train_ids = label_dir / f"{stem}_gtFine_labelTrainIds.png"
            if label_ids.is_file():
                pairs.append(SourcePair(image, label_ids, "labelIds", split, city, stem))
            elif train_ids.is_file():
                pairs.append(SourcePair(image, train_ids, "trainIds", split, city, stem))
            else:
                raise DatasetError(f"no label for {image}: expected {label_ids}")
    return pairs


def _kitti360(root: Path, splits: tuple[str, ...] | None, every: int) -> list[SourcePair]:
    semantics = root / "data_2d_semantics" / "train"
    if not (root / "data_2d_raw").is_dir() or not semantics.is_dir():
        raise DatasetError(f"{root} is not in the KITTI-360 layout: data_2d_raw/ and data_2d_semantics/train/ needed")
    lists = {split: sorted(semantics.glob(f"*_{split}_frames.txt")) for split in ("train", "val")}
    pairs: list[SourcePair] = []
    if any(lists.values()):
        for split, files in lists.items():
            if splits and split not in splits:
                continue
            lines = [line.split() for f in files for line in f.read_text().splitlines() if line.strip()]
            for k, fields in enumerate(lines):
                if k % every:
                    continue
                if len(fields) != 2:
                    raise DatasetError(f"split list line {' '.join(fields)!r} should be '<image> <label>'")
                pairs.append(_kitti_pair(root, root / fields[0], root / fields[1], split))
    else:
        labels = sorted(semantics.glob("*/image_00/semantic/*.png"))
        for k, label in enumerate(labels):
            if k % every == 0:
                seq = label.parents[2].name
                image = root / "data_2d_raw" / seq / "image_00" / "data_rect" / label.name
                pairs.append(_kitti_pair(root, image, label, "train"))
        if splits:
            pairs = [p for p in pairs if p.split in splits]
    return pairs


def _kitti_pair(root: Path, image: Path, label: Path, split: str) -> SourcePair:
    if not image.is_file():
        raise DatasetError(f"no image for {label}: expected {image}")
    if not label.is_file():
        raise DatasetError(f"label {label} listed in the split file does not exist")
    seq = label.parents[2].name
    return SourcePair(image, label, "labelIds", split, seq, f"{seq}_{label.stem}")


def _folder(root: Path, splits: tuple[str, ...] | None, label_format: str) -> list[SourcePair]:
    if (root / "images").is_dir():
        groups = [(root, splits[0] if splits else "train")]
    else:
        groups = [(d, d.name) for d in sorted(root.iterdir()) if (d / "images").is_dir()]
        if splits:
            groups = [(d, s) for d, s in groups if s in splits]
    if not groups:
        raise DatasetError(f"{root} is not in the folder layout: expected {root}/images and {root}/labels")
    pairs = []
    for folder, split in groups:
        labelled = (folder / "labels").is_dir()  # no labels/ at all: an image-only folder
        for image in sorted((folder / "images").iterdir()):
            if image.suffix.lower() not in _IMAGE_EXTENSIONS:
                continue
            label = folder / "labels" / f"{image.stem}.png"
            if labelled and not label.is_file():
                raise DatasetError(f"no label for {image}: expected {label} (or remove labels/ for image-only)")
            pairs.append(SourcePair(image, label if labelled else None, label_format, split, "folder", image.stem))
    return pairs
