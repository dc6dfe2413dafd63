"""Training: the paper's losses, the config, a short real run that learns, and exact resume."""

from __future__ import annotations

import itertools
import json
import math
import random
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from model.data import IMAGE_SUFFIX, LABEL_SUFFIX, MASK_SUFFIX
from model.train import losses
from model.train.config import TrainConfig, TrainConfigError, load_config
from model.train.perceptual import build_feature_net
from model.train.trainer import Trainer

REPO = Path(__file__).resolve().parents[1]
SMOKE_CONFIG = REPO / "configs" / "train_smoke.toml"
DEFAULT_CONFIG = REPO / "configs" / "train_default_compact.toml"


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Two shared cores: one intra-op thread keeps these runs fast and their timing-free results exact."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --- a tiny derived set in the layout `fishdreamer derive` writes ---------------------------------
def _write_sample(directory: Path, stem: str, rng: np.random.Generator, size: int = 64) -> None:
    """A smooth two-class scene (road below a horizon, sky above) with a blind ring outside r=0.35·S."""
    yy, xx = np.mgrid[0:size, 0:size]
    horizon = size * rng.uniform(0.35, 0.65)
    label = np.where(yy > horizon, 0, 10).astype(np.uint8)  # trainId 0 road, 10 sky
    radius = np.hypot(yy - size / 2 + 0.5, xx - size / 2 + 0.5)
    label[radius > 0.48 * size] = 255  # corners outside the distorted image are void
    image = np.zeros((size, size, 3), np.float64)
    image[label == 0] = (0.45, 0.40, 0.45)
    image[label == 10] = (0.30, 0.55, 0.85)
    image += 0.05 * np.sin(xx / rng.uniform(3, 8))[..., None]
    image = (np.clip(image, 0, 1) * 255).round().astype(np.uint8)
    mask = np.where(radius > 0.35 * size, 255, 0).astype(np.uint8)
    directory.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(directory / f"{stem}{IMAGE_SUFFIX}")
    Image.fromarray(label).save(directory / f"{stem}{LABEL_SUFFIX}")
    Image.fromarray(mask).save(directory / f"{stem}{MASK_SUFFIX}")


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tiny_derived")
    rng = np.random.default_rng(0)
    for split, count in (("train", 8), ("val", 2)):
        for i in range(count):
            _write_sample(root / split / "synthcity", f"tiny_{split}_{i:02d}", rng)
    return root


def _smoke_config(data_root: Path, out_dir: Path) -> TrainConfig:
    config = load_config(SMOKE_CONFIG)
    config.data.root = str(data_root)
    config.run.out_dir = str(out_dir)
    config.run.progress = False
    return config


# --- losses ---------------------------------------------------------------------------------------
def _jaccard_set_loss(mispredicted: set[int], foreground: set[int]) -> float:
    """Δ_J(M) = |M| / |F ∪ M| for the mispredicted set M of one class with foreground F."""
    union = foreground | mispredicted
    return len(mispredicted) / len(union) if union else 0.0


def _lovasz_brute_force(probabilities: np.ndarray, labels: np.ndarray) -> float:
    """The Lovász extension as ∫₀¹ Δ_J({i : m_i ≥ t}) dt, integrated exactly over the breakpoints."""
    per_class = []
    for c in range(probabilities.shape[1]):
        foreground = {i for i, y in enumerate(labels) if y == c}
        if not foreground:
            continue  # Berman's classes="present"
        errors = np.abs((labels == c).astype(float) - probabilities[:, c])
        breakpoints = sorted({0.0, *errors.tolist()})
        total = 0.0
        for low, high in itertools.pairwise(breakpoints):
            level = {i for i, e in enumerate(errors) if e >= high}  # superlevel set on (low, high]
            total += (high - low) * _jaccard_set_loss(level, foreground)
        per_class.append(total)
    return float(np.mean(per_class))


def test_lovasz_softmax_equals_the_brute_force_lovasz_extension() -> None:
    generator = torch.Generator().manual_seed(3)
    for trial in range(5):
        logits = torch.randn(1, 4, 2, 3, generator=generator) * 2
        labels = torch.randint(0, 4, (1, 2, 3), generator=generator)
        labels[0, 0, trial % 3] = 255  # one ignored pixel
        ours = float(losses.lovasz_softmax(logits, labels, ignore_index=255))
        keep = labels.flatten() != 255
        probabilities = logits.softmax(1).permute(0, 2, 3, 1).reshape(-1, 4)[keep].double().numpy()
        expected = _lovasz_brute_force(probabilities, labels.flatten()[keep].numpy())
        assert ours == pytest.approx(expected, abs=1e-6)


def test_lovasz_softmax_at_hard_predictions_is_one_minus_iou() -> None:
    labels = torch.tensor([[[0, 0, 1, 1, 2, 2]]])
    predicted = torch.tensor([[[0, 1, 1, 1, 2, 0]]])  # IoU: class 0 1/3, class 1 2/3, class 2 1/2
    logits = torch.nn.functional.one_hot(predicted, 3).permute(0, 3, 1, 2).float() * 1e4
    value = float(losses.lovasz_softmax(logits, labels))
    assert value == pytest.approx(np.mean([1 - 1 / 3, 1 - 2 / 3, 1 - 1 / 2]), abs=1e-5)
    perfect = torch.nn.functional.one_hot(labels, 3).permute(0, 3, 1, 2).float() * 1e4
    assert float(losses.lovasz_softmax(perfect, labels)) == pytest.approx(0.0, abs=1e-6)


def test_r1_penalty_of_a_linear_discriminator_is_its_squared_weight_norm() -> None:
    weight = torch.randn(3, 4, 4, requires_grad=True)
    images = torch.rand(5, 3, 4, 4, requires_grad=True)
    logits = (images * weight).sum(dim=(1, 2, 3))  # ∇_x D(x) = weight for every sample
    penalty = losses.r1_penalty(logits, images)
    assert float(penalty.detach()) == pytest.approx(float(weight.detach().pow(2).sum()), rel=1e-5)
    penalty.backward()  # the graph is kept, so the penalty trains the discriminator
    assert torch.allclose(weight.grad, 2 * weight.detach(), atol=1e-5)


def test_discriminator_targets_mark_patches_touching_the_blind_area_fake() -> None:
    mask = torch.zeros(1, 1, 8, 8)
    mask[..., 0, 0] = 1  # one blind pixel in the top-left corner
    target = losses.discriminator_fake_target(mask, (2, 2))
    assert target.flatten().tolist() == [1.0, 0.0, 0.0, 0.0]
    # a prediction the discriminator calls fake exactly on the blind patch costs it (almost) nothing
    fake_logits = (target * 2 - 1) * -20.0
    assert float(losses.adversarial_discriminator_loss(torch.full((1, 1, 2, 2), 20.0), fake_logits, mask)) < 1e-6


def test_hrf_feature_net_is_seeded_frozen_and_leaves_the_global_rng_alone(tmp_path: Path) -> None:
    torch.manual_seed(123)
    before = torch.get_rng_state()
    first, second = build_feature_net(seed=5), build_feature_net(seed=5)
    assert torch.equal(torch.get_rng_state(), before)
    assert all(
        torch.equal(a, b) for a, b in zip(first.state_dict().values(), second.state_dict().values(), strict=True)
    )
    assert not any(p.requires_grad for p in first.parameters())
    image = torch.rand(1, 3, 32, 32)
    assert float(losses.hrf_perceptual_loss(first, image, image)) == 0.0
    assert float(losses.hrf_perceptual_loss(first, image, 1 - image)) > 0.0
    from safetensors.torch import save_file

    path = tmp_path / "phi.safetensors"
    save_file(build_feature_net(seed=9).state_dict(), str(path))
    loaded = build_feature_net(weights=path)
    assert torch.equal(loaded.stem[0].weight, build_feature_net(seed=9).stem[0].weight)


# --- config ---------------------------------------------------------------------------------------
def test_configs_load_and_default_to_the_paper_settings(tmp_path: Path) -> None:
    for path in (SMOKE_CONFIG, DEFAULT_CONFIG):
        assert load_config(path).model.variant == "fishdreamer-compact"
    paper = TrainConfig()
    assert (paper.loss.lambda_adv, paper.loss.lambda_hp, paper.loss.lambda_fm) == (20, 60, 200)
    assert (paper.loss.lambda_rec, paper.loss.lambda_ce, paper.loss.lambda_lovasz) == (20, 30, 10)
    assert (paper.optim.lr, paper.optim.betas, paper.optim.weight_decay) == (2.5e-4, (0.9, 0.999), 1e-2)
    assert paper.optim.batch_size == 8
    bad = tmp_path / "bad.toml"
    bad.write_text("[loss]\nlambda_adversarial = 1.0\n")
    with pytest.raises(TrainConfigError, match="lambda_adversarial"):
        load_config(bad)
    bad.write_text("[optim]\nbatch_size = 'eight'\n")
    with pytest.raises(TrainConfigError, match=r"optim\.batch_size"):
        load_config(bad)


# --- training -------------------------------------------------------------------------------------
@pytest.mark.parametrize("amp", ["off", "bf16"])
def test_losses_are_finite_and_fall_on_a_fixed_batch(tiny_set: Path, tmp_path: Path, amp: str) -> None:
    config = _smoke_config(tiny_set, tmp_path / "run")
    config.data.hflip = False
    config.run.amp = amp  # bf16 autocast also runs on a CPU (the default CPU run uses it)
    trainer = Trainer(config)
    batch = next(iter(torch.utils.data.DataLoader(trainer.train_set, batch_size=2)))
    history = [trainer.train_step(batch) for _ in range(20)]
    for step in history:
        assert all(math.isfinite(v) for v in step.values()), step
    assert set(history[0]) >= {"rec", "hp", "adv", "fm", "ce", "lovasz", "g_total", "d_adv", "r1"} - {"r1"}

    def early_late(key: str) -> tuple[float, float]:
        values = [h[key] for h in history]
        return float(np.mean(values[:3])), float(np.mean(values[-3:]))

    for key in ("rec", "hp", "ce", "lovasz", "g_total"):
        early, late = early_late(key)
        assert late < early, f"{key} did not fall: {early:.4f} -> {late:.4f}"


def test_zero_weights_skip_the_discriminator_and_the_perceptual_network(tiny_set: Path, tmp_path: Path) -> None:
    config = _smoke_config(tiny_set, tmp_path / "run")
    config.loss.lambda_adv = config.loss.lambda_fm = config.loss.lambda_hp = config.loss.lambda_lovasz = 0.0
    trainer = Trainer(config)
    assert trainer.discriminator is None and trainer.feature_net is None
    logged = trainer.train_step(next(iter(trainer._loader())))
    assert set(logged) == {"rec", "ce", "g_total"}


def _state_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_resume_from_a_checkpoint_continues_exactly(tiny_set: Path, tmp_path: Path) -> None:
    # 6 steps of batch 2 over 8 samples cross an epoch boundary; hflip, dropout and drop-path draw
    # random numbers, so any RNG or shuffle state the checkpoint missed would change the result.
    full = Trainer(_smoke_config(tiny_set, tmp_path / "full")).fit()
    assert full.step == 6 and len(full.history) == 6

    interrupted = Trainer(_smoke_config(tiny_set, tmp_path / "split")).fit(max_steps=3)
    assert interrupted.step == 3 and interrupted.weights_dir is None
    checkpoint = tmp_path / "split" / "checkpoints" / "step_0000003.pt"
    random.seed(999), np.random.seed(999), torch.manual_seed(999)  # a new process starts elsewhere
    resumed_trainer = Trainer(_smoke_config(tiny_set, tmp_path / "split"))
    resumed_trainer.load_checkpoint(checkpoint)
    resumed = resumed_trainer.fit()

    assert resumed.history == full.history[3:]  # bit-identical losses, step by step
    reference = torch.load(tmp_path / "full" / "checkpoints" / "last.pt", weights_only=True)
    continued = torch.load(tmp_path / "split" / "checkpoints" / "last.pt", weights_only=True)
    assert _state_equal(reference["generator"], continued["generator"])
    assert _state_equal(reference["discriminator"], continued["discriminator"])
    assert reference["sampler"] == continued["sampler"] == {"epoch": 1, "batch_in_epoch": 2, "batches_consumed": 6}

    log = [json.loads(line) for line in (tmp_path / "split" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "train"] == [2, 3, 4, 6]
    # the interrupted run validated at its last step 3 as well; that must not have changed the result
    assert [r["step"] for r in log if r["kind"] == "val"] == [3, 4, 6]


def test_a_time_limit_stops_with_a_checkpoint_that_resumes_exactly(tiny_set: Path, tmp_path: Path) -> None:
    # a borrowed GPU's lease ends at a fixed time (scripts/gpu_session): the run stops after the first step
    # past the limit, logs and checkpoints it, exports nothing, and --resume goes on as if never stopped
    full = Trainer(_smoke_config(tiny_set, tmp_path / "full")).fit()
    stopped = Trainer(_smoke_config(tiny_set, tmp_path / "split")).fit(time_limit_s=0.0)
    assert stopped.step == 1 and stopped.weights_dir is None
    assert stopped.last_checkpoint == tmp_path / "split" / "checkpoints" / "step_0000001.pt"
    log = [json.loads(line) for line in (tmp_path / "split" / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], r["kind"]) for r in log] == [(1, "train"), (1, "val")]
    resumed_trainer = Trainer(_smoke_config(tiny_set, tmp_path / "split"))
    resumed_trainer.load_checkpoint(stopped.last_checkpoint)
    resumed = resumed_trainer.fit()
    assert resumed.history == full.history[1:] and resumed.weights_dir is not None


def test_cli_set_overrides_config_entries_and_refuses_unknown_ones(tiny_set: Path, tmp_path: Path) -> None:
    from service.cli import main

    out = tmp_path / "cli"
    command = ["train", str(SMOKE_CONFIG), "--data", str(tiny_set), "--out", str(out), "--no-progress"]
    assert main([*command, "--set", "run.steps=2", "run.log_interval=1"]) == 0
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if r["kind"] == "train"] == [1, 2]
    provenance = json.loads((out / "weights" / "config.json").read_text())["provenance"]
    assert provenance["steps"] == 2 and "--set run.steps=2 run.log_interval=1" in provenance["command"]
    assert main([*command, "--set", "run.stepz=2"]) == 2
    assert main([*command, "--set", "run.device=cpu"]) == 2  # a TOML string needs quotes: one line, no traceback
    assert main([*command, "--time-limit", "0"]) == 2


def test_resume_refuses_a_checkpoint_trained_with_other_settings(tiny_set: Path, tmp_path: Path) -> None:
    from model.errors import CheckpointError

    Trainer(_smoke_config(tiny_set, tmp_path / "a")).fit(max_steps=3)
    changed = _smoke_config(tiny_set, tmp_path / "b")
    changed.loss.lambda_rec = 1.0
    with pytest.raises(CheckpointError, match=r"loss\.lambda_rec"):
        Trainer(changed).load_checkpoint(tmp_path / "a" / "checkpoints" / "last.pt")


def test_resume_keeps_the_cosine_schedule_length_and_may_extend_a_constant_one(tiny_set: Path, tmp_path: Path) -> None:
    from model.errors import CheckpointError

    config = _smoke_config(tiny_set, tmp_path / "a")
    assert config.optim.schedule == "cosine"
    Trainer(config).fit(max_steps=2)
    longer = _smoke_config(tiny_set, tmp_path / "b")
    longer.run.steps = config.run.steps * 2  # would stretch the rest of the cosine: not the run that was begun
    with pytest.raises(CheckpointError, match=r"run\.steps"):
        Trainer(longer).load_checkpoint(tmp_path / "a" / "checkpoints" / "last.pt")

    constant = _smoke_config(tiny_set, tmp_path / "c")
    constant.optim.schedule = "constant"
    Trainer(constant).fit(max_steps=2)
    extended = _smoke_config(tiny_set, tmp_path / "d")
    extended.optim.schedule = "constant"
    extended.run.steps = constant.run.steps * 2  # a constant rate: more steps continue the same trajectory
    resumed = Trainer(extended)
    resumed.load_checkpoint(tmp_path / "c" / "checkpoints" / "last.pt")
    assert resumed.step == 2


def test_cli_trains_resumes_validates_and_exports_loadable_weights(tiny_set: Path, tmp_path: Path) -> None:
    from model.weights import load_weights
    from service.cli import main

    out = tmp_path / "cli"
    command = ["train", str(SMOKE_CONFIG), "--data", str(tiny_set), "--out", str(out), "--no-progress"]
    assert main([*command, "--max-steps", "3"]) == 0
    assert not (out / "weights").exists()  # stopped early: only a checkpoint
    assert main([*command, "--resume", str(out / "checkpoints" / "last.pt")]) == 0
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    validation = [r for r in records if r["kind"] == "val"]
    assert validation and {"psnr", "psnr_blind", "ssim", "miou", "miou_in_fov", "miou_beyond_fov"} <= set(
        validation[-1]
    )
    model, info = load_weights(out / "weights")
    assert info.variant == "fishdreamer-compact"
    with torch.no_grad():
        image, logits = model(torch.rand(1, 3, 64, 64))
    assert image.shape == (1, 3, 64, 64) and logits.shape == (1, 20, 64, 64)
    provenance = info.provenance
    assert provenance["steps"] == 6 and provenance["data"]["train_samples"] == 8
    assert provenance["data"]["listing_sha256"] and provenance["hardware"]["device"] == "cpu"
    assert provenance["train_config"]["loss"]["lambda_fm"] == 200.0
    assert provenance["command"].startswith("fishdreamer train ") and "--resume" in provenance["command"]
    assert sorted(p.name for p in (out / "checkpoints").glob("step_*.pt")) == ["step_0000003.pt", "step_0000006.pt"]


def test_benchmark_overrides_are_typed_and_checked() -> None:
    from model.train.benchmark import apply_overrides

    config = apply_overrides(
        load_config(SMOKE_CONFIG), ["loss.lambda_adv=0", 'run.amp="off"', "optim.betas=[0.5, 0.9]"]
    )
    assert (config.loss.lambda_adv, config.run.amp, config.optim.betas) == (0.0, "off", (0.5, 0.9))
    with pytest.raises(TrainConfigError, match="lambda_advv"):
        apply_overrides(config, ["loss.lambda_advv=0"])


def test_cli_reports_a_missing_config_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from service.cli import main

    assert main(["train", str(tmp_path / "nope.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


# --- real-frame training (issue 21): no loss on pixels without ground truth, a frozen segmentation --------
REAL_CONFIG = REPO / "configs" / "train_default_compact_fill_real.toml"
GPU_CONFIG = REPO / "configs" / "train_gpu_compact_real.toml"
IMAGE_HEAD = ("bi_decoder.conv8_2.", "bi_decoder.atten2.", "bi_decoder.conv7.", "bi_decoder.conv3.",
              "bi_decoder.conv4.", "bi_decoder.conv5.")  # fmt: skip


def _batch_with_void_corners(trainer: Trainer) -> dict:
    batch = next(iter(torch.utils.data.DataLoader(trainer.train_set, batch_size=2)))
    size = batch["image"].shape[-1]
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    corners = torch.hypot(yy - size / 2 + 0.5, xx - size / 2 + 0.5) > 0.48 * size
    batch["image"][:, :, corners] = 0.0  # as beyond a lens' image circle: black and void
    batch["label"][:, corners] = 255
    return batch


@pytest.mark.parametrize("ignore", [True, False])
def test_pixels_without_ground_truth_count_in_no_image_loss(tiny_set: Path, tmp_path: Path, ignore: bool) -> None:
    import copy

    from model.train.trainer import has_truth

    config = _smoke_config(tiny_set, tmp_path / "run")
    config.data.hflip = False
    config.loss.lambda_adv = config.loss.lambda_fm = config.loss.lambda_hp = 0.0
    config.loss.ignore_no_truth = ignore
    trainer = Trainer(config)
    batch = _batch_with_void_corners(trainer)
    before = copy.deepcopy(trainer.generator).train()
    torch.manual_seed(0)
    logged = trainer.train_step(batch)
    torch.manual_seed(0)
    image, mask = batch["image"], batch["mask"]
    predicted, _ = before(image * (1.0 - mask))
    truth = has_truth(image, batch["label"])[:, None]
    assert not truth.all() and truth.any()
    masked = torch.where(truth, predicted, image) if ignore else predicted
    assert logged["rec"] == pytest.approx(float((masked - image).abs().mean().detach()), rel=1e-4)


def test_a_frozen_backbone_and_segmentation_head_keep_the_segmentation_exactly(tiny_set: Path, tmp_path: Path) -> None:
    config = _smoke_config(tiny_set, tmp_path / "run")
    config.model.trainable = IMAGE_HEAD
    config.loss.lambda_adv = config.loss.lambda_fm = config.loss.lambda_ce = config.loss.lambda_lovasz = 0.0
    trainer = Trainer(config)
    probe = torch.rand(1, 3, trainer.generator.config.img_size, trainer.generator.config.img_size)
    trainer.generator.eval()
    with torch.no_grad():
        image_before, seg_before = trainer.generator(probe)
    for batch in itertools.islice(trainer._loader(), 3):
        trainer.train_step(batch)
    trainer.generator.eval()
    with torch.no_grad():
        image_after, seg_after = trainer.generator(probe)
    assert torch.equal(seg_before, seg_after)  # weights and BatchNorm statistics untouched
    assert not torch.equal(image_before, image_after)
    frozen = [n for n, p in trainer.generator.named_parameters() if not p.requires_grad]
    assert frozen and all(not n.startswith(IMAGE_HEAD) for n in frozen)
    config.model.trainable = ("bi_decoder.no_such_layer.",)
    with pytest.raises(TrainConfigError, match="no_such_layer"):
        Trainer(config)


@pytest.mark.parametrize("path", [REAL_CONFIG, GPU_CONFIG])
def test_the_real_frame_configs_run_on_a_cpu_unchanged_but_for_data_and_device(
    path: Path, tiny_set: Path, tmp_path: Path
) -> None:
    """The GPU configuration is dry-run here: one step, one checkpoint, an exact resume (no GPU is lent)."""
    config = load_config(path)
    assert config.loss.ignore_no_truth and config.model.trainable and config.run.amp == "auto"
    config.data.root = config.data.unlabelled_root = str(tiny_set)
    config.data.num_workers = 0
    config.data.image_size = 64
    config.model.overrides = {"img_size": 64}
    config.model.init_from = ""
    config.optim.batch_size, config.data.unlabelled_batch_size = 2, 1
    config.run.device, config.run.out_dir, config.run.progress = "cpu", str(tmp_path / "run"), False
    config.run.checkpoint_interval, config.run.val_interval, config.run.val_samples = 1, 1, 2
    trainer = Trainer(config)
    trainer.fit(max_steps=1)
    resumed = Trainer(config)
    resumed.load_checkpoint(Path(config.run.out_dir) / "checkpoints" / "last.pt")
    assert resumed.step == 1 and _state_equal(resumed.generator.state_dict(), trainer.generator.state_dict())


def test_the_label_free_stream_reads_several_roots_one_after_another(tiny_set: Path, tmp_path: Path) -> None:
    from model.data.dataset import FisheyeDataset
    from model.train.trainer import build_unlabelled_set

    config = load_config(GPU_CONFIG)
    config.data.unlabelled_root = f"{tiny_set}, {tiny_set}"  # two roots: photographs and skies, say
    config.data.image_size = 64
    single = FisheyeDataset(tiny_set, config.data.unlabelled_split, size=64)
    stream = build_unlabelled_set(config)
    assert len(stream) == 2 * len(single)
    assert stream[len(single)]["name"] == single[0]["name"]  # the second root starts where the first ends
    config.data.unlabelled_root = f"{tiny_set},{tmp_path / 'missing'}"
    with pytest.raises(TrainConfigError, match="missing does not exist"):
        build_unlabelled_set(config)


def test_a_compact_checkpoint_holds_what_training_changed_and_resumes_exactly(tiny_set: Path, tmp_path: Path) -> None:
    """What a borrowed GPU can send back (≤ 16 MiB a file) for the next lease to go on from: a run that trains
    the image head keeps only its tensors (and the optimiser's), and --resume rebuilds the rest from init_from."""
    from model.errors import CheckpointError
    from model.train.trainer import compact_checkpoint, export_checkpoint
    from model.weights import load_state, state_sha256

    start = Trainer(_smoke_config(tiny_set, tmp_path / "start")).fit(max_steps=1)
    start_weights = export_checkpoint(start.last_checkpoint, tmp_path / "start_weights")

    def config(out: str) -> TrainConfig:
        run = _smoke_config(tiny_set, tmp_path / out)
        run.model.init_from, run.model.trainable = str(start_weights), IMAGE_HEAD
        run.loss.lambda_adv = run.loss.lambda_fm = run.loss.lambda_ce = run.loss.lambda_lovasz = 0.0
        return run

    full = Trainer(config("full")).fit()
    stopped = Trainer(config("split")).fit(time_limit_s=0.0)
    compact = compact_checkpoint(stopped.last_checkpoint, tmp_path / "compact.pt")
    state = torch.load(compact, weights_only=True)
    assert 0 < len(state["generator"]) < len(Trainer(config("probe")).generator.state_dict())
    assert all(name.startswith(IMAGE_HEAD) for name in state["generator"])
    assert compact.stat().st_size < 0.6 * stopped.last_checkpoint.stat().st_size
    exported = [export_checkpoint(c, tmp_path / f"w{i}") for i, c in enumerate((stopped.last_checkpoint, compact))]
    assert state_sha256(load_state(exported[0])) == state_sha256(load_state(exported[1]))
    resumed_trainer = Trainer(config("split"))
    resumed_trainer.load_checkpoint(compact)
    assert resumed_trainer.fit().history == full.history[1:]
    other = Trainer(_smoke_config(tiny_set, tmp_path / "other")).fit(max_steps=2)  # every tensor moved on
    shutil.rmtree(start_weights)  # the same init_from now holds other weights (a new default adopted meanwhile)
    export_checkpoint(other.last_checkpoint, start_weights)
    with pytest.raises(CheckpointError, match="no longer holds"):
        Trainer(config("split")).load_checkpoint(compact)


def test_a_compact_checkpoint_keeps_the_tensors_a_run_initialised_at_random(tiny_set: Path, tmp_path: Path) -> None:
    """init_reset leaves tensors at their seeded initialisation, which only the run itself rebuilds: they are
    kept in full, so the compact checkpoint still resumes exactly and exports the same weights."""
    from model.train.trainer import compact_checkpoint, export_checkpoint
    from model.weights import load_state, state_sha256

    start = Trainer(_smoke_config(tiny_set, tmp_path / "start")).fit(max_steps=1)
    start_weights = export_checkpoint(start.last_checkpoint, tmp_path / "start_weights")
    reset = ("bi_decoder.conv8_2.",)

    def config(out: str) -> TrainConfig:
        run = _smoke_config(tiny_set, tmp_path / out)
        run.model.init_from, run.model.init_reset, run.model.trainable = str(start_weights), reset, IMAGE_HEAD
        run.loss.lambda_adv = run.loss.lambda_fm = run.loss.lambda_ce = run.loss.lambda_lovasz = 0.0
        return run

    full = Trainer(config("full")).fit()
    stopped = Trainer(config("split")).fit(time_limit_s=0.0)
    compact = compact_checkpoint(stopped.last_checkpoint, tmp_path / "compact.pt")
    kept = torch.load(compact, weights_only=True)["generator"]
    assert any(name.startswith(reset) for name in kept)
    exported = [export_checkpoint(c, tmp_path / f"w{i}") for i, c in enumerate((stopped.last_checkpoint, compact))]
    assert state_sha256(load_state(exported[0])) == state_sha256(load_state(exported[1]))
    resumed = Trainer(config("split"))
    resumed.load_checkpoint(compact)
    assert resumed.fit().history == full.history[1:]
