"""Cityscapes trainId classes, palette and lookups, taken from ``cityscapesscripts`` (never retyped).

The model predicts 20 classes: Cityscapes trainIds 0..18 plus index 19 for void, which is written
out as label value 255 (the release maps 255 to 19 in training).
"""

from __future__ import annotations

import cv2
import numpy as np
from cityscapesscripts.helpers.labels import labels as _cityscapes_labels

NUM_CLASSES = 19  # evaluated Cityscapes trainIds 0..18
VOID = 255  # label value of void / ignore in label maps
MODEL_NUM_CLASSES = NUM_CLASSES + 1  # logits channels: 19 classes + void
MODEL_VOID_INDEX = NUM_CLASSES  # logits channel 19 is void

_train_labels = sorted(
    (lab for lab in _cityscapes_labels if 0 <= lab.trainId < NUM_CLASSES), key=lambda lab: lab.trainId
)
assert [lab.trainId for lab in _train_labels] == list(range(NUM_CLASSES)), "cityscapesscripts table changed"

CLASS_NAMES: tuple[str, ...] = tuple(lab.name for lab in _train_labels)
PALETTE: np.ndarray = np.array([lab.color for lab in _train_labels], dtype=np.uint8)  # [19, 3] RGB
PALETTE.flags.writeable = False
VOID_COLOR: tuple[int, int, int] = (0, 0, 0)


def _build_color_lut() -> np.ndarray:
    lut = np.zeros((256, 3), dtype=np.uint8)  # every non-class value (void included) renders black
    lut[:NUM_CLASSES] = PALETTE
    lut[VOID] = VOID_COLOR
    lut.flags.writeable = False
    return lut


def _build_label_id_lut() -> np.ndarray:
    lut = np.full(256, VOID, dtype=np.uint8)  # unknown / ignored labelIds (incl. trainId -1, 255) → void
    for lab in _cityscapes_labels:
        if 0 <= lab.id < 256 and 0 <= lab.trainId < NUM_CLASSES:
            lut[lab.id] = lab.trainId
    lut.flags.writeable = False
    return lut


def _build_model_index_lut() -> np.ndarray:
    lut = np.arange(256, dtype=np.uint8)
    lut[MODEL_VOID_INDEX] = VOID
    lut[MODEL_VOID_INDEX + 1 :] = VOID  # defensive: any index past void is void too
    lut.flags.writeable = False
    return lut


TRAINID_TO_COLOR: np.ndarray = _build_color_lut()  # [256, 3], index with a trainId map
LABELID_TO_TRAINID: np.ndarray = _build_label_id_lut()  # [256], index with a Cityscapes labelId map
MODEL_INDEX_TO_TRAINID: np.ndarray = _build_model_index_lut()  # [256], index with an argmax map
_COLOR_LUT_CV = np.ascontiguousarray(TRAINID_TO_COLOR.reshape(256, 1, 3))


def colorize(label_map: np.ndarray) -> np.ndarray:
    """Render a trainId map (uint8 [H, W], 255 = void) as RGB uint8 [H, W, 3]; void is black."""
    label_map = np.ascontiguousarray(label_map, dtype=np.uint8)
    # cv2.LUT is ~4× faster than numpy fancy indexing for a per-request full-size map.
    return cv2.LUT(cv2.merge([label_map, label_map, label_map]), _COLOR_LUT_CV)


def label_ids_to_train_ids(label_ids: np.ndarray) -> np.ndarray:
    """Map a Cityscapes labelId map (``*_labelIds.png``) to trainIds (uint8, 255 = void)."""
    return LABELID_TO_TRAINID[np.asarray(label_ids, dtype=np.uint8)]


def model_indices_to_train_ids(indices: np.ndarray) -> np.ndarray:
    """Map model class indices (0..19, 19 = void) to label values (0..18, 255)."""
    return MODEL_INDEX_TO_TRAINID[np.asarray(indices).astype(np.uint8, copy=False)]


def train_ids_to_model_indices(label_map: np.ndarray) -> np.ndarray:
    """Map a trainId map (255 = void) to model class indices (19 = void), e.g. for training targets."""
    label_map = np.asarray(label_map, dtype=np.uint8)
    return np.where(label_map < NUM_CLASSES, label_map, MODEL_VOID_INDEX).astype(np.uint8)
