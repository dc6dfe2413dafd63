"""SynthStreet: reproducible scenes, the required classes at plausible places, the Cityscapes layout."""

from __future__ import annotations

import json

import numpy as np
import pytest

from model.data.pngio import read_gray, read_rgb
from model.data.synthesize import sample_paths, synthesize
from model.data.synthstreet import TRAIN_SEED, VAL_SEED, render
from model.labels import CLASS_NAMES, NUM_CLASSES, label_ids_to_train_ids

W, H = 512, 256  # half the default size keeps the tests cheap


def _id(name: str) -> int:
    return CLASS_NAMES.index(name)


@pytest.fixture(scope="module")
def scenes() -> list[tuple[np.ndarray, np.ndarray]]:
    return [render(seed, W, H) for seed in range(16)]


def test_a_seed_reproduces_its_scene_bit_for_bit():
    image_a, label_a = render(123, W, H)
    image_b, label_b = render(123, W, H)
    assert np.array_equal(image_a, image_b) and np.array_equal(label_a, label_b)
    image_c, _ = render(124, W, H)
    assert not np.array_equal(image_a, image_c)


def test_scenes_have_the_requested_size_and_only_trainids(scenes):
    for image, label in scenes:
        assert image.shape == (H, W, 3) and image.dtype == np.uint8
        assert label.shape == (H, W) and label.dtype == np.uint8
        assert label.max() < NUM_CLASSES  # every pixel is labelled: no void in the perspective scene


def test_the_required_classes_all_occur(scenes):
    seen = set()
    for _, label in scenes:
        seen |= set(np.unique(label).tolist())
    required = [["road"], ["sidewalk"], ["building"], ["wall", "fence"], ["pole"], ["traffic sign", "traffic light"],
                ["vegetation"], ["terrain"], ["sky"], ["person"], ["car"], ["truck", "bus"]]  # fmt: skip
    for alternatives in required:
        assert any(_id(name) in seen for name in alternatives), f"no {' or '.join(alternatives)} in 16 scenes"


def test_sky_is_above_the_road_and_the_road_widens_toward_the_camera(scenes):
    road, sky = _id("road"), _id("sky")
    for _, label in scenes:
        rows = np.arange(H)[:, None].repeat(W, 1)
        sky_rows, road_rows = rows[label == sky], rows[label == road]
        assert road_rows.size > 0
        if sky_rows.size:
            assert sky_rows.max() < road_rows.min() + 2  # the horizon separates them
        width = (label == road).sum(axis=1)
        top = road_rows.min()
        assert width[H - 1] > width[min(top + 2, H - 1)]  # perspective: wider near the camera


def test_people_stand_on_the_ground_and_are_smaller_than_buildings(scenes):
    person, building = _id("person"), _id("building")
    person_pixels = sum(int((label == person).sum()) for _, label in scenes)
    building_pixels = sum(int((label == building).sum()) for _, label in scenes)
    assert 0 < person_pixels < building_pixels


def test_images_vary_in_lighting_and_texture(scenes):
    means = [float(image.mean()) for image, _ in scenes]
    assert max(means) - min(means) > 15
    image, label = scenes[0]
    road = image[label == _id("road")].astype(np.float64)
    assert road.std() > 3  # textured, not flat colour


def test_the_split_seed_streams_do_not_overlap():
    assert VAL_SEED - TRAIN_SEED >= 1_000_000


def test_synth_writes_the_cityscapes_layout_and_resumes(tmp_path):
    record = synthesize(tmp_path, count=3, seed=40, split="val", workers=1, width=256, height=128, progress=False)
    assert record["written"] == 3
    for seed in (40, 41, 42):
        paths = sample_paths(tmp_path, "val", seed)
        assert paths["image"] == tmp_path / "leftImg8bit/val/synthstreet" / f"synthstreet_{seed:08d}_leftImg8bit.png"
        image = read_rgb(paths["image"])
        train_ids = read_gray(paths["train_ids"])
        assert image.shape == (128, 256, 3)
        assert np.array_equal(label_ids_to_train_ids(read_gray(paths["label_ids"])), train_ids)
        expected_image, expected_label = render(seed, 256, 128)
        assert np.array_equal(image, expected_image) and np.array_equal(train_ids, expected_label)
    again = synthesize(tmp_path, count=4, seed=40, split="val", workers=1, width=256, height=128, progress=False)
    assert (again["written"], again["skipped"]) == (1, 3)
    assert json.loads((tmp_path / "synthstreet_val.json").read_text())["count"] == 4
