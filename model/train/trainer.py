"""The training loop: generator and patch discriminator, exact resume, JSONL logs, validation, export.

One step = one generator update then one discriminator update on the same batch (LaMa's order):
the generator's losses see the current discriminator; the discriminator then learns from the
detached prediction. With a label-free stream (``data.unlabelled_root``) each step also draws a
batch of image-only frames: they join the image losses and the discriminator, never segmentation.
Fill variants (``model.fill``) are fed the classical fill + blind mask instead of the zeroed frame.

Resuming from a checkpoint restores everything that decides the next step —
weights, both optimisers and schedulers, the AMP scaler, the step, the python / numpy / torch
(CPU and CUDA) RNG states, the augmentation RNG and the shuffle position — so on the same device a
resumed run reproduces an uninterrupted one exactly.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import random
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from model.errors import CheckpointError
from model.fill import model_input_for
from model.labels import MODEL_VOID_INDEX, VOID
from model.train import losses
from model.train.config import TrainConfig, TrainConfigError, validate
from model.train.discriminator import NLayerDiscriminator
from model.train.perceptual import build_feature_net
from model.train.sampler import ResumableShuffleSampler
from model.weights import state_sha256

CHECKPOINT_FORMAT = "fishdreamer-train-checkpoint"
CHECKPOINT_VERSION = 1
METRICS_FILE = "metrics.jsonl"


@dataclass
class TrainResult:
    out_dir: Path
    step: int
    wall_time_s: float
    last_checkpoint: Path | None
    weights_dir: Path | None
    history: list[dict[str, float]] = field(default_factory=list)  # per-step losses of this process
    validation: dict[str, float] = field(default_factory=dict)  # the last validation's metrics


def freeze_except(generator: nn.Module, trainable: tuple[str, ...]) -> list[nn.Module]:
    """Freeze every parameter not under a ``trainable`` prefix; returns the modules to keep in eval mode."""
    if not trainable:
        return []
    names = [name for name, _ in generator.named_parameters()]
    unknown = [prefix for prefix in trainable if not any(n.startswith(prefix) for n in names)]
    if unknown:
        raise TrainConfigError(f"model.trainable prefixes match no parameter: {', '.join(unknown)}")
    for name, parameter in generator.named_parameters():
        parameter.requires_grad_(any(name.startswith(prefix) for prefix in trainable))
    leaves = [(name, module) for name, module in generator.named_modules() if not any(module.children())]
    return [module for name, module in leaves if not any((name + ".").startswith(p) for p in trainable)]


def has_truth(image: Tensor, label: Tensor) -> Tensor:
    """bool [B, H, W]: the target has ground truth here (not black-and-void, as beyond a lens' image circle)."""
    return (image.amax(1) > 0) | (label != VOID)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise TrainConfigError(f"run.device={name!r} but no CUDA device is available; use 'cpu' or 'auto'")
    return device


def resolve_amp(amp: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for ``run.amp`` on this device, or None for full fp32."""
    if amp == "off" or (amp == "auto" and device.type != "cuda"):
        return None
    if amp == "auto":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    if amp == "fp16" and device.type != "cuda":
        raise TrainConfigError("run.amp='fp16' needs CUDA; on a CPU use 'bf16' or 'off'")
    return torch.bfloat16 if amp == "bf16" else torch.float16


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)  # also seeds every CUDA device


def _rng_state() -> dict[str, Any]:
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        # numpy's state as plain tensors/ints so checkpoints load with weights_only=True
        "numpy": (kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _lr_factor(config: TrainConfig) -> Callable[[int], float]:
    warmup, total, schedule = config.optim.warmup_steps, max(config.run.steps, 1), config.optim.schedule
    floor = config.optim.min_lr_ratio

    def factor(step: int) -> float:
        if warmup and step < warmup:
            return (step + 1) / warmup
        if schedule == "constant":
            return 1.0
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))

    return factor


def _adamw(params: Iterator[Tensor], lr: float, betas: tuple[float, float], weight_decay: float) -> torch.optim.AdamW:
    params = list(params)
    try:  # the fused kernel is ~4x faster than foreach on a CPU; torch < 2.4 has it on CUDA only
        return torch.optim.AdamW(params, lr=lr, betas=betas, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.AdamW(params, lr=lr, betas=betas, weight_decay=weight_decay)


def build_datasets(config: TrainConfig) -> tuple[Dataset, Dataset | None]:
    """The derived set's train split and (if it exists) its validation split, resized as configured."""
    from model.data.dataset import FisheyeDataset

    root = Path(config.data.root)
    if not root.is_dir():
        raise TrainConfigError(f"data.root {root} does not exist; derive a set first with `fishdreamer derive`")
    size = config.data.image_size or None
    train_set = FisheyeDataset(root, config.data.train_split, size=size)
    val_set = (
        FisheyeDataset(root, config.data.val_split, size=size) if (root / config.data.val_split).is_dir() else None
    )
    return train_set, val_set


def unlabelled_roots(config: TrainConfig) -> list[Path]:
    """``data.unlabelled_root`` as folders: one, or several joined by commas (photographs, skybox frames, …)."""
    return [Path(part.strip()) for part in config.data.unlabelled_root.split(",") if part.strip()]


def build_unlabelled_set(config: TrainConfig) -> Dataset | None:
    """The label-free stream's split (the roots' splits one after another), or None when the config has none."""
    from torch.utils.data import ConcatDataset

    from model.data.dataset import FisheyeDataset

    roots = unlabelled_roots(config)
    if not roots:
        return None
    for root in roots:
        if not root.is_dir():
            raise TrainConfigError(
                f"data.unlabelled_root {root} does not exist; create it with `fishdreamer texture-bf`, "
                "`photo-set`, `skybox-set` or `derive`"
            )
    sets = [FisheyeDataset(root, config.data.unlabelled_split, size=config.data.image_size or None) for root in roots]
    return sets[0] if len(sets) == 1 else ConcatDataset(sets)


def data_fingerprint(root: str | Path) -> dict[str, str]:
    """Identify the derived set: sha256 of its ``manifest.json`` (which lists every file's sha256).

    A set without a manifest (not written by ``fishdreamer derive``) gets a hash of its file list
    and sizes instead, named ``listing_sha256`` so the two are never confused.
    """
    from model.data import MANIFEST_NAME

    root = Path(root)
    manifest = root / MANIFEST_NAME
    if manifest.is_file():
        return {"manifest_sha256": hashlib.sha256(manifest.read_bytes()).hexdigest()}
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(f"{path.relative_to(root).as_posix()}\t{path.stat().st_size}\n".encode())
    return {"listing_sha256": digest.hexdigest()}


class Trainer:
    """Holds the generator, the discriminator, the loss networks and their optimisers for one run."""

    def __init__(
        self,
        config: TrainConfig,
        generator: nn.Module | None = None,
        train_set: Dataset | None = None,
        val_set: Dataset | None = None,
        unlabelled_set: Dataset | None = None,
    ) -> None:
        validate(config)
        self.config = config
        self.device = resolve_device(config.run.device)
        self.amp_dtype = resolve_amp(config.run.amp, self.device)
        self.out_dir = Path(config.run.out_dir)
        if config.run.threads:
            torch.set_num_threads(config.run.threads)
        if self.device.type == "cuda":
            torch.backends.cudnn.benchmark = False  # benchmark picks kernels by timing: not reproducible
            torch.backends.cudnn.deterministic = True
        seed_everything(config.run.seed)

        if train_set is None:
            train_set, val_set = build_datasets(config)
        self.train_set, self.val_set = train_set, val_set
        self.unlabelled_set = unlabelled_set if unlabelled_set is not None else build_unlabelled_set(config)
        self.model_config = None
        if generator is None:
            from model.registry import create_model, get_config

            self.model_config = get_config(config.model.variant, **config.model.overrides)
            generator = create_model(self.model_config)
            if config.model.init_from:
                from model.train.warm_start import warm_start

                warm_start(generator, config.model.init_from, config.model.init_reset)
        self.generator = generator.to(self.device)
        self.frozen = freeze_except(self.generator, config.model.trainable)
        self.fill = getattr(getattr(generator, "config", None), "fill", "none")  # what the generator is fed

        loss, disc = config.loss, config.discriminator
        # a loss weighted 0 is never computed: no discriminator without adv/fm, no φ without hp
        self.discriminator: NLayerDiscriminator | None = None
        if loss.lambda_adv > 0 or loss.lambda_fm > 0:
            self.discriminator = NLayerDiscriminator(3, disc.channels, disc.num_layers, disc.norm).to(self.device)
        self.feature_net: nn.Module | None = None
        if loss.lambda_hp > 0:
            phi = build_feature_net(loss.hrf_weights or None, loss.hrf_seed, loss.hrf_widths, loss.hrf_dilations)
            self.feature_net = phi.to(self.device)

        optim = config.optim
        trainable = [p for p in self.generator.parameters() if p.requires_grad]
        self.opt_g = _adamw(iter(trainable), optim.lr, optim.betas, optim.weight_decay)
        self.sched_g = torch.optim.lr_scheduler.LambdaLR(self.opt_g, _lr_factor(config))
        self.opt_d = self.sched_d = None
        if self.discriminator is not None:
            self.opt_d = _adamw(
                self.discriminator.parameters(), optim.disc_lr, optim.disc_betas, optim.disc_weight_decay
            )
            self.sched_d = torch.optim.lr_scheduler.LambdaLR(self.opt_d, _lr_factor(config))
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype is torch.float16)

        self.sampler = ResumableShuffleSampler(len(self.train_set), optim.batch_size, config.run.seed)
        self.unlabelled_sampler = None
        if self.unlabelled_set is not None:  # its own shuffle, advanced by the same batch count
            self.unlabelled_sampler = ResumableShuffleSampler(
                len(self.unlabelled_set), config.data.unlabelled_batch_size, config.run.seed + 7919
            )
        self.augment_rng = torch.Generator().manual_seed(config.run.seed + 17)
        self.step = 0
        self.batches_consumed = 0
        self.elapsed_s = 0.0  # training wall time summed over every process of this run

    # ----------------------------------------------------------------------------------------------
    # One optimisation step

    def _autocast(self) -> AbstractContextManager:
        if self.amp_dtype is None:
            return nullcontext()
        return torch.autocast(self.device.type, dtype=self.amp_dtype)

    def _prepare(self, batch: dict[str, Any]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(image, label, blind mask, truth) after augmentation; with ``loss.ignore_no_truth`` the label is
        255 where the target has no ground truth (``has_truth``)."""
        image = batch["image"].to(self.device, torch.float32)
        label = batch["label"].to(self.device, torch.int64)
        mask = batch["mask"].to(self.device, torch.float32)
        if self.config.data.hflip:
            flip = torch.rand(image.shape[0], generator=self.augment_rng) < 0.5
            if bool(flip.any()):
                flip = flip.to(self.device)
                image = torch.where(flip.view(-1, 1, 1, 1), image.flip(-1), image)
                label = torch.where(flip.view(-1, 1, 1), label.flip(-1), label)
                mask = torch.where(flip.view(-1, 1, 1, 1), mask.flip(-1), mask)
        truth = has_truth(image, label)
        if self.config.loss.void_as_class:
            label = torch.where(label == VOID, torch.full_like(label, MODEL_VOID_INDEX), label)
        if self.config.loss.ignore_no_truth:
            label = torch.where(truth, label, torch.full_like(label, VOID))
        return image, label, mask, truth

    def _step_optimizer(self, loss: Tensor, optimizer: torch.optim.Optimizer, params: Iterator[Tensor]) -> None:
        optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if self.config.optim.grad_clip > 0:
            self.scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(list(params), self.config.optim.grad_clip)
        self.scaler.step(optimizer)

    def train_step(self, batch: dict[str, Any], unlabelled: dict[str, Any] | None = None) -> dict[str, float]:
        """One generator and one discriminator update; returns the unweighted losses and the totals.

        ``unlabelled`` (image-only frames) joins the image losses and the discriminator only.
        """
        cfg = self.config.loss
        image, label, mask, truth = self._prepare(batch)
        labelled = image.shape[0]
        if unlabelled is not None:
            extra_image, _, extra_mask, extra_truth = self._prepare(unlabelled)
            image, mask = torch.cat([image, extra_image]), torch.cat([mask, extra_mask])
            truth = torch.cat([truth, extra_truth])
        truth = truth if cfg.ignore_no_truth else None
        visible_input = image * (1.0 - mask)
        self.generator.train()
        for module in self.frozen:  # frozen parts keep their BatchNorm statistics and skip dropout
            module.eval()

        terms: dict[str, Tensor] = {}
        with self._autocast():
            predicted_image, seg_logits = self.generator(model_input_for(self.fill, visible_input, mask))
            if truth is not None:  # the target itself where it has no truth: no loss sees those pixels
                predicted_image = torch.where(truth[:, None], predicted_image, image.to(predicted_image.dtype))
            seg_logits = seg_logits[:labelled]  # segmentation losses only where labels exist
            if cfg.lambda_rec > 0:
                terms["rec"] = losses.reconstruction_l1(predicted_image, image)
            if cfg.lambda_hp > 0:
                terms["hp"] = losses.hrf_perceptual_loss(self.feature_net, predicted_image, image)
            if self.discriminator is not None:
                self.discriminator.train()
                self.discriminator.requires_grad_(False)
                fake_logits, fake_features = self.discriminator(predicted_image)
                if cfg.lambda_adv > 0:
                    terms["adv"] = losses.adversarial_generator_loss(fake_logits)
                if cfg.lambda_fm > 0:
                    with torch.no_grad():
                        _, real_features = self.discriminator(image)
                    terms["fm"] = losses.feature_matching_loss(fake_features, real_features)
            if cfg.lambda_ce > 0:
                terms["ce"] = losses.segmentation_cross_entropy(seg_logits, label, VOID)
            if cfg.lambda_lovasz > 0:
                k = cfg.lovasz_stride
                terms["lovasz"] = losses.lovasz_softmax(seg_logits[:, :, ::k, ::k], label[:, ::k, ::k], VOID)
        weights = {"rec": cfg.lambda_rec, "hp": cfg.lambda_hp, "adv": cfg.lambda_adv, "fm": cfg.lambda_fm,
                   "ce": cfg.lambda_ce, "lovasz": cfg.lambda_lovasz}  # fmt: skip
        if not terms:
            raise TrainConfigError("every generator loss weight is 0: nothing to train")
        generator_loss = sum(weights[name] * value for name, value in terms.items())
        self._step_optimizer(generator_loss, self.opt_g, self.generator.parameters())
        logged = {name: float(value.detach()) for name, value in terms.items()}
        logged["g_total"] = float(generator_loss.detach())

        if self.discriminator is not None:
            logged.update(self._discriminator_step(image, predicted_image.detach(), mask))
        self.scaler.update()
        self.sched_g.step()
        if self.sched_d is not None:
            self.sched_d.step()
        self.step += 1
        self.batches_consumed += 1
        return logged

    def _discriminator_step(self, image: Tensor, predicted_image: Tensor, mask: Tensor) -> dict[str, float]:
        cfg = self.config.loss
        self.discriminator.requires_grad_(True)
        with_r1 = cfg.r1_weight > 0 and self.step % cfg.r1_interval == 0
        real = image.detach().requires_grad_(with_r1)
        with self._autocast():
            real_logits, _ = self.discriminator(real)
            fake_logits, _ = self.discriminator(predicted_image)
            d_loss = losses.adversarial_discriminator_loss(real_logits, fake_logits, mask)
        logged = {"d_adv": float(d_loss.detach())}
        total = d_loss
        if with_r1:
            r1 = losses.r1_penalty(real_logits, real)
            total = total + cfg.r1_weight * cfg.r1_interval * r1  # lazy R1: same average strength
            logged["r1"] = float(r1.detach())
        self._step_optimizer(total, self.opt_d, self.discriminator.parameters())
        return logged

    # ----------------------------------------------------------------------------------------------
    # Checkpoints

    def state_dict(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "step": self.step,
            "sampler": self.sampler.position(self.batches_consumed),
            "elapsed_s": self.elapsed_s,
            "generator": self.generator.state_dict(),
            "discriminator": self.discriminator.state_dict() if self.discriminator is not None else None,
            "opt_g": self.opt_g.state_dict(),
            "opt_d": self.opt_d.state_dict() if self.opt_d is not None else None,
            "sched_g": self.sched_g.state_dict(),
            "sched_d": self.sched_d.state_dict() if self.sched_d is not None else None,
            "scaler": self.scaler.state_dict(),
            "rng": _rng_state(),
            "augment_rng": self.augment_rng.get_state(),
        }

    def save_checkpoint(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + ".partial")
        torch.save(self.state_dict(), partial)
        os.replace(partial, path)  # a crash mid-write never leaves a truncated checkpoint behind
        return path

    def load_checkpoint(self, path: str | Path) -> None:
        """Restore a checkpoint written by ``save_checkpoint``; the training settings must match."""
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"checkpoint {path} does not exist")
        state = _read_checkpoint(path)
        saved = TrainConfig.from_dict(state["config"], where=f"{path}:config").training_dict()
        current = self.config.training_dict()
        if saved != current:
            changed = sorted(
                f"{section}.{key}"
                for section in current
                for key in current[section]
                if saved.get(section, {}).get(key) != current[section][key]
            )
            hint = (
                "; run.steps is the cosine schedule's length: to train longer, warm-start a new run from its export"
                " (model.init_from)"
                if "run.steps" in changed and "steps" in saved["run"]  # not when the schedule itself changed
                else ""
            )
            raise CheckpointError(
                f"{path} was trained with different settings ({', '.join(changed)}); resume with the same config{hint}"
            )
        self.generator.load_state_dict(_full_generator_state(state, self.generator.state_dict(), path))
        self.opt_g.load_state_dict(state["opt_g"])
        self.sched_g.load_state_dict(state["sched_g"])
        if self.discriminator is not None:
            self.discriminator.load_state_dict(state["discriminator"])
            self.opt_d.load_state_dict(state["opt_d"])
            self.sched_d.load_state_dict(state["sched_d"])
        self.scaler.load_state_dict(state["scaler"])
        self.step = int(state["step"])
        self.batches_consumed = int(state["sampler"]["batches_consumed"])
        self.elapsed_s = float(state["elapsed_s"])
        self.augment_rng.set_state(state["augment_rng"])
        _set_rng_state(state["rng"])

    def _prune_checkpoints(self) -> None:
        keep = self.config.run.keep_checkpoints
        old = sorted((self.out_dir / "checkpoints").glob("step_*.pt"))
        for path in old[: max(0, len(old) - keep)]:
            path.unlink()

    # ----------------------------------------------------------------------------------------------
    # Validation and export

    def validate(self) -> dict[str, float]:
        """PSNR / SSIM (whole, blind area) and mIoU (whole, in-FoV, beyond-FoV) on the validation split."""
        from model.train.validation import evaluate_generator

        if self.val_set is None:
            return {}
        devices = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):  # validating at any step never changes training
            return evaluate_generator(
                self.generator,
                self.val_set,
                device=self.device,
                batch_size=self.config.run.val_batch_size,
                max_samples=self.config.run.val_samples,
                autocast=self._autocast,
                fill=self.fill,
            )

    def _unlabelled_provenance(self) -> dict[str, Any]:
        if self.unlabelled_set is None:
            return {}
        roots = unlabelled_roots(self.config)
        if len(roots) == 1:
            fingerprint = data_fingerprint(roots[0]) if roots[0].is_dir() else {}
            return {"unlabelled": {"root": str(roots[0]), **fingerprint, "samples": len(self.unlabelled_set)}}
        parts = getattr(self.unlabelled_set, "datasets", [])
        each = [
            {"root": str(root), **(data_fingerprint(root) if root.is_dir() else {}), "samples": len(part)}
            for root, part in zip(roots, parts, strict=False)
        ]
        return {"unlabelled": {"roots": each, "samples": len(self.unlabelled_set)}}

    def export(self, validation: dict[str, float], extra: dict[str, Any] | None = None) -> Path | None:
        if self.model_config is None:  # a stand-in generator has no variant to record
            return None
        from model.weights import hardware_summary, save_weights

        root = Path(self.config.data.root)
        provenance = {
            "trained_with": "fishdreamer train",
            "steps": self.step,
            "wall_time_s": round(self.elapsed_s, 1),
            "hardware": {**hardware_summary(), "device": str(self.device),
                         "amp": str(self.amp_dtype).replace("torch.", "") if self.amp_dtype else "off"},
            "data": {
                "root": str(root),
                **(data_fingerprint(root) if root.is_dir() else {}),
                "train_samples": len(self.train_set),
                "val_samples": len(self.val_set) if self.val_set is not None else 0,
                **self._unlabelled_provenance(),
            },
            "validation": validation,
            "train_config": self.config.to_dict(),
            **(extra or {}),
        }  # fmt: skip
        return save_weights(self.generator, self.model_config, self.out_dir / "weights", provenance)

    # ----------------------------------------------------------------------------------------------
    # The loop

    def _loader(self, dataset: Dataset | None = None, sampler: ResumableShuffleSampler | None = None) -> DataLoader:
        dataset, sampler = dataset or self.train_set, sampler or self.sampler
        sampler.start_batch = self.batches_consumed
        return DataLoader(
            dataset,
            batch_size=sampler.batch_size,
            sampler=sampler,
            num_workers=self.config.data.num_workers,
            drop_last=True,
            pin_memory=self.device.type == "cuda",
            persistent_workers=False,
            # its own generator: building the iterator must not draw from the global RNG we restore
            generator=torch.Generator().manual_seed(self.config.run.seed + 1),
        )

    def _trim_log(self, log_path: Path) -> None:
        """After a resume, drop log lines a crashed run wrote beyond the checkpoint's step."""
        if not log_path.exists():
            return
        kept = [line for line in log_path.read_text().splitlines() if line and json.loads(line)["step"] <= self.step]
        log_path.write_text("".join(line + "\n" for line in kept))

    def fit(
        self, max_steps: int | None = None, provenance: dict[str, Any] | None = None,
        time_limit_s: float | None = None,
    ) -> TrainResult:  # fmt: skip
        """Train until ``run.steps`` (or ``max_steps``, which stops early without changing the schedule).

        ``time_limit_s``: stop after the first step that ends that many seconds after ``fit`` began, with a
        checkpoint written there (a lease on a borrowed GPU ends at a fixed time; ``--resume`` goes on).
        """
        run = self.config.run
        target = run.steps if max_steps is None else max_steps
        deadline = time.perf_counter() + time_limit_s if time_limit_s is not None else None
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.out_dir / METRICS_FILE
        self._trim_log(log_path)
        writer = _tensorboard_writer(self.out_dir / "tensorboard")
        progress = _progress_bar(run.progress, total=target, initial=self.step)
        history: list[dict[str, float]] = []
        window: list[dict[str, float]] = []
        last_checkpoint: Path | None = None
        validation: dict[str, float] = {}
        batches = iter(self._loader()) if self.step < target else iter(())
        unlabelled_batches = None
        if self.unlabelled_sampler is not None and self.step < target:
            unlabelled_batches = iter(self._loader(self.unlabelled_set, self.unlabelled_sampler))
        window_start = time.perf_counter()
        with log_path.open("a") as log:
            while self.step < target:
                started = time.perf_counter()
                extra = next(unlabelled_batches) if unlabelled_batches is not None else None
                logged = self.train_step(next(batches), extra)
                self.elapsed_s += time.perf_counter() - started
                history.append(logged)
                window.append(logged)
                if not all(math.isfinite(v) for v in logged.values()):
                    raise FloatingPointError(f"non-finite loss at step {self.step}: {logged}")
                progress.update(1)
                progress.set_postfix({k: f"{v:.3g}" for k, v in logged.items()}, refresh=False)
                finishing = self.step == target or (deadline is not None and time.perf_counter() >= deadline)
                if self.step % run.log_interval == 0 or finishing:
                    seconds = (time.perf_counter() - window_start) / len(window)
                    keys = dict.fromkeys(k for w in window for k in w)  # r1 appears on lazy steps only
                    means = {k: float(np.mean([w[k] for w in window if k in w])) for k in keys}
                    record = {"step": self.step, "kind": "train", **means, "lr": self.sched_g.get_last_lr()[0],
                              "sec_per_step": seconds, "elapsed_s": self.elapsed_s}  # fmt: skip
                    _write_record(log, writer, record)
                    window, window_start = [], time.perf_counter()
                if (run.val_interval and self.step % run.val_interval == 0) or finishing:
                    validation = self.validate()
                    if validation:
                        _write_record(log, writer, {"step": self.step, "kind": "val", **validation})
                if (run.checkpoint_interval and self.step % run.checkpoint_interval == 0) or finishing:
                    last_checkpoint = self.save_checkpoint(self.out_dir / "checkpoints" / f"step_{self.step:07d}.pt")
                    self.save_checkpoint(self.out_dir / "checkpoints" / "last.pt")
                    self._prune_checkpoints()
                if finishing:
                    break
        progress.close()
        if writer is not None:
            writer.close()
        weights_dir = self.export(validation, provenance) if run.export and self.step >= run.steps else None
        return TrainResult(self.out_dir, self.step, self.elapsed_s, last_checkpoint, weights_dir, history, validation)


def _write_record(log: Any, writer: Any, record: dict[str, Any]) -> None:
    log.write(json.dumps(record) + "\n")
    log.flush()
    if writer is not None:
        for key, value in record.items():
            if key not in ("step", "kind") and isinstance(value, (int, float)):
                writer.add_scalar(f"{record['kind']}/{key}", value, record["step"])


def _tensorboard_writer(path: Path) -> Any:
    """A SummaryWriter when the tensorboard package is installed, else None (JSONL is always written)."""
    try:
        import tensorboard  # noqa: F401
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(path))


def _progress_bar(enabled: bool, total: int, initial: int) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, desc="train", unit="step", dynamic_ncols=True)


def train(
    config: TrainConfig,
    resume: str | Path | None = None,
    max_steps: int | None = None,
    provenance: dict[str, Any] | None = None,
    time_limit_s: float | None = None,
) -> TrainResult:
    """Build a trainer for ``config``, optionally resume from a checkpoint, and run it.

    ``provenance`` entries (e.g. the command line) are added to the exported weights' record.
    """
    trainer = Trainer(config)
    if resume is not None:
        trainer.load_checkpoint(resume)
    return trainer.fit(max_steps=max_steps, provenance=provenance, time_limit_s=time_limit_s)


def _full_generator_state(state: dict[str, Any], start: dict[str, Tensor], where: str | Path) -> dict[str, Tensor]:
    """A checkpoint's generator tensors; a compact one holds only those that training changed or that the run
    initialised at random, and takes the rest from ``start`` (the generator warm-started from ``model.init_from``)."""
    if "generator_start_sha256" not in state:
        return state["generator"]
    rest = {k: v for k, v in start.items() if k not in state["generator"]}
    if state_sha256(rest) != state["generator_start_sha256"]:
        raise CheckpointError(
            f"{where} is compact: it holds what training changed, on top of the weights the run started from, "
            "and model.init_from no longer holds those weights"
        )
    return {**start, **state["generator"]}


def _read_checkpoint(checkpoint: Path) -> dict[str, Any]:
    try:
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"cannot read training checkpoint {checkpoint} (weights_only=True): {exc}") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{checkpoint} is not a `fishdreamer train` checkpoint")
    return state


def _start_generator(saved: TrainConfig) -> tuple[nn.Module, Any, set[str]]:
    """The generator as a run with this config builds it before step 1, its model config, and the names
    left at their (seeded) random initialisation, which only the run itself can rebuild."""
    from model.registry import create_model, get_config

    model_config = get_config(saved.model.variant, **saved.model.overrides)
    generator = create_model(model_config)
    fresh = set(generator.state_dict())
    if saved.model.init_from:
        from model.train.warm_start import warm_start

        fresh = warm_start(generator, saved.model.init_from, saved.model.init_reset)
    return generator, model_config, fresh


def compact_checkpoint(checkpoint: str | Path, out: str | Path) -> Path:
    """Write ``checkpoint`` with only the generator tensors that differ from what ``model.init_from`` gives (and
    those the run initialised at random): for a run that trains part of the model, what a resume needs fits
    where the full checkpoint does not (a borrowed GPU returns files of at most 16 MiB). ``--resume`` reads it
    when ``model.init_from`` still holds the tensors it does not."""
    checkpoint, out = Path(checkpoint), Path(out)
    state = _read_checkpoint(checkpoint)
    saved = TrainConfig.from_dict(state["config"], where=f"{checkpoint}:config")
    if not saved.model.init_from:
        raise CheckpointError(f"{checkpoint}: the run started from no weights (model.init_from): nothing to compact")
    start_generator, _, fresh = _start_generator(saved)
    start = start_generator.state_dict()
    generator = _full_generator_state(state, start, checkpoint)
    state["generator"] = {k: v for k, v in generator.items() if k in fresh or not torch.equal(v, start[k])}
    state["generator_start_sha256"] = state_sha256({k: v for k, v in start.items() if k not in state["generator"]})
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    torch.save(state, partial)
    os.replace(partial, out)
    return out


def export_checkpoint(checkpoint: str | Path, out_dir: str | Path) -> Path:
    """Write the generator of a training checkpoint (e.g. the one with the best val) as weights.

    The provenance records the checkpoint, its step and the validation the run logged at that step.
    """
    from model.weights import hardware_summary, save_weights

    checkpoint = Path(checkpoint)
    state = _read_checkpoint(checkpoint)
    saved = TrainConfig.from_dict(state["config"], where=f"{checkpoint}:config")
    if "generator_start_sha256" in state:
        generator, model_config, _ = _start_generator(saved)
    else:  # a full checkpoint: no warm start to read
        from model.registry import create_model, get_config

        model_config = get_config(saved.model.variant, **saved.model.overrides)
        generator = create_model(model_config)
    generator.load_state_dict(_full_generator_state(state, generator.state_dict(), checkpoint))
    step = int(state["step"])
    log = Path(saved.run.out_dir) / METRICS_FILE
    validation = {}
    if log.is_file():
        for line in log.read_text().splitlines():
            record = json.loads(line)
            if record.get("kind") == "val" and record.get("step") == step:
                validation = {k: v for k, v in record.items() if k not in ("step", "kind")}
    provenance = {
        "trained_with": "fishdreamer train", "steps": step, "wall_time_s": round(float(state["elapsed_s"]), 1),
        "exported_from": str(checkpoint), "hardware": hardware_summary(), "validation": validation,
        "train_config": saved.to_dict(),
    }  # fmt: skip
    return save_weights(generator, model_config, out_dir, provenance)
