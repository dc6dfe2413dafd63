"""Feature distance: how far a completion lies from the ground truth in a pretrained network's features.

PSNR and ΔE00 reward a blurred guess; a feature distance tells a plausible texture from a smear. It is
LPIPS' form without its learned per-channel weights (Zhang et al. 2018's "lin=False" baseline): the
ImageNet EfficientNet-Lite0 φ of the perceptual loss (``model.train.perceptual``), each spatial feature
vector scaled to unit length, the squared distance per position averaged over the scored area at each
tapped stage (strides 2, 4, 8, 16), then over the stages. 0 is identical; lower is better.
Both images are first brought to long side ``FEATURE_LONG_SIDE`` px, so frames of every size are seen alike.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

FEATURE_LONG_SIDE = 512


@lru_cache(maxsize=1)
def _phi():
    from model.train.perceptual import EFFICIENTNET_LITE0, build_feature_net

    return build_feature_net(EFFICIENTNET_LITE0)


def _resized(image: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    height, width = mask.shape
    scale = min(1.0, FEATURE_LONG_SIDE / max(height, width))
    if scale == 1.0:
        return image, mask.astype(np.float32)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return small, cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA)


def feature_distance(reference: np.ndarray, completed: np.ndarray, mask: np.ndarray) -> float | None:
    """uint8 RGB [H, W, 3] pair and the bool [H, W] area to score → the distance (None: nothing to score)."""
    import torch

    if not np.asarray(mask).any():
        return None
    reference, weight = _resized(reference, np.asarray(mask, dtype=bool))
    completed, _ = _resized(completed, np.asarray(mask, dtype=bool))
    pair = torch.from_numpy(np.stack([reference, completed])).permute(0, 3, 1, 2).float() / 255.0
    with torch.inference_mode():
        features = _phi()(pair)
        weight_map = torch.from_numpy(weight)[None, None]
        per_stage = []
        for stage in features:
            unit = stage / (stage.norm(dim=1, keepdim=True) + 1e-10)
            distance = (unit[0] - unit[1]).pow(2).sum(0)
            # the scored area's share of each feature cell, as an area average (a cell half in the area counts half)
            share = torch.nn.functional.adaptive_avg_pool2d(weight_map, distance.shape)[0, 0]
            if float(share.sum()) > 1e-6:
                per_stage.append(float((distance * share).sum() / share.sum()))
    return float(np.mean(per_stage)) if per_stage else None
