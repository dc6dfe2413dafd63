"""A run's change against the weights it started from: what travels back from a borrowed GPU.

A device call returns files of at most 16 MiB; the compact generator's full tensors are 19.8 MB. A run that
trains part of the model (``model.trainable``) changes fewer tensors, so ``write_delta`` keeps exactly the
tensors whose values differ from the run's ``init_from`` weights (compared, not guessed from names: BatchNorm
statistics count) with the base's tensor sha256, and ``apply_delta`` rebuilds the full weights from that base.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from model.errors import FishDreamerError
from model.weights import CONFIG_FILE, load_state, read_weights_info, save_weights, state_sha256

DELTA_TENSORS = "trained.safetensors"
DELTA_RECORD = "trained.json"
DELTA_FORMAT = "fishdreamer-delta/1"


class DeltaError(FishDreamerError, ValueError):
    """A delta that does not fit the base weights it is applied to."""


def write_delta(source: str | Path, out_dir: str | Path, base: str | Path | None = None) -> Path:
    """Write the tensors of ``source`` that differ from ``base`` (default: the run's ``init_from``) as
    ``out_dir/trained.safetensors``, with the weights' provenance in ``trained.json``.

    ``source``: the weights a finished run exported (their provenance names the command, the data and the
    device) or, for a run stopped early, a training checkpoint (exported here, with a thinner provenance)."""
    from model.train.trainer import export_checkpoint

    out = Path(out_dir)
    source = Path(source)
    with tempfile.TemporaryDirectory() as scratch:
        exported = source if source.is_dir() else export_checkpoint(source, Path(scratch) / "weights")
        meta = json.loads((exported / CONFIG_FILE).read_text())
        trained = load_state(exported)
    base = base or meta["provenance"]["train_config"]["model"]["init_from"]
    if not base:
        raise DeltaError("the run started from no weights (model.init_from is empty): a delta needs a base")
    base = Path(base)
    base_state = load_state(read_weights_info(base).path)
    if set(base_state) != set(trained):
        raise DeltaError(f"the run's tensors are not those of {base}: a delta needs the same architecture")
    changed = {k: v.contiguous() for k, v in trained.items() if not torch.equal(v, base_state[k])}
    steps, planned = int(meta["provenance"]["steps"]), int(meta["provenance"]["train_config"]["run"]["steps"])
    out.mkdir(parents=True, exist_ok=True)
    save_file(changed, str(out / DELTA_TENSORS), metadata={"format": DELTA_FORMAT})
    record = {
        "format": DELTA_FORMAT, "base": str(base), "base_state_sha256": state_sha256(base_state),
        "trained_state_sha256": state_sha256(trained), "tensors": len(changed), "of": len(trained),
        "parameters": sum(v.numel() for v in changed.values()), "steps": steps, "planned_steps": planned,
        "finished": steps >= planned, "weights_config": meta,
    }  # fmt: skip
    (out / DELTA_RECORD).write_text(json.dumps(record, indent=1) + "\n")
    return out


def apply_delta(delta_dir: str | Path, out_dir: str | Path, base: str | Path | None = None) -> Path:
    """Full weights in ``out_dir``: ``base`` (default: the one the delta names) with the delta's tensors."""
    from model.config import FishDreamerConfig
    from model.registry import create_model

    delta_dir = Path(delta_dir)
    record = json.loads((delta_dir / DELTA_RECORD).read_text())
    if record.get("format") != DELTA_FORMAT:
        raise DeltaError(f"{delta_dir / DELTA_RECORD} is not a {DELTA_FORMAT} record")
    base_info = read_weights_info(base or record["base"])
    state = load_state(base_info.path)
    if state_sha256(state) != record["base_state_sha256"]:
        raise DeltaError(f"{base_info.path} is not the base this delta was trained from (its tensors differ)")
    changed = load_file(str(delta_dir / DELTA_TENSORS))
    if not set(changed) <= set(state):
        raise DeltaError(f"the delta holds tensors the base has not: {sorted(set(changed) - set(state))[:4]}")
    state.update(changed)
    if state_sha256(state) != record["trained_state_sha256"]:
        raise DeltaError("base + delta does not reproduce the trained tensors (trained_state_sha256)")
    meta = record["weights_config"]
    model = create_model(FishDreamerConfig.from_dict(meta["model"]))
    model.load_state_dict(state, strict=True)
    provenance = {**meta["provenance"], "rebuilt_from_delta": {"delta": str(delta_dir), "base": str(base_info.path)}}
    return save_weights(model, model.config, out_dir, provenance)
