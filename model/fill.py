"""A cheap classical fill of the blind area at model size: the extra input of the ``-fill`` variants.

The ``fill = "radial"`` variants see ``[composite RGB, blind mask]`` (4 channels) instead of the
zeroed frame, where the composite keeps the observed pixels and fills the blind area classically,
and their image head predicts a residual on top of the composite, so an untrained residual (or a
scene the network does not understand) degrades to the classical fill instead of to a palette.

The fill, on the canvas geometry every frame is brought to (FoV circle inscribed in the square):
1. push-pull: a mask-normalised Gaussian pyramid fills every blind pixel with a smooth average of
   the observed pixels around it (this also covers canvas padding, i.e. circles clipped by the frame);
2. radial extension of that image: each pixel outside the circle takes the colour just inside the
   rim on its own ray from the centre (lightly blurred so single rim pixels do not streak),
   which carries the border's colours outward as the radial baseline does.
One implementation serves training (``fill_batch``) and serving (``fill_model_input``).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

FILLS = ("none", "radial")
RIM_MARGIN = 1.5  # px inside the rim, so bilinear sampling reads observed pixels only
RIM_BLUR_SIGMA = 1.0  # px, before sampling the rim


def input_channels(fill: str) -> int:
    """Channels of the model input for a ``fill`` setting: RGB, or composite RGB + blind mask."""
    if fill not in FILLS:
        raise ValueError(f"fill {fill!r} is unknown; use one of {FILLS}")
    return 3 if fill == "none" else 4


def push_pull(image: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Fill float32 [H, W, C] where ``observed`` (float32 [H, W], 1/0) is 0, from a normalised pyramid."""
    weighted, weights = [image * observed[..., None]], [observed]
    while min(weights[-1].shape) > 4:
        weighted.append(cv2.pyrDown(weighted[-1]))
        weights.append(cv2.pyrDown(weights[-1]))
    colour = weighted[-1] / np.maximum(weights[-1], 1e-6)[..., None]
    for level in range(len(weighted) - 2, -1, -1):
        height, width = weights[level].shape
        coarse = cv2.pyrUp(colour, dstsize=(width, height))
        if coarse.ndim == 2:
            coarse = coarse[..., None]
        share = np.clip(weights[level], 0.0, 1.0)[..., None]
        fine = weighted[level] / np.maximum(weights[level], 1e-6)[..., None]
        colour = share * fine + (1.0 - share) * coarse
    return colour.astype(np.float32)


@lru_cache(maxsize=8)
def _rim_maps(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sampling maps of the radial extension on the canvas, and the outside-the-circle mask (read-only)."""
    half = size / 2.0
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float64) + 0.5
    dx, dy = xs - half, ys - half
    distance = np.maximum(np.hypot(dx, dy), 1e-9)
    reach = half - RIM_MARGIN
    outside = distance > half
    scale = np.where(outside, reach / distance, 1.0)
    map_x = (half + dx * scale - 0.5).astype(np.float32)
    map_y = (half + dy * scale - 0.5).astype(np.float32)
    for array in (map_x, map_y, outside):
        array.flags.writeable = False
    return map_x, map_y, outside


def radial_fill(image: np.ndarray, blind_mask: np.ndarray) -> np.ndarray:
    """Composite float32 [S, S, 3]: observed pixels kept, blind ones filled (see the module docstring)."""
    size = image.shape[0]
    observed = (np.asarray(blind_mask) == 0).astype(np.float32)
    smooth = push_pull(np.ascontiguousarray(image, dtype=np.float32), observed)
    composite = np.where(observed[..., None] > 0, image, smooth).astype(np.float32)
    map_x, map_y, outside = _rim_maps(size)
    sigma = RIM_BLUR_SIGMA * size / 256.0
    rim = cv2.GaussianBlur(composite, (0, 0), sigma) if sigma > 0 else composite
    extended = cv2.remap(rim, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    filled = np.where(outside[..., None], extended, composite)
    return np.where(observed[..., None] > 0, image, filled).astype(np.float32)


def fill_model_input(model_input: np.ndarray, blind_mask: np.ndarray) -> np.ndarray:
    """[3, S, S] zeroed frame + uint8 [S, S] blind mask → [4, S, S] (composite RGB, mask)."""
    composite = radial_fill(np.ascontiguousarray(model_input.transpose(1, 2, 0)), blind_mask)
    mask = (np.asarray(blind_mask) != 0).astype(np.float32)[None]
    return np.ascontiguousarray(np.concatenate([composite.transpose(2, 0, 1), mask]), dtype=np.float32)


def fill_batch(visible, blind_mask):
    """Torch [B, 3, S, S] zeroed frames + [B, 1, S, S] masks → [B, 4, S, S] on the same device."""
    import torch

    frames = visible.detach().float().cpu().numpy()
    masks = (blind_mask.detach()[:, 0] > 0.5).cpu().numpy().astype(np.uint8)
    filled = np.stack([fill_model_input(f, m) for f, m in zip(frames, masks, strict=True)])
    return torch.from_numpy(filled).to(visible.device)


def model_input_for(fill: str, visible, blind_mask):
    """What a generator with this ``fill`` is fed during training / validation (torch tensors)."""
    return visible if fill == "none" else fill_batch(visible, blind_mask)
