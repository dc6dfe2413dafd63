"""A training run's configuration: one TOML file, read into typed dataclasses with the paper's defaults.

Sections ``[model]``, ``[data]``, ``[loss]``, ``[discriminator]``, ``[optim]`` and ``[run]``; any
key left out keeps the default below. Relative paths are taken from the current directory.
A loss weight of 0 skips that loss's computation entirely (for fast CPU runs).
"""

from __future__ import annotations

import dataclasses
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from model.errors import FishDreamerError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 needs the backport
    import tomli as tomllib


class TrainConfigError(FishDreamerError, ValueError):
    """The training configuration is unreadable or has an unknown key or a value of the wrong type."""


@dataclass
class ModelSection:
    variant: str = "fishdreamer-compact"
    overrides: dict[str, Any] = field(default_factory=dict)  # passed to create_model(variant, **overrides)
    init_from: str = ""  # a weights directory to warm-start from (model/train/warm_start.py); "" = from scratch
    init_reset: tuple[str, ...] = ()  # parameter-name prefixes that keep their fresh initialisation
    # parameter-name prefixes that train; () = all. The rest is frozen (no gradient, BatchNorm statistics
    # kept), e.g. the image head alone, so the segmentation of the warm start stays exactly as it was.
    trainable: tuple[str, ...] = ()


@dataclass
class DataSection:
    root: str = "data/synthstreet-bf"  # a set written by `fishdreamer derive`
    train_split: str = "train"
    val_split: str = "val"
    image_size: int = 0  # square side the samples are resized to; 0 keeps the derived size
    hflip: bool = True  # random horizontal flips (a fisheye image stays a valid fisheye image)
    num_workers: int = 0
    # A second, label-free stream (an image-only derived set, e.g. `fishdreamer texture-bf`; several roots
    # joined by commas are read one after another): each step adds this many of its frames to the batch;
    # they feed the image losses only, never segmentation.
    unlabelled_root: str = ""
    unlabelled_split: str = "train"
    unlabelled_batch_size: int = 0


@dataclass
class LossSection:
    # The paper's weights (§Training): λ_adv=20, λ_hp=60, λ_fm=200, λ_rec=20, λ_ce=30, λ_lovasz=10.
    lambda_adv: float = 20.0
    lambda_hp: float = 60.0
    lambda_fm: float = 200.0
    lambda_rec: float = 20.0
    lambda_ce: float = 30.0
    lambda_lovasz: float = 10.0
    lovasz_stride: int = 1  # Lovász-softmax on every k-th pixel row/column (its sort dominates on CPU)
    r1_weight: float = 0.001  # LaMa's R1 coefficient; 0 disables the penalty
    r1_interval: int = 1  # lazy R1 (StyleGAN2): every k-th D step, weight scaled by k
    # The release trains void as class 19 (label 255 → 19); false ignores void pixels instead.
    void_as_class: bool = True
    # Pixels without ground truth (black and void in the target: e.g. beyond a lens' image circle) count
    # in no loss, so no model learns to paint black where a scene continues.
    ignore_no_truth: bool = False
    # HRF-PL feature network φ: empty = the documented default, a seeded RANDOM (not pretrained)
    # dilated ResNet-style net (model/train/perceptual.py); else a .safetensors / torch state_dict file.
    hrf_weights: str = ""
    hrf_seed: int = 0
    hrf_widths: tuple[int, ...] = (16, 32, 64, 64, 64)
    hrf_dilations: tuple[int, ...] = (2, 4)


@dataclass
class DiscriminatorSection:
    channels: int = 64
    num_layers: int = 3
    norm: str = "batch"  # batch | instance | none


@dataclass
class OptimSection:
    # AdamW, lr 2.5e-4, β (0.9, 0.999), weight decay 1e-2, batch 8 (paper §Implementation details).
    lr: float = 2.5e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 1e-2
    disc_lr: float = 2.5e-4
    disc_betas: tuple[float, float] = (0.9, 0.999)
    disc_weight_decay: float = 1e-2
    batch_size: int = 8
    schedule: str = "constant"  # constant | cosine (both after `warmup_steps` of linear warm-up)
    warmup_steps: int = 0
    min_lr_ratio: float = 0.0  # cosine floor as a fraction of lr
    grad_clip: float = 0.0  # max global grad norm; 0 = off


@dataclass
class RunSection:
    steps: int = 1000
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: int = 0  # torch intra-op CPU threads; 0 = torch's default (one per core)
    amp: str = "auto"  # auto (bf16/fp16 autocast on CUDA, off on CPU) | off | bf16 | fp16
    out_dir: str = "runs/train"
    log_interval: int = 10
    val_interval: int = 500  # 0 = only at the end
    val_samples: int = 0  # validation images per evaluation; 0 = the whole split
    val_batch_size: int = 8
    checkpoint_interval: int = 500  # 0 = only at the end
    keep_checkpoints: int = 2  # newest step checkpoints kept besides last.pt
    export: bool = True  # write the generator with model.weights.save_weights at the end
    progress: bool = True  # tqdm progress bar


@dataclass
class TrainConfig:
    model: ModelSection = field(default_factory=ModelSection)
    data: DataSection = field(default_factory=DataSection)
    loss: LossSection = field(default_factory=LossSection)
    discriminator: DiscriminatorSection = field(default_factory=DiscriminatorSection)
    optim: OptimSection = field(default_factory=OptimSection)
    run: RunSection = field(default_factory=RunSection)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "config") -> TrainConfig:
        return _build(cls, data, where)

    def training_dict(self) -> dict[str, Any]:
        """Everything that changes the optimisation trajectory (what a resume must keep identical)."""
        data = self.to_dict()
        run = data.pop("run")
        data["run"] = {"seed": run["seed"], "amp": run["amp"]}
        if data["optim"]["schedule"] != "constant":
            data["run"]["steps"] = run["steps"]  # the cosine's length: another value bends the rest of the schedule
        data["data"].pop("num_workers")
        data["data"].pop("root")  # a moved set is still the same set
        data["data"].pop("unlabelled_root")
        return data


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise TrainConfigError(f"{where} must be a list, got {value!r}")
        item_types = typing.get_args(annotation)
        item = item_types[0]
        if item_types[-1] is not Ellipsis and len(value) != len(item_types):
            raise TrainConfigError(f"{where} must have {len(item_types)} entries, got {len(value)}")
        return tuple(_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise TrainConfigError(f"{where} must be a table, got {value!r}")
        return dict(value)
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if annotation in (int, float) and isinstance(value, bool):
        raise TrainConfigError(f"{where} must be a number, got {value!r}")
    if isinstance(annotation, type) and not isinstance(value, annotation):
        raise TrainConfigError(f"{where} must be {annotation.__name__}, got {value!r}")
    return value


def _build(cls: type, table: dict[str, Any], where: str) -> Any:
    if not isinstance(table, dict):
        raise TrainConfigError(f"{where} must be a table")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise TrainConfigError(f"unknown key(s) {', '.join(unknown)} in {where}; known: {', '.join(sorted(known))}")
    values = {}
    for name, value in table.items():
        annotation = hints[name]
        key = f"{where}.{name}"
        if dataclasses.is_dataclass(annotation):
            values[name] = _build(annotation, value, key)
        else:
            values[name] = _coerce(value, annotation, key)
    return cls(**values)


def load_config(path: str | Path) -> TrainConfig:
    """Read a TOML training config; unknown keys and wrong types fail with the key's name."""
    path = Path(path)
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TrainConfigError(f"training config {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise TrainConfigError(f"training config {path} is not valid TOML: {exc}") from None
    config = _build(TrainConfig, table, str(path))
    validate(config)
    return config


def validate(config: TrainConfig) -> None:
    """Reject values no run could use, naming the key and the allowed range."""
    checks = [
        (config.optim.batch_size >= 1, "optim.batch_size must be at least 1"),
        (config.run.steps >= 0, "run.steps must be >= 0"),
        (
            config.data.image_size == 0 or config.data.image_size % 32 == 0,
            "data.image_size must be 0 or a multiple of 32 (the generator's stride)",
        ),
        (config.optim.schedule in ("constant", "cosine"), "optim.schedule must be 'constant' or 'cosine'"),
        (config.run.amp in ("auto", "off", "bf16", "fp16"), "run.amp must be auto, off, bf16 or fp16"),
        (config.discriminator.norm in ("batch", "instance", "none"), "discriminator.norm must be batch|instance|none"),
        (config.loss.r1_interval >= 1, "loss.r1_interval must be >= 1"),
        (config.loss.lovasz_stride >= 1, "loss.lovasz_stride must be >= 1"),
        (
            all(v >= 0 for k, v in dataclasses.asdict(config.loss).items() if k.startswith("lambda")),
            "loss weights must be >= 0",
        ),
        (config.run.log_interval >= 1, "run.log_interval must be >= 1"),
        (config.run.threads >= 0, "run.threads must be >= 0 (0 = torch's default)"),
        (config.data.unlabelled_batch_size >= 0, "data.unlabelled_batch_size must be >= 0"),
        (
            (config.data.unlabelled_batch_size > 0) == bool(config.data.unlabelled_root),
            "data.unlabelled_root and data.unlabelled_batch_size > 0 go together (both or neither)",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise TrainConfigError(message)


def apply_overrides(config: TrainConfig, assignments: list[str]) -> TrainConfig:
    """``config`` with each ``section.key=value`` (a TOML literal) set, validated again."""
    table = config.to_dict()
    for assignment in assignments:
        key, sep, literal = assignment.partition("=")
        section, _, name = key.partition(".")
        if not sep or section not in table or not name:
            raise TrainConfigError(f"--set {assignment!r}: expected section.key=value, e.g. loss.lambda_adv=0")
        try:
            table[section][name] = tomllib.loads(f"v = {literal}")["v"]
        except tomllib.TOMLDecodeError:
            raise TrainConfigError(
                f'--set {assignment!r}: {literal!r} is not a TOML value; quote strings, e.g. run.device="cuda"'
            ) from None
    config = TrainConfig.from_dict(table, where="--set")
    validate(config)
    return config
