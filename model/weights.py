"""The project's weights format: a directory with ``model.safetensors`` and ``config.json``.

Loading reads two local files and never touches the network or unpickles anything.
"""

from __future__ import annotations

import hashlib
import json
import platform
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from model.config import FishDreamerConfig
from model.errors import WeightsError

FORMAT_NAME = "fishdreamer-weights"
FORMAT_VERSION = 1
TENSORS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
EMBEDDED_DEFAULT = Path(__file__).resolve().parent / "weights" / "default"


@dataclass
class WeightsInfo:
    path: Path
    config: FishDreamerConfig
    parameters: int
    tensors: int
    sha256: str
    provenance: dict = field(default_factory=dict)
    classes: list[str] = field(default_factory=list)
    palette: list[list[int]] = field(default_factory=list)

    @property
    def variant(self) -> str:
        return self.config.name

    @property
    def input_size(self) -> int:
        return self.config.img_size


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def state_sha256(state: dict[str, torch.Tensor]) -> str:
    """sha256 of a state dict's names, dtypes, shapes and values in name order: unlike a file's sha256 it
    does not depend on the file's layout (insertion order; safetensors writes ``__metadata__`` from a hash
    map, so even saves of the same dict differ)."""
    digest = hashlib.sha256()
    for name in sorted(state):
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def hardware_summary() -> dict:
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "cpu_threads": torch.get_num_threads(),
    }
    if torch.cuda.is_available():
        info["cuda_device"] = torch.cuda.get_device_name(0)
    return info


def save_weights(model: nn.Module, config: FishDreamerConfig, out_dir: str | Path, provenance: dict) -> Path:
    """Write ``model.safetensors`` + ``config.json`` into ``out_dir`` and return the directory."""
    from model.labels import CLASS_NAMES, PALETTE

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tensors_path = out / TENSORS_FILE
    save_file(state, str(tensors_path), metadata={"format": FORMAT_NAME, "variant": config.name})
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "variant": config.name,
        "input_size": config.img_size,
        "num_classes": config.num_classes,
        "classes": [*CLASS_NAMES, "void"][: config.num_classes],
        "palette": PALETTE.tolist(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "tensors": len(state),
        "sha256": file_sha256(tensors_path),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "provenance": provenance,
        "model": config.to_dict(),
    }
    (out / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    return out


def _resolve(path: str | Path) -> Path:
    path = Path(path)
    if path.is_file() and path.name in (TENSORS_FILE, CONFIG_FILE):
        path = path.parent
    if not path.exists():
        raise WeightsError(f"no weights at {path}: expected a directory holding {TENSORS_FILE} and {CONFIG_FILE}")
    if not path.is_dir():
        raise WeightsError(f"{path} is a file; point at the weights directory (with {TENSORS_FILE} and {CONFIG_FILE})")
    for name in (TENSORS_FILE, CONFIG_FILE):
        if not (path / name).is_file():
            raise WeightsError(f"{path} has no {name}; a weights directory holds {TENSORS_FILE} and {CONFIG_FILE}")
    return path


def read_weights_info(path: str | Path, verify_hash: bool = False) -> WeightsInfo:
    """Read and check ``config.json`` (and optionally the tensor file's hash) without building a model."""
    root = _resolve(path)
    try:
        meta = json.loads((root / CONFIG_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise WeightsError(f"{root / CONFIG_FILE} is not valid JSON: {exc}") from None
    if meta.get("format") != FORMAT_NAME:
        raise WeightsError(f"{root / CONFIG_FILE} is not a {FORMAT_NAME} config (format={meta.get('format')!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise WeightsError(
            f"{root} uses weights format version {meta.get('format_version')}; "
            f"this build reads version {FORMAT_VERSION}"
        )
    try:
        config = FishDreamerConfig.from_dict(meta["model"])
    except (KeyError, TypeError, ValueError) as exc:
        raise WeightsError(f"{root / CONFIG_FILE} has an unusable model config: {exc}") from None
    sha = meta.get("sha256", "")
    if verify_hash and sha and file_sha256(root / TENSORS_FILE) != sha:
        raise WeightsError(f"{root / TENSORS_FILE} does not match the sha256 in {CONFIG_FILE}: the file is corrupt")
    return WeightsInfo(
        root,
        config,
        int(meta.get("parameters", 0)),
        int(meta.get("tensors", 0)),
        sha,
        meta.get("provenance", {}),
        meta.get("classes", []),
        meta.get("palette", []),
    )


def load_state(root: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(root / TENSORS_FILE))
    except (SafetensorError, OSError, ValueError) as exc:
        raise WeightsError(f"{root / TENSORS_FILE} cannot be read (truncated or not safetensors): {exc}") from None


def load_weights(path: str | Path | None = None, device: str | torch.device = "cpu") -> tuple[nn.Module, WeightsInfo]:
    """Build the model its config names and load its tensors; ``None`` means the embedded default."""
    from model.registry import create_model

    if path is None:
        path = EMBEDDED_DEFAULT
        if not (EMBEDDED_DEFAULT / TENSORS_FILE).exists():
            raise WeightsError(f"the embedded default weights are missing from {EMBEDDED_DEFAULT}")
    info = read_weights_info(path)
    state = load_state(info.path)
    model = create_model(info.config)
    check_state_matches(model.state_dict(), state, source=str(info.path / TENSORS_FILE))
    model.load_state_dict(state, strict=True)
    return model.to(device).eval(), info


def check_state_matches(expected: dict[str, torch.Tensor], given: dict[str, torch.Tensor], source: str) -> None:
    """Raise a WeightsError listing missing, unexpected and mis-shaped tensors."""
    missing = sorted(set(expected) - set(given))
    unexpected = sorted(set(given) - set(expected))
    misshaped = [
        f"{k}: file {tuple(given[k].shape)} {given[k].dtype}, model {tuple(expected[k].shape)} {expected[k].dtype}"
        for k in sorted(set(expected) & set(given))
        if given[k].shape != expected[k].shape or given[k].dtype != expected[k].dtype
    ]
    problems = [
        (label, items)
        for label, items in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", misshaped))
        if items
    ]
    if problems:
        raise WeightsError(
            f"{source} does not fit the model: "
            + "; ".join(f"{len(items)} {label} ({format_list(items)})" for label, items in problems)
        )


def format_list(items: list[str], limit: int = 8) -> str:
    shown = ", ".join(items[:limit])
    return shown + (f", … and {len(items) - limit} more" if len(items) > limit else "")
