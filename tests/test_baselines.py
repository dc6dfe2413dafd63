"""Classical baselines: the image completers fill only the blind area; the ring tables fit, predict,
save and load."""

from __future__ import annotations

import math

import numpy as np
import pytest

from model.baselines import (
    BaselineError,
    PolarMajority,
    inpaint_opencv,
    parse_baseline,
    polar_cells,
    radial_extension,
)
from model.data.distortion import FisheyeDistortion
from model.frame import FovCircle
from model.labels import CLASS_NAMES, VOID

SIZE = 64
CIRCLE = FovCircle(SIZE / 2, SIZE / 2, SIZE / 2)
BLIND = FisheyeDistortion(size=SIZE).blind_mask() > 0


def _angular_image() -> np.ndarray:
    """Colour depends on the angle around the centre only."""
    ys, xs = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    angle = np.arctan2(ys - SIZE / 2, xs - SIZE / 2)
    hue = ((angle + math.pi) / (2 * math.pi) * 255).astype(np.uint8)
    return np.stack([hue, 255 - hue, np.full_like(hue, 90)], axis=2)


def test_radial_extension_copies_the_rim_along_each_ray():
    image = _angular_image()
    observed = np.where(BLIND[..., None], 0, image).astype(np.uint8)
    completed = radial_extension(observed, BLIND, CIRCLE)
    assert np.array_equal(completed[~BLIND], image[~BLIND])  # observed pixels kept exactly
    # away from the ±π seam of the hue, a blind pixel has its ray's colour
    ys, xs = np.nonzero(BLIND)
    angle = np.arctan2(ys + 0.5 - SIZE / 2, xs + 0.5 - SIZE / 2)
    away = np.abs(np.abs(angle) - math.pi) > 0.3
    error = np.abs(completed[ys, xs].astype(int) - image[ys, xs].astype(int))[away]
    assert error.max() <= 12


@pytest.mark.parametrize("method", ["telea", "navier-stokes"])
def test_opencv_inpainting_fills_only_the_blind_area(method):
    image = np.full((SIZE, SIZE, 3), (40, 120, 200), dtype=np.uint8)
    observed = np.where(BLIND[..., None], 0, image).astype(np.uint8)
    completed = inpaint_opencv(observed, BLIND, method)
    assert np.array_equal(completed[~BLIND], image[~BLIND])
    assert np.abs(completed[BLIND].astype(int) - (40, 120, 200)).max() <= 3  # a flat scene extends flat


def test_unknown_inpainting_method_is_refused():
    with pytest.raises(BaselineError):
        inpaint_opencv(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), bool), "patchmatch")


def _sky_over_road() -> np.ndarray:
    label = np.zeros((SIZE, SIZE), dtype=np.uint8)  # road
    label[: SIZE // 2] = CLASS_NAMES.index("sky")
    label[:4, :4] = VOID  # void is never the majority
    return label


def test_polar_majority_learns_sky_above_road_below():
    table = PolarMajority.fit([(_sky_over_road(), CIRCLE)] * 3, rings=4, sectors=8)
    predicted = table.predict(SIZE, SIZE, CIRCLE)
    sky = CLASS_NAMES.index("sky")
    assert predicted[2, SIZE // 2] == sky and predicted[SIZE - 3, SIZE // 2] == 0
    assert predicted[1, 1] == sky  # the void corner's cell still predicts a class
    assert VOID not in np.unique(predicted)


def test_ring_majority_predicts_one_class_per_ring():
    label = _sky_over_road()
    label[SIZE // 2 - 4 : SIZE // 2 + 4, SIZE // 2 - 4 : SIZE // 2 + 4] = CLASS_NAMES.index("car")
    table = PolarMajority.fit([(label, CIRCLE)], rings=8, sectors=1)
    predicted = table.predict(SIZE, SIZE, CIRCLE)
    cells = polar_cells(SIZE, SIZE, CIRCLE, 8, 1)
    for cell in np.unique(cells):
        assert len(np.unique(predicted[cells == cell])) == 1
    assert predicted[SIZE // 2, SIZE // 2] == CLASS_NAMES.index("car")


def test_a_table_survives_json(tmp_path):
    table = PolarMajority.fit([(_sky_over_road(), CIRCLE)], rings=4, sectors=8)
    table.save(tmp_path / "table.json")
    loaded = PolarMajority.load(tmp_path / "table.json")
    assert np.array_equal(loaded.counts, table.counts)
    assert np.array_equal(loaded.predict(SIZE, SIZE, CIRCLE), table.predict(SIZE, SIZE, CIRCLE))
    (tmp_path / "bad.json").write_text('{"format": "something else"}')
    with pytest.raises(BaselineError, match="not a majority table"):
        PolarMajority.load(tmp_path / "bad.json")


def test_fitting_needs_labelled_pixels():
    with pytest.raises(BaselineError, match="no labelled pixels"):
        PolarMajority.fit([(np.full((8, 8), VOID, np.uint8), FovCircle(4, 4, 4))], rings=2, sectors=1)


@pytest.mark.parametrize(
    ("name", "image", "segmenter"),
    [
        ("telea", "telea", "ring-majority"),
        ("navier-stokes+polar-majority", "navier-stokes", "polar-majority"),
        ("ring-majority", "radial", "ring-majority"),
        ("Radial", "radial", "ring-majority"),
    ],
)
def test_baseline_names(name, image, segmenter):
    spec = parse_baseline(name)
    assert (spec.image, spec.segmenter) == (image, segmenter)


def test_an_unknown_baseline_lists_the_valid_ones():
    with pytest.raises(BaselineError, match="telea, navier-stokes, radial"):
        parse_baseline("lama")
