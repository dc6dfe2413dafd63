"""Does a residual on the served fill, learned from the training photographs, carry over to unseen frames?

    .venv/bin/python scripts/residual_study.py [--minutes 15] [--size 128]

The embedded default paints the blind area from the zeroed frame; on the calibration photographs its image
alone is ~5 dB below the classical fill it is blended with, and ~1.4 dB below it even on its own training
photographs. A model that predicts a residual on the served fill (zero-initialised output: it starts as the
fill) cannot start worse than the fill. This study asks whether such a residual generalises before the
FishDreamer image head is rebuilt around it: a small U-Net over [served fill, blind mask, distance from
the observed area] trained for ``--minutes`` on data/photo-bf:train (the training photographs), scored on
data/photo-calib:calib and data/synthstreet-bf:calib (never trained on) at ``--size`` px, as the mean
per-frame blind-area PSNR over pixels with ground truth, against the fill alone. Seeded; CPU.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.blend import frame_fill, load_policy
from model.data.dataset import load_sample
from model.evaluate import _samples, ground_truth_mask
from model.weights import EMBEDDED_DEFAULT


def frames(data: str, split: str, limit: int | None, size: int) -> dict[str, torch.Tensor]:
    """Every frame at ``size`` px: the truth, the served fill, the blind mask, the scored pixels, the distance."""
    policy = load_policy(EMBEDDED_DEFAULT)
    truth, fill, blind, scored, distance = [], [], [], [], []
    for sample in _samples(Path(data), split, limit):
        image, label, mask = load_sample(sample)
        mask = mask.astype(bool)
        has_truth = ground_truth_mask(image, label)
        observed = np.where(mask[..., None], 0, image).astype(np.uint8)
        served = frame_fill(observed, mask, *policy.fill_settings())
        small = (size, size)
        truth.append(cv2.resize(image, small, interpolation=cv2.INTER_AREA))
        fill.append(cv2.resize(served, small, interpolation=cv2.INTER_AREA))
        small_mask = cv2.resize(mask.astype(np.uint8), small, interpolation=cv2.INTER_NEAREST)
        blind.append(small_mask)
        keep = small_mask.astype(bool)
        if has_truth is not None:
            keep &= cv2.resize(has_truth.astype(np.uint8), small, interpolation=cv2.INTER_NEAREST).astype(bool)
        scored.append(keep)
        distance.append(cv2.distanceTransform(small_mask, cv2.DIST_L2, 5) / size)

    def stack(items, scale=1.0):
        array = np.stack(items).astype(np.float32) * scale
        return torch.from_numpy(array if array.ndim == 4 else array[..., None]).permute(0, 3, 1, 2).contiguous()

    return {
        "truth": stack(truth, 1 / 255), "fill": stack(fill, 1 / 255), "blind": stack(blind),
        "scored": stack(scored), "distance": stack(distance),
    }  # fmt: skip


def block(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    pad = dilation
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=pad, dilation=dilation), nn.GELU(),
        nn.Conv2d(cout, cout, 3, padding=pad, dilation=dilation), nn.GELU(),
    )  # fmt: skip


class ResidualUNet(nn.Module):
    """[fill, mask, distance] → a residual on the fill in the blind area; the output layer starts at zero."""

    def __init__(self, widths: tuple[int, ...] = (16, 32, 64, 96)) -> None:
        super().__init__()
        self.down = nn.ModuleList([block(5, widths[0])])
        self.down.extend(block(a, b) for a, b in itertools.pairwise(widths[:-1]))
        self.middle = nn.Sequential(block(widths[-2], widths[-1], 2), block(widths[-1], widths[-1], 4))
        ups = list(itertools.pairwise(widths[::-1]))
        self.up = nn.ModuleList(block(a + b, b) for a, b in ups)
        self.out = nn.Conv2d(widths[0], 3, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, fill: torch.Tensor, blind: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
        x = torch.cat([fill, blind, distance * 4], 1)
        skips = []
        for index, layer in enumerate(self.down):
            x = layer(x if index == 0 else nn.functional.avg_pool2d(x, 2))
            skips.append(x)
        x = self.middle(nn.functional.avg_pool2d(x, 2))
        for layer, skip in zip(self.up, skips[::-1], strict=True):
            x = layer(torch.cat([nn.functional.interpolate(x, size=skip.shape[-2:], mode="bilinear"), skip], 1))
        return (fill + blind * self.out(x)).clamp(0, 1)


def mean_psnr(predicted: torch.Tensor, batch: dict[str, torch.Tensor]) -> float:
    values = []
    for i in range(len(predicted)):
        keep = batch["scored"][i, 0] > 0
        if keep.any():
            error = ((predicted[i] - batch["truth"][i]) ** 2).mean(0)[keep].mean()
            values.append(10 * math.log10(1 / max(float(error), 1e-10)))
    return float(np.mean(values))


def predict(net: nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    with torch.inference_mode():
        return torch.cat([net(batch["fill"][i : i + 8], batch["blind"][i : i + 8], batch["distance"][i : i + 8])
                          for i in range(0, len(batch["fill"]), 8)])  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=15.0)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(1)
    started = time.perf_counter()
    train = frames("data/photo-bf", "train", None, args.size)
    held = {
        "photo-calib:calib": frames("data/photo-calib", "calib", None, args.size),
        "synthstreet-bf:calib (80)": frames("data/synthstreet-bf", "calib", 80, args.size),
    }
    print(f"frames ready in {time.perf_counter() - started:.0f} s: {len(train['fill'])} training photographs")
    net = ResidualUNet()
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
    generator = torch.Generator().manual_seed(0)
    deadline, step, losses = time.perf_counter() + 60 * args.minutes, 0, []
    while time.perf_counter() < deadline:
        index = torch.randint(0, len(train["fill"]), (args.batch,), generator=generator)
        batch = {k: v[index] for k, v in train.items()}
        if torch.rand(1, generator=generator) < 0.5:
            batch = {k: v.flip(-1) for k, v in batch.items()}
        predicted = net(batch["fill"], batch["blind"], batch["distance"])
        weight = batch["scored"]
        loss = ((predicted - batch["truth"]).abs() * weight).sum() / (3 * weight.sum().clamp(min=1))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        step += 1
        losses.append(float(loss.detach()))
    print(f"{step} steps in {args.minutes:g} min (batch {args.batch}, {args.size} px); "
          f"L1 first/last 100 steps {np.mean(losses[:100]):.4f} / {np.mean(losses[-100:]):.4f}\n")  # fmt: skip
    print("| set | frames | served fill | fill + learned residual | gain dB |")
    print("|---|---:|---:|---:|---:|")
    for name, batch in {"photo-bf:train (trained on)": train, **held}.items():
        fill, learned = mean_psnr(batch["fill"], batch), mean_psnr(predict(net, batch), batch)
        print(f"| {name} | {len(batch['fill'])} | {fill:.3f} | {learned:.3f} | {learned - fill:+.3f} |")


if __name__ == "__main__":
    main()
