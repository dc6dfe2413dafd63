"""Import of the authors' released PyTorch Lightning checkpoint into ``fishdreamer-s``.

The checkpoint is read without executing code: ``torch.load(weights_only=True)`` first; if that
refuses only because the Lightning dict carries config objects (hyper-parameters), a restricted
unpickler retries, turning allow-listed config classes into inert placeholders and refusing
everything else. Generator tensors are checked against the manifest (model/official_manifest.tsv).

The release's PPM gap (OFFICIAL.md, Quirks): its four PPM convs are unregistered, so the checkpoint
has no weights for them and every authors' process draws fresh random ones. A checkpoint that carries
them anyway (a top-level ``release_ppm`` dict, as the golden fixture writes and a user may have saved
from their own run, or ``generator.bi_decoder.psp_modules.*`` tensors in its state_dict) gives them;
otherwise we draw them once from a fixed seed (mmcv's Kaiming-normal fan-out init, BatchNorm at
defaults). Either way they are stored with the imported weights, so an imported model is the same in
every process, and the provenance says which it was.
"""

from __future__ import annotations

import csv
import io
import pickle
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import torch

from model.errors import CheckpointError
from model.registry import get_config
from model.swin import relative_position_index
from model.weights import file_sha256, format_list, save_weights

MANIFEST_PATH = Path(__file__).resolve().parent / "official_manifest.tsv"
GENERATOR_PREFIX = "generator."
RELEASE_VARIANT = "fishdreamer-s"
PPM_PREFIX = "bi_decoder.psp_modules."
RELEASE_PPM_ENTRY = "release_ppm"  # top-level checkpoint key holding the PPM tensors, when someone saved them
DEFAULT_PPM_SEED = 0
# The release's own module path, bi_decoder.psp_modules.list[i][0].X, in state_dict spelling.
_RELEASE_PPM_NAME = re.compile(r"^bi_decoder\.psp_modules\.list\.(\d+)\.0\.")

# Config classes a Lightning checkpoint may pickle in its hyper-parameters: stubbed, never built.
_INERT_MODULE_PREFIXES = (
    "omegaconf",
    "pytorch_lightning",
    "lightning",
    "lightning_fabric",
    "argparse",
    "typing",
    "pathlib",
    "collections",
    "numpy",
)


@dataclass(frozen=True)
class ManifestEntry:
    key: str  # without the ``generator.`` prefix
    shape: tuple[int, ...]
    dtype: torch.dtype


def read_manifest(path: Path = MANIFEST_PATH) -> list[ManifestEntry]:
    entries = []
    with path.open(newline="") as handle:
        for row in csv.DictReader(handle, delimiter="\t"):
            shape = () if row["shape"] == "scalar" else tuple(int(d) for d in row["shape"].split("x"))
            key = row["key"].removeprefix(GENERATOR_PREFIX)
            entries.append(ManifestEntry(key, shape, getattr(torch, row["dtype"])))
    return entries


class _Inert:
    """Placeholder for an allow-listed config object: absorbs its state, runs nothing."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args = args

    def __setstate__(self, state: object) -> None:
        self.state = state

    def __call__(self, *args: object, **kwargs: object) -> _Inert:
        return _Inert(*args)


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> object:
        if module.startswith("torch") and (name.startswith("_rebuild") or name.endswith("Storage")):
            return super().find_class(module, name)
        if module == "collections" and name == "OrderedDict":
            return super().find_class(module, name)
        if module.split(".")[0] in _INERT_MODULE_PREFIXES and name[:1].isupper():
            return type(name, (_Inert,), {"__module__": module})
        raise CheckpointError(
            f"the checkpoint refers to {module}.{name}, which would execute code when unpickled; refusing to load it"
        )


class _RestrictedPickleModule:
    Unpickler = _RestrictedUnpickler
    load = staticmethod(pickle.load)


def load_checkpoint_safely(path: str | Path) -> dict:
    """Read a ``.ckpt`` without executing code, or raise a CheckpointError saying why not."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(
            f"{path} is not a PyTorch checkpoint archive (truncated, or saved with the legacy format); "
            "re-download it or re-save it with torch.save"
        )
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first_error = str(exc).splitlines()[0]
        if "GLOBAL" not in str(exc) and "global" not in str(exc):
            raise CheckpointError(f"{path} cannot be read safely: {first_error}") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(f"{path} is truncated or corrupt: {str(exc).splitlines()[0]}") from None
    try:
        return torch.load(path, map_location="cpu", weights_only=False, pickle_module=_RestrictedPickleModule)
    except CheckpointError:
        raise
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError, TypeError) as exc:
        raise CheckpointError(f"{path} cannot be read safely ({first_error}; restricted retry: {exc})") from None


def extract_generator_state(checkpoint: object) -> dict[str, torch.Tensor]:
    """The ``generator.*`` tensors of a Lightning checkpoint, prefix removed; other modules ignored."""
    state = checkpoint.get("state_dict") if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict):
        raise CheckpointError("the checkpoint has no 'state_dict' dict; is it a PyTorch Lightning checkpoint?")
    generator = {k[len(GENERATOR_PREFIX) :]: v for k, v in state.items() if k.startswith(GENERATOR_PREFIX)}
    if not generator:
        raise CheckpointError("the checkpoint's state_dict has no 'generator.' tensors")
    not_tensors = [k for k, v in generator.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise CheckpointError(f"generator entries that are not tensors: {format_list(not_tensors)}")
    return generator


def verify_against_manifest(state: dict[str, torch.Tensor], manifest: list[ManifestEntry]) -> None:
    expected = {e.key: e for e in manifest}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    misshaped = [
        f"{k}: checkpoint {tuple(state[k].shape)} {state[k].dtype}, expected {expected[k].shape} {expected[k].dtype}"
        for k in sorted(set(expected) & set(state))
        if tuple(state[k].shape) != expected[k].shape or state[k].dtype != expected[k].dtype
    ]
    problems = [
        f"{len(v)} {label}: {format_list(v)}"
        for label, v in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", misshaped))
        if v
    ]
    if problems:
        raise CheckpointError("the generator does not match the release manifest — " + "; ".join(problems))
    # The index buffers are deterministic: a mismatch means a different window convention, not other weights.
    for key, tensor in state.items():
        if key.endswith("relative_position_index"):
            window = round(tensor.shape[0] ** 0.5)
            if not torch.equal(tensor, relative_position_index(window)):
                raise CheckpointError(f"{key} differs from Swin's relative position index for window {window}")


def seed_release_ppm(model: torch.nn.Module, seed: int = DEFAULT_PPM_SEED) -> list[str]:
    """Fill the PPM convs the release never saved from a fixed seed; returns the tensor names set."""
    generator = torch.Generator().manual_seed(seed)
    filled = []
    for name, tensor in model.state_dict().items():
        if not name.startswith(PPM_PREFIX):
            continue
        if name.endswith("conv.weight"):
            fan_out = tensor.shape[0] * tensor.shape[2] * tensor.shape[3]
            tensor.copy_(torch.randn(tensor.shape, generator=generator) * (2.0 / fan_out) ** 0.5)
        elif name.endswith(("bn.weight", "bn.running_var")):
            tensor.fill_(1.0)
        elif name.endswith(("bn.bias", "bn.running_mean", "bn.num_batches_tracked")):
            tensor.zero_()
        filled.append(name)
    return filled


def checkpoint_filter_fn(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Map release tensor names onto ours: they are identical by construction (checked by the manifest)."""
    return dict(state)


def extract_release_ppm(checkpoint: dict, generator_state: dict[str, torch.Tensor]) -> tuple[dict, str] | None:
    """The PPM tensors a checkpoint carries, named as ours (``bi_decoder.psp_modules.{i}.…``), and where
    they were found; None when it has none. Removes them from ``generator_state`` (they are not in the
    manifest). The release's own spelling ``psp_modules.list.{i}.0.`` is accepted too."""
    found: dict[str, object] = {}
    where = ""
    entry = checkpoint.get(RELEASE_PPM_ENTRY)
    if entry is not None:
        if not isinstance(entry, dict):
            raise CheckpointError(f"the checkpoint's '{RELEASE_PPM_ENTRY}' entry is not a dict of tensors")
        found = {k.removeprefix(GENERATOR_PREFIX): v for k, v in entry.items()}
        where = f"the checkpoint's top-level '{RELEASE_PPM_ENTRY}' entry"
    in_state = [k for k in generator_state if k.startswith(PPM_PREFIX)]
    if in_state:
        if found:
            raise CheckpointError(f"PPM tensors in both '{RELEASE_PPM_ENTRY}' and state_dict; keep one of them")
        found = {k: generator_state.pop(k) for k in in_state}
        where = "the checkpoint's state_dict (generator.bi_decoder.psp_modules.*)"
    if not found:
        return None
    named = {_RELEASE_PPM_NAME.sub(lambda m: f"{PPM_PREFIX}{m.group(1)}.", k): v for k, v in found.items()}
    not_tensors = [k for k, v in named.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise CheckpointError(f"PPM entries in {where} that are not tensors: {format_list(not_tensors)}")
    return named, where


def _check_ppm(model_state: dict[str, torch.Tensor], ppm: dict[str, torch.Tensor], where: str) -> None:
    expected = {k: v for k, v in model_state.items() if k.startswith(PPM_PREFIX)}
    missing = sorted(set(expected) - set(ppm))
    unexpected = sorted(set(ppm) - set(expected))
    misshaped = [
        f"{k}: {tuple(ppm[k].shape)} {ppm[k].dtype}, expected {tuple(v.shape)} {v.dtype}"
        for k, v in expected.items()
        if k in ppm and (ppm[k].shape != v.shape or ppm[k].dtype != v.dtype)
    ]
    problems = [
        f"{len(v)} {label}: {format_list(v)}"
        for label, v in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", misshaped))
        if v
    ]
    if problems:
        raise CheckpointError(f"the PPM tensors in {where} do not fit fishdreamer-s — " + "; ".join(problems))


@dataclass(frozen=True)
class OfficialImport:
    out_dir: Path
    ppm_note: str  # one line: where the PPM tensors came from


def import_official(ckpt_path: str | Path, out_dir: str | Path, ppm_seed: int = DEFAULT_PPM_SEED) -> OfficialImport:
    """Convert the authors' checkpoint into the project's weights format."""
    from model.registry import create_model

    ckpt_path = Path(ckpt_path)
    checkpoint = load_checkpoint_safely(ckpt_path)
    generator_state = extract_generator_state(checkpoint)
    carried = extract_release_ppm(checkpoint, generator_state)
    del checkpoint  # the generator tensors stay referenced; drop everything else before building the model
    verify_against_manifest(generator_state, read_manifest())
    imported = len(generator_state)
    config = get_config(RELEASE_VARIANT)
    model = create_model(config)
    if carried is None:
        ppm_names = seed_release_ppm(model, ppm_seed)
        ppm_provenance = {
            "source": "seeded",
            "tensors": len(ppm_names),
            "seed": ppm_seed,
            "init": "not in the checkpoint; Kaiming-normal fan-out convs, BatchNorm defaults",
        }
        note = f"PPM: not in the checkpoint; {len(ppm_names)} tensors seeded (--ppm-seed {ppm_seed})"
    else:
        ppm, where = carried
        _check_ppm(model.state_dict(), ppm, where)
        generator_state.update(ppm)
        ppm_names = sorted(ppm)
        ppm_provenance = {"source": "checkpoint", "tensors": len(ppm), "from": where}
        note = f"PPM: {len(ppm)} tensors taken from {where} (--ppm-seed not used)"
    result = model.load_state_dict(checkpoint_filter_fn(generator_state), strict=False)
    left_out = sorted(set(result.missing_keys) - set(ppm_names))
    if left_out or result.unexpected_keys:
        raise CheckpointError(f"model and manifest disagree: missing {left_out}, unexpected {result.unexpected_keys}")
    provenance = {
        "source": "authors' release (import-official)",
        "checkpoint": ckpt_path.name,
        "checkpoint_sha256": file_sha256(ckpt_path),
        "imported_tensors": imported,
        "ppm": ppm_provenance,
    }
    return OfficialImport(save_weights(model, config, out_dir, provenance), note)


def make_checkpoint_from_manifest(path: str | Path, seed: int = 0, extra_modules: bool = True) -> Path:
    """Write a Lightning-shaped checkpoint with random tensors of the manifest's shapes (for tests)."""
    generator = torch.Generator().manual_seed(seed)
    state: dict[str, torch.Tensor] = {}
    for entry in read_manifest():
        if entry.key.endswith("relative_position_index"):
            state[GENERATOR_PREFIX + entry.key] = relative_position_index(round(entry.shape[0] ** 0.5))
        elif entry.dtype.is_floating_point:
            state[GENERATOR_PREFIX + entry.key] = torch.randn(entry.shape, generator=generator) * 0.02
        else:
            state[GENERATOR_PREFIX + entry.key] = torch.zeros(entry.shape, dtype=entry.dtype)
    if extra_modules:
        state["discriminator.model0.0.weight"] = torch.randn(64, 3, 4, 4, generator=generator)
        state["loss_resnet_pl.impl.conv1.weight"] = torch.randn(8, 3, 3, 3, generator=generator)
    checkpoint = {"epoch": 1, "global_step": 10, "pytorch-lightning_version": "1.2.9", "state_dict": state}
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    Path(path).write_bytes(buffer.getvalue())
    return Path(path)
