"""fishdreamer-compact-fill: the classical fill it is fed, its residual head, serving it, training it
(with the label-free stream) and resuming exactly; the released and default designs stay as they were."""

from __future__ import annotations

import json
import random
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch

from model.fill import fill_model_input, input_channels, push_pull, radial_fill
from model.registry import create_model, get_config, list_variants
from tests.conftest import make_weights
from tests.service_support import assert_observed_pixels_kept, fisheye_png, start_server

REPO = Path(__file__).resolve().parents[1]


def _inscribed_mask(size: int, radius_frac: float = 0.5) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size] + 0.5
    return (np.hypot(xs - size / 2, ys - size / 2) > radius_frac * size).astype(np.uint8)


# --- the fill -------------------------------------------------------------------------------------
def test_the_fill_keeps_observed_pixels_and_continues_the_rim_colours() -> None:
    size = 64
    blind = _inscribed_mask(size)
    frame = np.zeros((3, size, size), np.float32)
    frame[0, :, : size // 2] = 0.9  # left half red, right half blue, inside the circle
    frame[2, :, size // 2 :] = 0.8
    frame *= 1 - blind
    model_input = fill_model_input(frame, blind)
    assert model_input.shape == (4, size, size)
    assert np.array_equal(model_input[:3] * (1 - blind), frame)  # observed pixels exactly
    assert np.array_equal(model_input[3], blind.astype(np.float32))
    left, right = model_input[:3, size // 2, 1], model_input[:3, size // 2, size - 2]  # blind, on the horizontal
    assert left[0] > 0.8 and left[2] < 0.1 and right[2] > 0.7 and right[0] < 0.1


def test_push_pull_fills_holes_from_their_surroundings_and_handles_clipped_canvases() -> None:
    image = np.full((32, 32, 3), 0.25, np.float32)
    observed = np.ones((32, 32), np.float32)
    observed[:, 24:] = 0  # a band beyond the sensor's edge
    filled = push_pull(image * observed[..., None], observed)
    assert np.allclose(filled, 0.25, atol=1e-5)
    blind = _inscribed_mask(32).copy()
    blind[:, 24:] = 1
    composite = radial_fill(image * (1 - blind[..., None]), blind)
    assert np.allclose(composite, 0.25, atol=1e-4)


def test_only_the_fill_variants_take_four_channels() -> None:
    assert input_channels("none") == 3 and input_channels("radial") == 4
    assert get_config("fishdreamer-s").fill == "none" and get_config("fishdreamer-compact").input_channels == 3
    assert {"fishdreamer-compact-fill", "fishdreamer-compact-fill-nomask"} <= set(list_variants())
    with pytest.raises(ValueError, match="fill"):
        input_channels("telea")


def test_the_residual_head_starts_at_the_classical_fill() -> None:
    torch.manual_seed(0)
    model = create_model("fishdreamer-compact-fill", img_size=64).eval()
    torch.nn.init.zeros_(model.bi_decoder.conv5[1].weight)
    torch.nn.init.zeros_(model.bi_decoder.conv5[1].bias)
    x = torch.rand(2, 4, 64, 64)
    with torch.no_grad():
        image, logits = model(x)
    assert torch.equal(image, x[:, :3]) and logits.shape == (2, 20, 64, 64)
    with pytest.raises(ValueError, match="4 input channels"):
        model(torch.rand(1, 3, 64, 64))


# --- serving --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fill_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_weights(tmp_path_factory.mktemp("weights") / "fill-128", variant="fishdreamer-compact-fill")


def test_the_predictor_feeds_fill_variants_the_fill_and_runs_onnx(fill_weights: Path, tmp_path, monkeypatch) -> None:
    from model.imageio import decode_image
    from model.predictor import Predictor
    from model.preprocess import prepare_frame

    monkeypatch.setenv("FISHDREAMER_CACHE", str(tmp_path))
    image = decode_image(fisheye_png((120, 100)), max_pixels=1 << 20)
    torch_predictor = Predictor.load(fill_weights, runtime="torch", device="cpu")
    frame = torch_predictor.prepare(image)
    plain = prepare_frame(image, 128)
    assert torch_predictor.spec.input_channels == 4 and frame.model_input.shape == (4, 128, 128)
    assert np.array_equal(frame.model_input, fill_model_input(plain.model_input, plain.blind_mask))
    completion = torch_predictor.complete([frame])[0]
    onnx_predictor = Predictor.load(fill_weights, runtime="onnxruntime", device="cpu")
    torch_image, _ = torch_predictor.run_batch(frame.model_input[None])
    onnx_image, _ = onnx_predictor.run_batch(frame.model_input[None])
    assert np.abs(torch_image - onnx_image).max() < 1e-3
    assert completion.completed_image.shape == (100, 120, 3)


def test_the_ring_is_the_fill_at_the_inputs_resolution_plus_the_residual(tmp_path) -> None:
    """Angular stripes finer than the model's grid: an untrained (zero) residual must continue each stripe on
    its own ray at the input's resolution, where a model-size fill would blur them all to one purple."""
    from model.frame import FovCircle
    from model.predictor import Predictor
    from model.weights import save_weights

    config = get_config("fishdreamer-compact-fill", img_size=64)
    model = create_model(config)
    torch.nn.init.zeros_(model.bi_decoder.conv5[1].weight)  # residual 0: the prediction is the fill
    torch.nn.init.zeros_(model.bi_decoder.conv5[1].bias)
    weights = save_weights(model, config, tmp_path / "zero-residual", {"source": "tests"})
    size, sectors = 512, 256
    ys, xs = np.mgrid[0:size, 0:size] + 0.5
    angle = np.arctan2(ys - size / 2, xs - size / 2)
    red = (np.floor((angle + np.pi) / (2 * np.pi) * sectors).astype(int) % 2) == 0
    frame = np.zeros((size, size, 3), np.uint8)
    frame[red, 0], frame[~red, 2] = 230, 230
    distance = np.hypot(xs - size / 2, ys - size / 2)
    frame[distance > size / 2] = 0
    predictor = Predictor.load(weights, runtime="torch", device="cpu")
    prepared = predictor.prepare(frame, FovCircle(cx=size / 2, cy=size / 2, r=size / 2))
    completed = predictor.complete([prepared])[0].completed_image
    assert np.array_equal(completed[distance <= size / 2 - 1], frame[distance <= size / 2 - 1])
    # mid-sector rays, 8-40 px beyond the rim: the stripe's own colour dominates
    phase = ((angle + np.pi) / (2 * np.pi) * sectors) % 1.0
    ring = (distance > size / 2 + 8) & (distance < size / 2 + 40) & (np.abs(phase - 0.5) < 0.2)
    dominant_red = completed[..., 0].astype(int) > completed[..., 2].astype(int)
    assert ring.sum() > 2000
    assert np.mean(dominant_red[ring] == red[ring]) > 0.95


def test_the_service_serves_a_fill_variant(fill_weights: Path) -> None:
    server = start_server(fill_weights, max_batch_size=2)
    try:
        png = fisheye_png((96, 80), seed=3)
        reply = httpx.post(f"{server.url}/complete", files={"image": ("f.png", png, "image/png")}, timeout=60)
        assert reply.status_code == 200, reply.text
        assert_observed_pixels_kept(reply.json(), png)
        assert httpx.get(f"{server.url}/v1/model", timeout=10).json()["variant"] == "fishdreamer-compact-fill"
    finally:
        assert server.terminate() == 0


def test_the_embedded_default_still_loads_and_completes() -> None:
    from model.predictor import Predictor

    predictor = Predictor.load(None, runtime="torch", device="cpu")
    assert (predictor.spec.variant, predictor.spec.input_channels) == ("fishdreamer-compact", 3)
    frame = predictor.prepare_square(np.full((256, 256, 3), 100, np.uint8))
    assert frame.model_input.shape == (3, 256, 256) and predictor.complete([frame])[0].completed_image.shape[0] == 256


# --- training -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fill_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Randomised SynthStreet-BF (6 train, 2 val) and a texture stream of 4, at 64 px."""
    from model.data.distortion import FisheyeDistortion
    from model.data.lens import LensVariation
    from model.data.synthesize import synthesize_derived
    from model.data.synthstreet import DomainRandomisation
    from model.data.texture_stream import texture_derived

    root = tmp_path_factory.mktemp("fill_data")
    distortion = FisheyeDistortion(size=64)
    synthesize_derived(root / "street", [("train", 6, 0), ("val", 2, 1_000_000)], distortion, width=256, height=128,
                       progress=False, randomisation=DomainRandomisation(),
                       lens=LensVariation(seed=0, geometry="canvas"))  # fmt: skip
    texture_derived(root / "texture", 4, distortion=distortion, width=128, height=64, progress=False)
    return root / "street", root / "texture"


def _fill_config(data: tuple[Path, Path], out: Path, init_from: Path | None = None):
    from model.train.config import load_config

    config = load_config(REPO / "configs" / "train_smoke.toml")
    config.model.variant = "fishdreamer-compact-fill"
    config.data.root, config.data.unlabelled_root = str(data[0]), str(data[1])
    config.data.unlabelled_batch_size = 2
    config.run.out_dir, config.run.progress = str(out), False
    if init_from is not None:
        config.model.overrides = {"img_size": 64}
        config.model.init_from, config.model.init_reset = str(init_from), ("bi_decoder.conv5.",)
    return config


def test_the_label_free_stream_feeds_the_image_losses_only(fill_data, tmp_path) -> None:
    from model.train.trainer import Trainer

    trainer = Trainer(_fill_config(fill_data, tmp_path))
    seen = {}
    original = trainer.generator.forward

    def spy(x):
        seen["input"] = x.shape
        image, logits = original(x)
        seen["logits"] = logits
        return image, logits

    trainer.generator.forward = spy
    batch = next(iter(trainer._loader()))
    extra = next(iter(trainer._loader(trainer.unlabelled_set, trainer.unlabelled_sampler)))
    assert bool(extra["labelled"].logical_not().all())
    logged = trainer.train_step(batch, extra)
    assert seen["input"] == (4, 4, 64, 64)  # 2 labelled + 2 label-free frames, 4 channels each
    assert {"rec", "hp", "adv", "fm", "ce", "lovasz"} <= set(logged)
    with torch.no_grad():  # segmentation terms computed on the labelled two only
        from model.train import losses

        label = batch["label"].clone()
        label[label == 255] = 19
        ce = losses.segmentation_cross_entropy(seen["logits"][:2].float(), label, 255)
    assert logged["ce"] == pytest.approx(float(ce), rel=1e-4)


def test_fill_training_with_both_streams_resumes_exactly(fill_data, tmp_path) -> None:
    from model.train.trainer import Trainer

    full = Trainer(_fill_config(fill_data, tmp_path / "full")).fit()
    interrupted = Trainer(_fill_config(fill_data, tmp_path / "split")).fit(max_steps=3)
    assert interrupted.step == 3
    random.seed(7), np.random.seed(7), torch.manual_seed(7)
    resumed_trainer = Trainer(_fill_config(fill_data, tmp_path / "split"))
    resumed_trainer.load_checkpoint(tmp_path / "split" / "checkpoints" / "step_0000003.pt")
    resumed = resumed_trainer.fit()
    assert resumed.history == full.history[3:]
    reference = torch.load(tmp_path / "full" / "checkpoints" / "last.pt", weights_only=True)
    continued = torch.load(tmp_path / "split" / "checkpoints" / "last.pt", weights_only=True)
    assert all(torch.equal(reference["generator"][k], continued["generator"][k]) for k in reference["generator"])
    info = json.loads((tmp_path / "full" / "weights" / "config.json").read_text())
    assert info["variant"] == "fishdreamer-compact-fill" and info["provenance"]["data"]["unlabelled"]["samples"] == 4

    from model.weights import load_weights
    from service.cli import main

    config_path = REPO / "configs" / "train_smoke.toml"
    exported = tmp_path / "exported"
    checkpoint = tmp_path / "split" / "checkpoints" / "step_0000003.pt"
    assert main(["train", str(config_path), "--export-from", str(checkpoint), "--out", str(exported)]) == 0
    model, exported_info = load_weights(exported)
    saved = torch.load(checkpoint, weights_only=True)["generator"]
    assert all(torch.equal(model.state_dict()[k], saved[k]) for k in saved)
    assert exported_info.provenance["steps"] == 3 and exported_info.variant == "fishdreamer-compact-fill"


def test_a_fill_run_warm_starts_from_plain_compact_weights(fill_data, tmp_path) -> None:
    from model.train.trainer import Trainer

    plain = make_weights(tmp_path / "plain", img_size=64, seed=3)
    trainer = Trainer(_fill_config(fill_data, tmp_path / "warm", init_from=plain))
    from model.weights import load_state

    state = load_state(plain)
    own = trainer.generator.state_dict()
    weight = own["backbone.patch_embed.proj.weight"]
    assert torch.equal(weight[:, :3], state["backbone.patch_embed.proj.weight"]) and not weight[:, 3].any()
    assert torch.equal(own["bi_decoder.conv_seg.weight"], state["bi_decoder.conv_seg.weight"])
    assert not torch.equal(own["bi_decoder.conv5.1.weight"], state["bi_decoder.conv5.1.weight"])  # reset


def test_the_shipped_fill_config_loads() -> None:
    from model.train.config import load_config

    config = load_config(REPO / "configs" / "train_default_compact_fill.toml")
    assert config.model.variant == "fishdreamer-compact-fill" and config.data.unlabelled_batch_size == 2
    assert config.model.init_from == "model/weights/default" and config.optim.batch_size == 6
