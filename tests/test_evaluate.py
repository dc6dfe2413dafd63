"""evaluate: baselines and a real (small, untrained) model over a tiny SynthStreet-BF set."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model.data.distortion import FisheyeDistortion
from model.data.synthesize import synthesize_derived
from model.evaluate import circle_from_mask, evaluate_baseline, evaluate_predictor, format_table
from service.cli import main as cli

SIZE = 128  # the native size of the conftest's compact test weights
KEYS = {"psnr", "ssim", "fid", "miou", "psnr_blind", "ssim_blind", "miou_in_fov", "miou_beyond_fov", "count"}


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synthstreet-bf")
    runs = [("train", 4, 0), ("val", 2, 1_000_000)]
    synthesize_derived(out, runs, FisheyeDistortion(size=SIZE), width=256, height=128, progress=False)
    return out


def test_circle_from_mask_recovers_the_inscribed_circle():
    blind = FisheyeDistortion(size=SIZE).blind_mask() > 0
    circle = circle_from_mask(blind)
    assert abs(circle.cx - SIZE / 2) < 0.01 and abs(circle.cy - SIZE / 2) < 0.01 and abs(circle.r - SIZE / 2) < 0.5


@pytest.mark.parametrize("name", ["telea", "navier-stokes", "radial+polar-majority"])
def test_baselines_produce_every_column(data, name):
    result = evaluate_baseline(data, name, progress=False)
    assert set(result) >= KEYS and result["count"] == 2 and result["fid"] is None
    assert 5 < result["psnr_blind"] < result["psnr"] < 100
    assert 0 < result["ssim_blind"] < result["ssim"] <= 1
    assert 0 <= result["miou"] <= 100 and result["per_class_iou"]["whole"]["road"] > 0
    assert (data / "baselines" / f"{name.split('+')[-1] if '+' in name else 'ring-majority'}.json").is_file()


def test_the_fitted_table_is_cached_and_an_explicit_one_is_used(data):
    first = evaluate_baseline(data, "ring-majority", progress=False)
    cache = Path(first["details"]["table"])
    assert cache == data / "baselines" / "ring-majority.json"
    stamp = cache.stat().st_mtime_ns
    again = evaluate_baseline(data, "ring-majority", progress=False)
    assert cache.stat().st_mtime_ns == stamp and again["miou"] == first["miou"]
    explicit = evaluate_baseline(data, "ring-majority", table_path=cache, progress=False)
    assert explicit["miou"] == first["miou"]


def test_the_model_sees_the_blind_area_zeroed_and_is_scored(data, compact_weights):
    from model.predictor import Predictor

    predictor = Predictor.load(compact_weights, device="cpu")
    seen = []
    run_batch = predictor.run_batch

    def recording(batch: np.ndarray):
        seen.append(batch.copy())
        return run_batch(batch)

    predictor.run_batch = recording  # observe the real runtime's inputs
    result = evaluate_predictor(data, predictor=predictor, batch_size=2, progress=False)
    assert set(result) >= KEYS and result["count"] == 2 and result["method"] == "model"
    blind = FisheyeDistortion(size=SIZE).blind_mask() > 0
    assert seen and all(np.all(batch[:, :, blind] == 0) for batch in seen)
    assert all(np.any(batch[:, :, ~blind] > 0) for batch in seen)
    assert result["psnr_blind"] < result["psnr"]  # observed pixels are kept by the composite
    assert result["details"]["variant"] == "fishdreamer-compact"
    assert Path(result["details"]["weights"]).resolve() == Path(compact_weights).resolve()


def test_a_recorded_weights_path_inside_the_working_directory_is_relative(tmp_path, monkeypatch):
    from model.evaluate import portable_path

    (tmp_path / "w").mkdir()
    monkeypatch.chdir(tmp_path)
    assert portable_path(tmp_path / "w") == "w"
    assert portable_path("/elsewhere/w") == "/elsewhere/w"


def test_cli_evaluate_prints_the_table_and_writes_json(data, compact_weights, tmp_path, capsys):
    out = tmp_path / "eval.json"
    code = cli(["evaluate", "--data", str(data), "--baseline", "radial", "--json", str(out), "--limit", "1"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "| Method | PSNR | SSIM | FID | mIoU |" in printed and "radial+ring-majority" in printed
    assert json.loads(out.read_text())["count"] == 1
    code = cli(["evaluate", "--data", str(data), "--weights", str(compact_weights), "--limit", "1", "--device", "cpu"])
    assert code == 0 and "fishdreamer-compact" in capsys.readouterr().out


def test_cli_evaluate_errors_are_one_line(data, tmp_path, capsys):
    assert cli(["evaluate", "--data", str(tmp_path), "--baseline", "telea"]) == 2
    assert "not a derived set" in capsys.readouterr().err
    assert cli(["evaluate", "--data", str(data), "--baseline", "lama"]) == 2
    assert "unknown" in capsys.readouterr().err
    missing = tmp_path / "inception.pt"
    assert cli(["evaluate", "--data", str(data), "--baseline", "telea", "--fid-weights", str(missing)]) == 2
    assert "nothing is downloaded" in capsys.readouterr().err


def test_format_table_marks_missing_values():
    table = format_table([{"name": "x", "count": 3, "psnr": 20.0, "fid": None}])
    assert "| x | 20.00 | n/a | n/a |" in table


def test_evaluate_uses_the_fov_circle_the_manifest_records(data, compact_weights, tmp_path):
    import shutil

    from model.frame import FovCircle
    from model.predictor import Predictor

    copy = tmp_path / "set"
    shutil.copytree(data, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["fov_circle"] = {"cx": 60.0, "cy": 62.0, "r": 50.0}  # not what the masks show
    (copy / "manifest.json").write_text(json.dumps(manifest))
    predictor = Predictor.load(compact_weights, device="cpu")
    circles = []
    prepare = predictor.prepare
    predictor.prepare = lambda image, circle=None: circles.append(circle) or prepare(image, circle)
    result = evaluate_predictor(copy, predictor=predictor, progress=False)
    assert circles == [FovCircle(60.0, 62.0, 50.0)] * 2 and result["details"]["fov_circle"] == "manifest"
    assert evaluate_baseline(copy, "radial", progress=False)["details"]["fov_circle"] == "manifest"

    del manifest["fov_circle"]  # a set without one: estimated from each mask (inscribed here: no prepare call)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    circles.clear()
    result = evaluate_predictor(copy, predictor=predictor, progress=False)
    assert circles == [] and result["details"]["fov_circle"] == "estimated from each sample's mask"
