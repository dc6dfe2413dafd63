"""Blind-area PSNR per source image, from completions already written by ``fishdreamer evaluate --outputs``.

    .venv/bin/python scripts/per_source_scores.py data/realphoto:test out/rp_default out/rp_navier-stokes

Frames derived from one source (``<source>-v<k>``) are averaged together, as the model card's per-source
table reads them; the last row is the mean over frames, which matches ``evaluate``'s ``psnr_blind``. For
reading a result after the fact: choosing anything by it on an evaluation set is tuning on that set.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fill_study import psnr, scored_frames

from model.blend_calibration import group_of
from model.evaluate import _samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", metavar="DATA:SPLIT")
    parser.add_argument("outputs", nargs="+", type=Path, help="folders of <name>_completed.png")
    args = parser.parse_args()
    data, _, split = args.data.rpartition(":")
    samples = _samples(Path(data), split, None)
    scores: dict[str, dict[Path, list[float]]] = defaultdict(lambda: defaultdict(list))
    for sample, (image, _, scored, _) in zip(samples, scored_frames(samples), strict=True):
        if not scored.any():
            continue  # no ground truth in the blind area: evaluate skips it too
        for folder in args.outputs:
            completed = np.asarray(Image.open(folder / f"{sample.name}_completed.png").convert("RGB"))
            scores[group_of(sample.name)][folder].append(psnr(image, scored, completed))
    print("| source | " + " | ".join(str(folder) for folder in args.outputs) + " |")
    print("|---|" + "---:|" * len(args.outputs))
    for source, by_folder in sorted(scores.items()):
        print(f"| {source} | " + " | ".join(f"{np.mean(by_folder[f]):.2f}" for f in args.outputs) + " |")
    means = [np.mean([v for by_folder in scores.values() for v in by_folder[f]]) for f in args.outputs]
    print("| mean over frames | " + " | ".join(f"{m:.3f}" for m in means) + " |")


if __name__ == "__main__":
    main()
