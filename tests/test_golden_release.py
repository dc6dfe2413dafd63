"""Golden test against the authors' own forward pass (shared/reference/golden, made with their code).

Deterministic weights for every release tensor (and the PPM the release never saves) come from the
fixture's ``release_weights.py``; they go through the real ``fishdreamer import-official`` CLI from a
Lightning-shaped ``.ckpt``; ``fishdreamer-s`` then runs on the fixture's two inputs and is compared with
the release's stored outputs and intermediates, in the order the network computes them, so a mismatch
names the first map that differs.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import pytest
import torch
from safetensors.torch import load_file

from model.weights import TENSORS_FILE, load_weights

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

# Where CI puts shared/: beside the clone. A worktree one level further down (wt/NAME) finds it too;
# FISHDREAMER_SHARED overrides both.
_SHARED_CANDIDATES = [Path(p) for p in [os.environ.get("FISHDREAMER_SHARED", "")] if p] + [
    REPO.parent / "shared",
    REPO.parent.parent / "shared",
]

# Max |ours - release| allowed per map. The fixture's README observed up to 3.0e-5 between 1 and 2 threads
# of the release itself (conv7; image 1.7e-5, seg 1.3e-5, backbone stages 0-2 exact) on maps of magnitude
# O(1-20); 1e-4 leaves room for a different thread count and op order, far below a real defect (>= 2.5).
TOLERANCE = 1e-4

# Compared in the order the network computes them: (fixture name, our hook key, stored as a ::4 slice).
COMPARED = [
    *[(f"backbone_stage{k}", f"backbone_stage{k}", False) for k in range(4)],
    ("bottleneck", "bottleneck", False),
    ("atten1_s4", "atten1", True),
    ("conv6_s4", "conv6", True),
    ("fpn_bottleneck_s4", "fpn_bottleneck", True),
    ("conv_seg", "conv_seg", False),
    ("atten2_s4", "atten2", True),
    ("conv7_s4", "conv7", True),
    ("image", "image", False),
    ("seg", "seg", False),
]
_HOOKED = ("bottleneck", "atten1", "conv6", "fpn_bottleneck", "conv_seg", "atten2", "conv7")


def _golden_dir() -> Path:
    for shared in _SHARED_CANDIDATES:
        golden = shared / "reference" / "golden"
        if (golden / "golden.json").is_file():
            return golden
    pytest.skip(
        "the golden fixture is absent: expected shared/reference/golden beside the repository "
        f"(looked in {', '.join(str(p) for p in _SHARED_CANDIDATES)}; set FISHDREAMER_SHARED to its shared/)"
    )


def _release_weights(golden: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location("golden_release_weights", golden / "release_weights.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@dataclass
class GoldenImport:
    golden: Path
    release_weights: ModuleType
    weights_dir: Path
    generated_sha256: dict[str, str]  # fixture name -> sha256 of the generated tensor
    cli_output: str


@pytest.fixture(scope="module")
def golden_import(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GoldenImport]:
    golden = _golden_dir()
    rw = _release_weights(golden)
    seed = json.loads((golden / "golden.json").read_text())["weights"]["seed"]
    work = tmp_path_factory.mktemp("golden")
    try:
        tensors = rw.generate(rw.read_manifest(golden.parent / "official_generator_state.tsv"), seed)
        problems = rw.verify(tensors, golden / "golden.json")
        assert not problems, "generated weights differ from golden.json: " + "; ".join(problems[:5])
        generated_sha256 = dict(rw.digests(tensors))
        checkpoint = work / "fishdreamer_small.ckpt"
        rw.save(tensors, checkpoint, "ckpt")
        del tensors
        result = subprocess.run(
            [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())",
             "import-official", str(checkpoint), str(work / "fishdreamer-s")],
            cwd=REPO, capture_output=True, text=True, timeout=900,
        )  # fmt: skip
        checkpoint.unlink()
        assert result.returncode == 0, result.stderr[-3000:]
        yield GoldenImport(golden, rw, work / "fishdreamer-s", generated_sha256, result.stdout)
    finally:
        shutil.rmtree(work, ignore_errors=True)  # ~1.1 GB of .ckpt / safetensors


def _fixture_name(ours: str) -> str:
    if ours.startswith("bi_decoder.psp_modules."):
        return "release_ppm." + ours
    return "generator." + ours


def test_import_official_keeps_every_golden_weight_exactly(golden_import: GoldenImport) -> None:
    assert "PPM: 24 tensors taken from the checkpoint's top-level 'release_ppm' entry" in golden_import.cli_output
    state = load_file(str(golden_import.weights_dir / TENSORS_FILE))
    renamed = {_fixture_name(k): v for k, v in state.items()}
    del state
    assert sorted(renamed) == sorted(golden_import.generated_sha256)  # 472 release + 24 PPM, nothing else
    ours = golden_import.release_weights.digests(renamed)
    changed = [k for k, d in ours.items() if d != golden_import.generated_sha256[k]]
    assert not changed, f"import-official changed {len(changed)} tensors: {changed[:5]}"
    ordered = {k: renamed[k] for k in golden_import.generated_sha256}  # golden.json's order
    problems = golden_import.release_weights.verify(ordered, golden_import.golden / "golden.json")
    assert not problems, "; ".join(problems[:5])


def _run_with_hooks(model: torch.nn.Module, image: torch.Tensor) -> dict[str, torch.Tensor]:
    maps: dict[str, torch.Tensor] = {}
    handles = [
        model.backbone.register_forward_hook(
            lambda _m, _i, out: maps.update({f"backbone_stage{k}": f for k, f in enumerate(out)})
        )
    ]
    for name in _HOOKED:
        handles.append(getattr(model.bi_decoder, name).register_forward_hook(
            lambda _m, _i, out, name=name: maps.__setitem__(name, out.clone())  # ReLU after some is in place
        ))  # fmt: skip
    try:
        with torch.inference_mode():
            maps["image"], maps["seg"] = model(image)
    finally:
        for handle in handles:
            handle.remove()
    return maps


def test_fishdreamer_s_reproduces_the_releases_forward_pass(golden_import: GoldenImport) -> None:
    model, info = load_weights(golden_import.weights_dir)
    assert info.provenance["ppm"]["source"] == "checkpoint"
    stored = load_file(str(golden_import.golden / "golden_release_outputs.safetensors"))
    inputs, mask = golden_import.release_weights.make_inputs(json.loads(
        (golden_import.golden / "golden.json").read_text())["inputs"]["seed"])  # fmt: skip
    assert torch.equal(mask, stored["mask"])
    report = []
    for i, frame in enumerate(inputs):
        assert torch.equal(frame, stored[f"input_{i}"]), "make_inputs no longer reproduces the stored input"
        maps = _run_with_hooks(model, frame)
        first = None
        rows = []
        for fixture, ours, strided in COMPARED:
            mine = maps[ours][:, :, ::4, ::4] if strided else maps[ours]
            theirs = stored[f"{fixture}_{i}"]
            assert mine.shape == theirs.shape, f"{fixture}_{i}: ours {tuple(mine.shape)}, release {tuple(theirs.shape)}"
            diff = (mine - theirs).abs().max().item()
            rows.append(f"{fixture}: {diff:.3g}")
            if diff > TOLERANCE and first is None:
                first = f"{fixture} (max |Δ| {diff:.3g} > {TOLERANCE:g})"
        report.append(f"input {i}: " + ", ".join(rows))
        assert first is None, f"input {i}: first map that differs from the release: {first}\n" + "\n".join(report)
        for logits in ("conv_seg", "seg"):
            # Argmax must agree everywhere except where the release itself has a tie within the tolerance.
            top2 = stored[f"{logits}_{i}"].topk(2, dim=1).values
            margin = top2[:, 0] - top2[:, 1]
            differ = maps[logits].argmax(1) != stored[f"{logits}_{i}"].argmax(1)
            tie_margin = margin[differ].max().item() if differ.any() else 0.0
            report.append(f"  {logits} argmax differs at {int(differ.sum())} of {differ.numel()} pixels"
                          f" (release top-2 margin there <= {tie_margin:.3g})")  # fmt: skip
            assert tie_margin <= 2 * TOLERANCE, f"input {i}: {logits} argmax differs beyond a tie\n" + "\n".join(report)
    print("\n".join(report))
