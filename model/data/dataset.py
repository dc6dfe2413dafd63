"""The torch Dataset over a derived set (layout in ``model.data``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from model.data import IMAGE_SUFFIX, LABEL_SUFFIX, MASK_SUFFIX, DatasetError
from model.data.pngio import read_gray, read_rgb


@dataclass(frozen=True)
class DerivedSample:
    """File paths of one derived sample."""

    name: str  # the stem, e.g. "synthstreet_00000042"
    city: str
    image: Path
    label: Path | None  # None: an image-only sample (no label map)
    mask: Path


def list_samples(root: Path, split: str) -> list[DerivedSample]:
    """Every complete sample of ``root/split``, sorted by (city, name)."""
    split_dir = Path(root) / split
    if not split_dir.is_dir():
        available = sorted(p.name for p in Path(root).iterdir() if p.is_dir()) if Path(root).is_dir() else []
        raise DatasetError(f"no split {split!r} in {root} (found: {', '.join(available) or 'nothing'})")
    samples = []
    for image in sorted(split_dir.glob(f"*/*{IMAGE_SUFFIX}")):
        stem = image.name[: -len(IMAGE_SUFFIX)]
        label, mask = image.with_name(stem + LABEL_SUFFIX), image.with_name(stem + MASK_SUFFIX)
        if not mask.is_file():
            raise DatasetError(f"derived sample {image} lacks its mask; re-run derive to complete it")
        samples.append(DerivedSample(stem, image.parent.name, image, label if label.is_file() else None, mask))
    if not samples:
        raise DatasetError(f"{split_dir} holds no *{IMAGE_SUFFIX} files")
    labelled = sum(s.label is not None for s in samples)
    if 0 < labelled < len(samples):  # a labelled set missing a label is incomplete, not image-only
        missing = next(s for s in samples if s.label is None)
        raise DatasetError(f"derived sample {missing.image} lacks its label; re-run derive to complete it")
    return samples


def load_sample(sample: DerivedSample) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(RGB uint8 [S, S, 3], trainIds uint8 [S, S] or None when image-only, blind mask bool [S, S])."""
    image, mask = read_rgb(sample.image), read_gray(sample.mask)
    label = read_gray(sample.label) if sample.label is not None else None
    if image.shape[:2] != mask.shape or (label is not None and label.shape != mask.shape):
        raise DatasetError(f"image, label and mask of {sample.name} differ in size")
    return image, label, mask > 127


class FisheyeDataset(Dataset):
    """Derived samples as tensors.

    Item: ``image`` float32 [3, S, S] in [0, 1] (the complete fisheye image; zero the blind area
    yourself to make the model input), ``label`` int64 [S, S] trainIds with 255 void (all 255 for
    an image-only sample), ``labelled`` bool, ``mask`` float32 [1, S, S] with 1 = blind, ``name`` str.
    With ``size`` the sample is resized: area
    interpolation for the image, nearest for label and mask.
    """

    def __init__(self, root: str | Path, split: str, size: int | None = None) -> None:
        if size is not None and size < 8:
            raise DatasetError(f"size must be at least 8 px, got {size}")
        self.root, self.split, self.size = Path(root), split, size
        self.samples = list_samples(self.root, split)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | str]:
        sample = self.samples[index]
        image, label, mask = load_sample(sample)
        labelled = label is not None
        if label is None:
            label = np.full(mask.shape, 255, dtype=np.uint8)
        if self.size is not None and image.shape[0] != self.size:
            shape = (self.size, self.size)
            image = cv2.resize(image, shape, interpolation=cv2.INTER_AREA)
            label = cv2.resize(label, shape, interpolation=cv2.INTER_NEAREST)
            mask = cv2.resize(mask.astype(np.uint8), shape, interpolation=cv2.INTER_NEAREST).astype(bool)
        return {
            "image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0),
            "label": torch.from_numpy(label.astype(np.int64)),
            "mask": torch.from_numpy(mask.astype(np.float32))[None],
            "labelled": labelled,
            "name": sample.name,
        }
