"""Labels beyond the model's canvas: how right is each rule on the side bands of a 16:9 camera frame?

    .venv/bin/python scripts/side_band_labels.py data/synthstreet-bf:calib            # choose (calibration)
    .venv/bin/python scripts/side_band_labels.py data/synthstreet-bf:val --served     # report (validation)

SynthStreet-BF frames have true labels in every pixel of their 512² square, the corners beyond the circle
included. Each frame is cut to a 16:9 window (512 × 288, centred) and given a circle of radius 144 px at its
centre, so the canvas (the circle's 288² bounding square) leaves a band of 112 px on each side: 44 % of the
frame, as a 1920 × 1080 camera with its circle at full height has. Scored over those bands' labelled pixels:

- the oracle: the true canvas labels extended beyond it by each rule (``clamp``, the nearest canvas pixel,
  as ``model.postprocess.labels_beyond_canvas`` serves it; ``radial``, the canvas boundary's pixel on the ray
  to the circle's centre; ``void``, no label, as served before): how much of the bands each rule can know;
- with ``--served``, the embedded default on the frame (observed inside the circle, black beyond), the circle
  given: pixel accuracy and mIoU over the bands, and over the blind area inside the canvas for scale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.data.dataset import list_samples
from model.frame import FovCircle
from model.labels import NUM_CLASSES, VOID
from model.metrics import ConfusionMatrix
from model.postprocess import labels_beyond_canvas

SIDE, HEIGHT = 512, 288  # the derived square's side; the 16:9 window's height
RADIUS = HEIGHT / 2


def window(array: np.ndarray) -> np.ndarray:
    top = (SIDE - HEIGHT) // 2
    return np.ascontiguousarray(array[top : top + HEIGHT])


YS, XS = np.mgrid[0:HEIGHT, 0:SIDE].astype(np.float32) + 0.5  # pixel centres of the 16:9 window
X0, X1 = int(SIDE / 2 - RADIUS), int(SIDE / 2 + RADIUS)  # the canvas' columns (it spans every row)
IN_CIRCLE = (XS - SIDE / 2) ** 2 + (YS - HEIGHT / 2) ** 2 < RADIUS**2
BANDS = (XS < X0) | (XS >= X1)


def clamp(labels: np.ndarray) -> np.ndarray:
    return labels_beyond_canvas(labels, (X0, 0, X1, HEIGHT))


def radial(labels: np.ndarray) -> np.ndarray:
    dx, dy = XS - SIDE / 2, YS - HEIGHT / 2
    t = np.minimum(1.0, (RADIUS - 0.5) / np.maximum(np.abs(dx), 1e-6))  # where the ray meets the canvas' side
    px = np.clip(SIDE / 2 + dx * t, X0, X1 - 1).astype(np.intp)
    py = np.clip(HEIGHT / 2 + dy * t, 0, HEIGHT - 1).astype(np.intp)
    return labels[py, px]


def void(labels: np.ndarray) -> np.ndarray:
    return np.where(BANDS, np.uint8(VOID), labels)


RULES = {"clamp": clamp, "radial": radial, "void": void}


def served_labels(predictor, image: np.ndarray) -> np.ndarray:
    observed = np.where(IN_CIRCLE[..., None], image, 0).astype(np.uint8)
    frame = predictor.prepare(observed, FovCircle(SIDE / 2, HEIGHT / 2, RADIUS))
    return predictor.complete([frame])[0].label_map


def row(name: str, matrix: ConfusionMatrix) -> str:
    return f"| {name} | {100 * matrix.pixel_accuracy():.2f} | {100 * matrix.miou():.2f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("set", metavar="DATA:SPLIT")
    parser.add_argument("--served", action="store_true", help="also the embedded default's labels")
    parser.add_argument("--limit", type=int, default=None)
    args = parser.parse_args()
    root, split = args.set.split(":")
    samples = list_samples(Path(root), split)[: args.limit]
    side_bands, inside = BANDS, ~IN_CIRCLE & ~BANDS
    oracle = {name: ConfusionMatrix(NUM_CLASSES) for name in RULES}
    served = {"side bands": ConfusionMatrix(NUM_CLASSES), "blind, in the canvas": ConfusionMatrix(NUM_CLASSES)}
    predictor = None
    if args.served:
        from model.predictor import Predictor

        predictor = Predictor.load(None, runtime="torch")
    for sample in samples:
        truth = window(np.asarray(Image.open(sample.label)))
        for name, rule in RULES.items():
            oracle[name].update(truth, rule(truth), side_bands)
        if predictor is not None:
            labels = served_labels(predictor, window(np.asarray(Image.open(sample.image).convert("RGB"))))
            served["side bands"].update(truth, labels, side_bands)
            served["blind, in the canvas"].update(truth, labels, inside)
    print(f"{len(samples)} frames of {args.set}, cut to {SIDE}×{HEIGHT} with r = {RADIUS:g} px; side bands "
          f"{100 * side_bands.mean():.1f} % of the frame\n")  # fmt: skip
    print("| oracle: true canvas labels extended by | pixel accuracy % | mIoU % |\n|---|---:|---:|")
    print("\n".join(row(name, matrix) for name, matrix in oracle.items()))
    if predictor is not None:
        print("\n| the embedded default's labels, over | pixel accuracy % | mIoU % |\n|---|---:|---:|")
        print("\n".join(row(name, matrix) for name, matrix in served.items()))


if __name__ == "__main__":
    main()
