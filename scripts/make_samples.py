"""Regenerate the demo page's bundled sample frames (service/static/samples/) from SynthStreet.

Each sample is a held-out (validation-stream) SynthStreet scene put through the same per-sample
derivation as ``model.data.derive`` (``FisheyeDistortion.apply`` with the defaults, at 448 px), with
the blind area outside the FoV circle blacked out as a camera delivers it.
Beside it, ``truth/`` holds the complete fisheye image and its trainId label map, which the page can
send as ground truth for the quality metrics. Same seeds → same files.

    scripts/make_samples            # or: .venv/bin/python scripts/make_samples.py [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # run from a checkout without installing

from model.data.distortion import FisheyeDistortion  # noqa: E402
from model.data.synthstreet import VAL_SEED, render  # noqa: E402

DEFAULT_OUT = REPO / "service" / "static" / "samples"
# Validation-stream scenes picked for variety: people on a crosswalk, a tall urban street, buses by a
# park, a truck at dusk.
SAMPLE_SEEDS = (VAL_SEED + 2, VAL_SEED + 3, VAL_SEED + 6, VAL_SEED + 7)
SAMPLE_SIZE = 448  # px square; the service resizes to the model's 512
JPEG_QUALITY = 90  # keeps each frame near 30 KB (a PNG of this noise-textured scene is ~170 KB)


def sample_name(seed: int) -> str:
    return f"synthstreet_{seed:08d}"  # the stem model.data.synthesize gives the same scene


def make_sample(seed: int, size: int = SAMPLE_SIZE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(input with the blind area black, the complete fisheye image, its trainId labels; 255 = void)."""
    image, label = render(seed)
    complete, fisheye_label, blind_mask = FisheyeDistortion(size=size).apply(image, label)
    observed = complete.copy()
    observed[blind_mask > 0] = 0
    return observed, complete, fisheye_label


def write_samples(out_dir: Path, seeds: tuple[int, ...] = SAMPLE_SEEDS) -> list[Path]:
    truth_dir = out_dir / "truth"
    truth_dir.mkdir(parents=True, exist_ok=True)
    for stale in [*out_dir.glob("synthstreet[-_]*"), *truth_dir.glob("synthstreet[-_]*")]:
        stale.unlink()
    written = []
    for seed in seeds:
        observed, complete, label = make_sample(seed)
        name = sample_name(seed)
        targets = {
            out_dir / f"{name}.jpg": observed,
            truth_dir / f"{name}.image.jpg": complete,
            truth_dir / f"{name}.label.png": label,
        }
        for path, array in targets.items():
            if path.suffix == ".png":
                Image.fromarray(array).save(path, optimize=True)
            else:
                Image.fromarray(array).save(path, quality=JPEG_QUALITY, subsampling=0, optimize=True)
            written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default {DEFAULT_OUT.relative_to(REPO)}")
    args = parser.parse_args(argv)
    for path in write_samples(args.out):
        print(f"{path.stat().st_size / 1024:6.1f} KB  {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
