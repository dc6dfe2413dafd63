"""Real photographs: CIEDE2000, image-only folders, seeded lens geometry, the real-photo set, domain
randomisation and the label-free texture stream."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from model.data.derive import derive
from model.data.distortion import FisheyeDistortion, void_free_fov_fill
from model.data.lens import LensVariation
from model.evaluate import evaluate_baseline, evaluate_predictor, format_table
from model.metrics import CompletionMeter, ciede2000, image_scores


# --- CIEDE2000 ------------------------------------------------------------------------------------
def test_ciede2000_matches_scikit_image_over_the_blind_area() -> None:
    from skimage.color import deltaE_ciede2000, rgb2lab

    rng = np.random.default_rng(0)
    reference = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    prediction = np.clip(reference.astype(int) + rng.integers(-40, 40, reference.shape), 0, 255).astype(np.uint8)
    blind = np.zeros((40, 50), bool)
    blind[:, 35:] = True
    expected = deltaE_ciede2000(rgb2lab(reference), rgb2lab(prediction))[blind].mean()
    assert ciede2000(reference, prediction, blind) == pytest.approx(expected, rel=1e-9)
    assert ciede2000(reference, reference, blind) == 0.0
    meter = CompletionMeter()
    meter.update(reference, prediction, None, None, blind)
    assert meter.summary()["ciede2000_blind"] == pytest.approx(expected, rel=1e-9)
    assert "ciede2000_blind" not in image_scores(reference, prediction, blind)  # the service's quality keys stay


def test_a_red_continued_in_grey_costs_more_colour_error_than_a_darker_red() -> None:
    red = np.zeros((16, 16, 3), np.uint8)
    red[:] = (200, 30, 30)
    grey = np.full_like(red, 110)
    darker = (red * 0.8).astype(np.uint8)
    assert ciede2000(red, grey) > 3 * ciede2000(red, darker)


def test_the_meter_scores_image_only_samples_without_labels() -> None:
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    blind = np.zeros((32, 32), bool)
    blind[:4] = True
    meter = CompletionMeter()
    meter.update(image, image // 2, None, None, blind)
    summary = meter.summary()
    assert summary["count"] == 1 and summary["ciede2000_blind"] > 0
    assert summary["miou"] is None and summary["miou_beyond_fov"] is None and summary["pixel_accuracy"] is None


# --- geometry -------------------------------------------------------------------------------------
def test_default_geometry_keeps_its_manifest_record() -> None:
    assert set(FisheyeDistortion().as_dict()) == {"k1", "k2", "k3", "k4", "size", "fov_fill", "interpolation"}
    assert "circle_radius" in FisheyeDistortion(circle_radius=1.2).as_dict()


def test_a_circle_larger_than_the_frame_is_clipped_and_its_mask_is_outside_it() -> None:
    distortion = FisheyeDistortion(size=64, circle_radius=1.3, circle_dx=0.1)
    circle = distortion.fov_circle()
    assert (circle.cx, circle.cy, circle.r) == pytest.approx((35.2, 32.0, 41.6))
    ys, xs = np.mgrid[0:64, 0:64] + 0.5
    outside = np.hypot(xs - circle.cx, ys - circle.cy) > circle.r
    assert np.array_equal(distortion.blind_mask() > 0, outside)
    assert outside.any() and not outside[:, 20:50].any()  # only the corners are blind


def test_clip_bands_are_blind_but_keep_their_image() -> None:
    distortion = FisheyeDistortion(size=64, clip_left=0.25)
    image = np.full((100, 200, 3), 120, np.uint8)
    fisheye, _, mask = distortion.apply(image)
    assert (mask[:, :16] == 255).all() and (mask[28:36, 16:48] == 0).all()
    assert (fisheye[28:36, 4:12] == 120).all()  # ground truth beyond the sensor's edge is kept


def test_lens_draws_are_seeded_per_stem_and_valid() -> None:
    lens = LensVariation(seed=3)
    base = FisheyeDistortion(size=128)
    first = lens.draw(base, "astronaut", 512, 400)
    assert first == lens.draw(base, "astronaut", 512, 400)
    assert first != lens.draw(base, "coffee", 512, 400)
    assert first != LensVariation(seed=4).draw(base, "astronaut", 512, 400)
    radii = [lens.draw(base, f"s{k}", 512, 400).circle_radius for k in range(40)]
    assert min(radii) < 1.0 < max(radii)  # small circles and circles clipped by the frame
    canvas = LensVariation(seed=3, geometry="canvas").draw(base, "x", 1024, 512)
    assert (canvas.circle_radius, canvas.circle_dx) == (1.0, 0.0)


def test_void_free_fill_leaves_no_pixel_without_ground_truth() -> None:
    distortion = FisheyeDistortion(size=96, circle_radius=0.85, circle_dx=-0.08, circle_dy=0.05)
    fill = void_free_fov_fill(distortion, 300, 200)
    source = np.full((200, 300, 3), 200, np.uint8)
    ok, _, _ = FisheyeDistortion(**{**distortion.__dict__, "fov_fill": fill}).apply(source)
    assert (ok > 0).all()
    too_wide, _, _ = FisheyeDistortion(**{**distortion.__dict__, "fov_fill": fill * 1.1}).apply(source)
    assert (too_wide == 0).all(axis=2).any()


# --- image-only folders ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def photo_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("photos")
    rng = np.random.default_rng(5)
    (root / "images").mkdir()
    for name in ("one", "two"):
        yy, xx = np.mgrid[0:90, 0:120]
        image = np.stack([xx * 2, yy * 2, np.full_like(xx, 90)], -1) + rng.integers(0, 20, (90, 120, 3))
        Image.fromarray(np.clip(image, 0, 255).astype(np.uint8)).save(root / "images" / f"{name}.png")
    return root


def test_an_image_only_folder_derives_images_and_masks_only(photo_folder: Path, tmp_path: Path) -> None:
    manifest = derive(photo_folder, tmp_path / "out", "folder", FisheyeDistortion(size=64), splits=("test",),
                      progress=False, lens=LensVariation(seed=0), variants=2)  # fmt: skip
    files = sorted(p.name for p in (tmp_path / "out" / "test" / "folder").iterdir())
    assert files == [f"{n}-v{k}_{s}.png" for n in ("one", "two") for k in (0, 1) for s in ("leftImg8bit", "mask")]
    assert manifest["splits"]["test"]["image_only"] == 4
    entry = manifest["files"][0]
    assert entry["source_label"] is None and "class_pixels" not in entry and entry["fov_circle"]["r"] > 0
    again = derive(photo_folder, tmp_path / "out", "folder", FisheyeDistortion(size=64), splits=("test",),
                   progress=False, lens=LensVariation(seed=0), variants=2)  # fmt: skip
    assert again["files"] == manifest["files"]  # resumed: same records


def test_a_labelled_folder_still_needs_every_label(photo_folder: Path, tmp_path: Path) -> None:
    from model.data import DatasetError

    labelled = tmp_path / "labelled"
    (labelled / "images").mkdir(parents=True)
    (labelled / "labels").mkdir()
    for image in (photo_folder / "images").iterdir():
        (labelled / "images" / image.name).write_bytes(image.read_bytes())
    with pytest.raises(DatasetError, match="no label for"):
        derive(labelled, tmp_path / "out", "folder", FisheyeDistortion(size=64), progress=False)


def test_evaluate_scores_image_only_sets_with_label_columns_na(photo_folder, tmp_path, compact_weights) -> None:
    data = tmp_path / "set"
    derive(photo_folder, data, "folder", FisheyeDistortion(size=64), splits=("test",), progress=False,
           lens=LensVariation(seed=1))  # fmt: skip
    baseline = evaluate_baseline(data, "navier-stokes", split="test", progress=False, outputs=tmp_path / "ns")
    assert baseline["name"] == "navier-stokes" and baseline["count"] == 2 and baseline["miou"] is None
    assert baseline["ciede2000_blind"] > 0 and (tmp_path / "ns" / "one_completed.png").is_file()
    model = evaluate_predictor(data, compact_weights, split="test", progress=False, device="cpu")
    assert model["count"] == 2 and model["psnr_blind"] is not None and model["miou"] is None
    row = format_table([baseline]).splitlines()[2]
    assert row.startswith("| navier-stokes |") and "n/a" in row


# --- the real-photo set ---------------------------------------------------------------------------
def test_every_colour_photograph_of_skimage_is_in_the_set_or_excluded_for_a_reason() -> None:
    import skimage.data

    from model.data.realphoto import PHOTOGRAPHS

    excluded = {"cat": "same picture as chelsea", "colorwheel": "graphic", "logo": "graphic"}
    colour = set()
    for name in skimage.data.__all__:
        loader = getattr(skimage.data, name)
        if name in ("download_all", "file_hash", "lbp_frontal_face_cascade_filename", "binary_blobs"):
            continue
        try:
            image = loader()
        except (Exception, pytest.skip.Exception):  # not in the wheel (under pytest it skips) or needs arguments
            continue
        if isinstance(image, tuple):
            name, image = f"{name}:0", image[0]
        if getattr(image, "ndim", 0) == 3 and image.shape[2] in (3, 4):
            colour.add(name)
    covered = set(PHOTOGRAPHS) | set(excluded) | {"motorcycle_left"}
    assert colour - {"stereo_motorcycle:0"} <= covered
    assert "stereo_motorcycle:0" in colour and "motorcycle_left" in PHOTOGRAPHS


def test_the_real_photo_set_regenerates_bit_for_bit(tmp_path: Path) -> None:
    from model.data.realphoto import PHOTOGRAPHS, build_realphoto_set

    first = build_realphoto_set(tmp_path / "a", variants=2, size=64, progress=False)
    build_realphoto_set(tmp_path / "b", variants=2, size=64, progress=False)
    assert first["count"] == 2 * len(PHOTOGRAPHS) == 16
    assert (tmp_path / "a" / "manifest.json").read_bytes() == (tmp_path / "b" / "manifest.json").read_bytes()
    radii = [f["distortion"].get("circle_radius", 1.0) for f in first["files"]]
    assert 1.0 in radii and max(radii) > 1.1  # inscribed circles and circles clipped by the frame
    for entry in first["files"]:  # the service's canvas (the circle's bounding square) covers the frame
        c = entry["fov_circle"]
        assert c["cx"] - c["r"] <= 1e-6 and c["cy"] - c["r"] <= 1e-6 and c["cx"] + c["r"] >= 64 - 1e-6
    for entry in first["files"]:  # void-free: every blind pixel has ground truth
        image = np.asarray(Image.open(tmp_path / "a" / "test" / "folder" / f"{entry['stem']}_leftImg8bit.png"))
        assert not (image == 0).all(axis=2).all()


# --- domain randomisation and the texture stream --------------------------------------------------
# sha256 of render(seed) with the generator as it was before randomisation existed (OpenCV 4.x)
GOLDEN_RENDERS = {
    0: ("7eeb71076ff99cba501d385a7b2509bcd8b6798cca91001183b00ff61bade2d3",
        "bf3bcbfff6a416935469d7f892c8cac72f8105e4c54fbfd41e27e3592dfaefc0"),
    1_000_000: ("c9484321068a5174ed9fec651a4fd44d31e8882d772d805986e15b1d526f72e0",
                "551cf1a2f97d08ef432c40351f6895bdf9de8a8a077f6f476cf2dff3a6d8510a"),
}  # fmt: skip
GOLDEN_TINY_MANIFEST = "eb911e55760add6e6a499c48690ff3dc5e096872931b5ce5731b7dcb2a86bc33"


def _sha(array: np.ndarray) -> str:
    return hashlib.sha256(array.tobytes()).hexdigest()


@pytest.mark.parametrize("seed", sorted(GOLDEN_RENDERS))
def test_scenes_without_randomisation_are_unchanged(seed: int) -> None:
    from model.data.synthstreet import render

    image, label = render(seed)
    assert (_sha(image), _sha(label)) == GOLDEN_RENDERS[seed]


def test_synthstreet_bf_without_randomisation_writes_the_same_manifest(tmp_path: Path) -> None:
    from model.data.synthesize import synthesize_derived

    runs = [("train", 2, 0), ("val", 1, 1_000_000)]
    synthesize_derived(tmp_path, runs, FisheyeDistortion(size=128), progress=False)
    assert hashlib.sha256((tmp_path / "manifest.json").read_bytes()).hexdigest() == GOLDEN_TINY_MANIFEST


def test_randomisation_changes_the_image_not_the_scene_and_is_seeded() -> None:
    from model.data.synthstreet import DomainRandomisation, render

    plain, label = render(3, 256, 128)
    randomised, randomised_label = render(3, 256, 128, DomainRandomisation())
    again, _ = render(3, 256, 128, DomainRandomisation())
    other, _ = render(4, 256, 128, DomainRandomisation())
    assert np.array_equal(label, randomised_label) and np.array_equal(randomised, again)
    assert np.abs(plain.astype(int) - randomised).mean() > 5 and not np.array_equal(other[:128, :128], again)


def test_randomised_synthstreet_bf_varies_the_lens_and_regenerates(tmp_path: Path) -> None:
    from model.data.synthesize import synthesize_derived
    from model.data.synthstreet import DomainRandomisation

    lens = LensVariation(seed=0, geometry="canvas", clip_probability=1.0)
    kwargs = {"progress": False, "randomisation": DomainRandomisation(), "lens": lens, "width": 256, "height": 128}
    first = synthesize_derived(tmp_path / "a", [("train", 3, 0)], FisheyeDistortion(size=64), **kwargs)
    synthesize_derived(tmp_path / "b", [("train", 3, 0)], FisheyeDistortion(size=64), **kwargs)
    assert (tmp_path / "a" / "manifest.json").read_bytes() == (tmp_path / "b" / "manifest.json").read_bytes()
    assert len({json.dumps(f["distortion"], sort_keys=True) for f in first["files"]}) == 3
    assert all(any(f["distortion"].get(k) for k in ("clip_left", "clip_top", "clip_right", "clip_bottom"))
               for f in first["files"])  # fmt: skip
    assert first["source"]["randomisation"]["jpeg_probability"] == 0.5


def test_the_texture_stream_is_image_only_seeded_and_resumable(tmp_path: Path) -> None:
    from model.data.dataset import FisheyeDataset
    from model.data.texture_stream import render_texture, texture_derived

    assert np.array_equal(render_texture(5, 128, 64), render_texture(5, 128, 64))
    assert not np.array_equal(render_texture(5, 128, 64), render_texture(6, 128, 64))
    manifest = texture_derived(tmp_path, 3, seed=10, distortion=FisheyeDistortion(size=64), width=128, height=64,
                               progress=False)  # fmt: skip
    assert manifest["splits"]["train"]["image_only"] == 3
    item = FisheyeDataset(tmp_path, "train")[0]
    assert item["labelled"] is False and bool((item["label"] == 255).all())
    before = (tmp_path / "manifest.json").read_bytes()
    texture_derived(tmp_path, 3, seed=10, distortion=FisheyeDistortion(size=64), width=128, height=64, progress=False)
    assert (tmp_path / "manifest.json").read_bytes() == before
