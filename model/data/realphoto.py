"""The real-photograph evaluation set: every colour photograph scikit-image ships, as fisheye frames.

Nobody trains or tunes on it: it exists so a model's numbers on SynthStreet can be checked against
photographs (people, animals, objects, a rocket, a street-like scene, microscopy, the sky, a retina).
It is image-only (photographs have no labels), so evaluation reports the image metrics: PSNR,
SSIM and CIEDE2000 over the blind area.

``build_realphoto_set(OUT)`` (CLI: ``fishdreamer realphoto-set OUT``) regenerates it bit for bit:
1. writes each photograph of ``PHOTOGRAPHS`` to ``OUT/source/images/<name>.png`` (lossless);
2. derives ``OUT/test/folder/<name>-v<k>_*.png`` with ``derive --layout folder`` and a seeded
   per-sample lens in frame geometry (``model.data.lens``): varied k1…k4; a third of the circles
   inscribed (the release's geometry), the others off-centre and clipped by the frame, with varied
   radii; a FoV fill fitted so every output pixel has ground truth.

Which images count (scikit-image 0.26's ``skimage.data``, only what ships with the wheel; nothing
is downloaded): the colour photographs below. Left out: ``cat`` (the same picture as ``chelsea``),
``stereo_motorcycle``'s right view (the left view's scene again), ``colorwheel`` and ``logo``
(graphics, not photographs), every greyscale image, and ``skin`` / ``lily`` / ``eagle`` (not in the
wheel: they need a download). No other package's images are used, for anything.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from model.data import DatasetError
from model.data.derive import derive
from model.data.distortion import FisheyeDistortion
from model.data.lens import LensVariation
from model.data.pngio import encode_png, write_atomic

SPLIT = "test"
DEFAULT_VARIANTS = 3  # lens draws per photograph
DEFAULT_SEED = 16


def _stereo_left():
    import skimage.data

    return skimage.data.stereo_motorcycle()[0]


def _loader(name: str) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        import skimage.data

        return getattr(skimage.data, name)()

    return load


PHOTOGRAPHS: dict[str, Callable[[], np.ndarray]] = {
    "astronaut": _loader("astronaut"),
    "chelsea": _loader("chelsea"),
    "coffee": _loader("coffee"),
    "hubble_deep_field": _loader("hubble_deep_field"),
    "immunohistochemistry": _loader("immunohistochemistry"),
    "motorcycle_left": _stereo_left,
    "retina": _loader("retina"),
    "rocket": _loader("rocket"),
}


def realphoto_lens(seed: int = DEFAULT_SEED) -> LensVariation:
    """The set's geometry: a third inscribed (the release's), the rest off-centre circles clipped by the frame.

    Circles smaller than the frame are left out on purpose: the service completes the circle's
    bounding square only (frame pixels beyond it stay black, ``uncovered_fraction``), which would
    score that crop instead of the completion.
    """
    return LensVariation(
        seed=seed, geometry="frame", radius=(1.0, 1.35), offset=0.08, void_free=True, inscribed_probability=1 / 3,
        cover_frame=True,
    )  # fmt: skip


def export_photographs(source: Path) -> list[Path]:
    """Write every photograph to ``source/images/<name>.png``; returns the paths."""
    paths = []
    for name, load in PHOTOGRAPHS.items():
        image = np.asarray(load())
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise DatasetError(f"skimage.data {name} is {image.shape} {image.dtype}, not an RGB uint8 photograph")
        path = Path(source) / "images" / f"{name}.png"
        write_atomic(path, encode_png(image, rgb=True))
        paths.append(path)
    return paths


def build_realphoto_set(
    out: Path, variants: int = DEFAULT_VARIANTS, seed: int = DEFAULT_SEED, size: int = 512, workers: int = 1,
    progress: bool = True,
) -> dict[str, object]:  # fmt: skip
    """Export the photographs and derive the set into ``out``; returns the manifest."""
    out = Path(out)
    source = out / "source"
    export_photographs(source)
    record = {"path": "source", "layout": "folder", "photographs": "skimage.data", "names": list(PHOTOGRAPHS)}
    return derive(
        source, out, "folder", FisheyeDistortion(size=size), workers, splits=(SPLIT,), progress=progress,
        source_record=record, lens=realphoto_lens(seed), variants=variants,
    )  # fmt: skip
