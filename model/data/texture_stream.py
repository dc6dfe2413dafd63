"""TextureStream-BF: the label-free training stream of procedural images with natural-image statistics.

Image-only fisheye frames for the image-completion losses (never for segmentation): dead-leaves
images, 1/f-spectrum noise and horizon-split mixtures of the two, with SynthStreet's camera
photometry (``model.data.synthstreet.randomise``), derived with a seeded per-sample lens
(``model.data.lens``, canvas geometry: varied k1…k4 and FoV fill, sometimes clipped bands). Such
images are known to teach low-level continuation that transfers to real photographs; none of them
is a photograph.

Sample ``k`` of a run with base seed ``S`` is rendered from seed ``S + k`` and named
``texture_<S + k:08d>``; output is bit for bit a function of the seed and resumable like SynthStreet-BF.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from model.data import DatasetError
from model.data.derive import DeriveJob, check_previous_parameters, derive_arrays, existing_record, write_manifest
from model.data.distortion import FisheyeDistortion
from model.data.layouts import SourcePair
from model.data.lens import LensVariation
from model.data.parallel import run_parallel
from model.data.synthstreet.randomise import DomainRandomisation, dead_leaves, photometric, pink_noise

CITY = "texture"
GENERATOR_VERSION = 1
TEXTURE_STREAM = 0x7E47_0BF5
DEFAULT_WIDTH, DEFAULT_HEIGHT = 1024, 512
KINDS = ("dead-leaves", "pink", "horizon")


def _pink_image(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    fields = pink_noise(rng, height, width, 3, exponent=float(rng.uniform(1.0, 2.0)))
    base = rng.uniform(40, 215, 3).astype(np.float32)
    contrast = rng.uniform(15, 60, 3).astype(np.float32)
    mix = np.eye(3, dtype=np.float32) * 0.4 + 0.6  # correlated channels: mostly luminance
    return base + (fields @ mix) * contrast


def render_texture(seed: int, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT) -> np.ndarray:
    """One procedural image, RGB uint8 [height, width, 3]."""
    rng = np.random.default_rng([seed, TEXTURE_STREAM])
    kind = KINDS[int(rng.integers(0, len(KINDS)))]
    if kind == "dead-leaves":
        image = dead_leaves(rng, height, width).astype(np.float32)
        image = cv2.GaussianBlur(image, (0, 0), float(rng.uniform(0.3, 1.5)))
    elif kind == "pink":
        image = _pink_image(rng, height, width)
    else:  # a tilted horizon: two textures meet, as sky and ground or wall and floor do
        top, bottom = _pink_image(rng, height, width), dead_leaves(rng, height, width).astype(np.float32)
        if rng.random() < 0.5:
            top, bottom = bottom, top
        ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
        slope = float(rng.uniform(-0.3, 0.3))
        horizon = height * float(rng.uniform(0.3, 0.7)) + slope * (xs - width / 2)
        below = (ys > horizon)[..., None]
        image = np.where(below, bottom, top)
    return photometric(rng, image, DomainRandomisation())


def sample_stem(seed: int) -> str:
    return f"{CITY}_{seed:08d}"


@dataclass(frozen=True)
class TextureJob:
    derive: DeriveJob
    width: int
    height: int


def _texture_one(job: TextureJob, item: tuple[str, int]) -> dict[str, object]:
    split, seed = item
    stem = sample_stem(seed)
    pair = SourcePair(job.derive.source_root / f"{stem}.png", None, "trainIds", split, CITY, stem)
    done = existing_record(job.derive, pair)
    if done is not None:
        return done
    return derive_arrays(job.derive, pair, render_texture(seed, job.width, job.height), None)


def texture_derived(
    out: Path,
    count: int,
    seed: int = 0,
    split: str = "train",
    distortion: FisheyeDistortion | None = None,
    lens: LensVariation | None = None,
    workers: int = 1,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    progress: bool = True,
) -> dict[str, object]:
    """Render and derive ``count`` image-only frames from seeds ``seed..seed+count-1`` into ``out/split``."""
    if count < 1 or seed < 0:
        raise DatasetError(f"count must be >= 1 and seed >= 0, got {count} and {seed}")
    out = Path(out)
    distortion = distortion or FisheyeDistortion()
    lens = lens if lens is not None else LensVariation(seed=0, geometry="canvas", fov_fill=(0.7, 1.0))
    check_previous_parameters(out, distortion, lens)
    job = TextureJob(DeriveJob(out, out / "source", distortion, lens, (width, height)), width, height)
    items = [(split, seed + k) for k in range(count)]
    records = list(run_parallel(partial(_texture_one, job), items, workers, "texture-bf", progress))
    source = {
        "path": "source", "layout": "generated", "generator": "texture-stream",
        "generator_version": GENERATOR_VERSION, "width": width, "height": height,
        "runs": [{"split": split, "count": count, "seed": seed}],
    }  # fmt: skip
    return write_manifest(records, source, distortion, out, lens)
