"""The borrowed-GPU path (issue 21): scripts/gpu_session dry-run on the CPU, the photo pack, the delta, a bare CLI.

A device call runs one command on a machine whose image has PyTorch but not the project's serving stack,
no package registry, 64 MiB carried in and 16 MiB a file back. What can be checked here is checked here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
IMAGE_HEAD = ("bi_decoder.conv8_2.", "bi_decoder.atten2.", "bi_decoder.conv7.", "bi_decoder.conv3.",
              "bi_decoder.conv4.", "bi_decoder.conv5.")  # fmt: skip


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True)
    return path


def _photo_pack(root: Path, count: int = 2) -> Path:
    """A pack as scripts/gpu_pack writes it, of seeded synthetic photographs (CI has no Debian wallpapers)."""
    rng = np.random.default_rng(3)
    files = []
    for index in range(count):
        smooth = cv2.resize(rng.integers(0, 256, (12, 16, 3), dtype=np.uint8), (640, 480), cv2.INTER_CUBIC)
        name = f"test-photo{index}"
        cv2.imwrite(str(root / f"{name}.jpg"), smooth, [cv2.IMWRITE_JPEG_QUALITY, 95])
        files.append({"name": name, "file": f"{name}.jpg", "origin": f"/nowhere/{name}", "licence": "CC0 (test)"})
    index = {"format": "fishdreamer-photo-pack/1", "jpeg_quality": 95, "calib": False, "files": files}
    (root / "photos.json").write_text(json.dumps(index))
    return root


def test_a_photo_pack_derives_like_the_packages_do_and_keeps_the_licences(tmp_path: Path) -> None:
    from model.data import DatasetError
    from model.data.debian_photos import build_photo_set

    pack = _photo_pack(_mkdir(tmp_path / "pack"))
    manifest = build_photo_set(tmp_path / "set", variants=3, seed=5, size=128, progress=False, pack=pack)
    assert manifest["count"] == 6
    source = manifest["source"]
    assert source["photographs"].startswith("photo pack") and {f["licence"] for f in source["files"]} == {"CC0 (test)"}
    assert [f["origin"] for f in source["files"]] == ["/nowhere/test-photo0", "/nowhere/test-photo1"]
    # the source copies are the pack's pixels, so the frames are derived from exactly what travelled
    copied = cv2.imread(str(tmp_path / "set" / "source" / "images" / "test-photo0.png"))
    assert np.array_equal(copied, cv2.imread(str(pack / "test-photo0.jpg")))
    with pytest.raises(DatasetError, match="holds the training photographs, not the calibration ones"):
        build_photo_set(tmp_path / "calib", variants=1, size=64, progress=False, calib=True, pack=pack)
    (pack / "photos.json").unlink()
    with pytest.raises(DatasetError, match="photos.json"):
        build_photo_set(tmp_path / "again", variants=1, size=64, progress=False, pack=pack)


def test_the_cli_trains_and_derives_without_the_serving_stack() -> None:
    # the device image has torch but no uvicorn/pydantic/fastapi: the other command groups must still work
    code = (
        "import sys; sys.modules['uvicorn'] = None; sys.modules['pydantic'] = None\n"
        "from service.cli import build_parser, main\n"
        "commands = build_parser()._subparsers._group_actions[0].choices\n"
        "assert {'train', 'photo-set', 'synthstreet-bf', 'evaluate', 'serve'} <= set(commands), sorted(commands)\n"
        "sys.exit(main(['serve', '--port', '1']))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "`serve` needs the uvicorn package" in done.stderr and "Traceback" not in done.stderr
    # a package a required group needs is never hidden: the command fails loudly, as before
    code = "import sys; sys.modules['cityscapesscripts'] = None\nfrom service.cli import main\nmain(['train'])"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "ModuleNotFoundError" in done.stderr and "cityscapesscripts" in done.stderr


def _sky_pack(root: Path) -> Path:
    """A sky pack as scripts/gpu_pack writes it (``skybox-set --pack``), of one generated panorama."""
    from model.data.open3d_skies import PACK_FORMAT, PACK_INDEX

    rng = np.random.default_rng(4)
    sky = cv2.resize(rng.integers(0, 256, (8, 16, 3), dtype=np.uint8), (256, 128), cv2.INTER_CUBIC)
    cv2.imwrite(str(root / "street.jpg"), sky, [cv2.IMWRITE_JPEG_QUALITY, 95])
    (root / PACK_INDEX).write_text(json.dumps({"format": PACK_FORMAT, "skies": ["street"]}))
    return root


def test_the_gpu_session_dry_run_returns_a_delta_that_rebuilds_the_run(tmp_path: Path) -> None:
    from model.train.delta import DeltaError, apply_delta
    from model.weights import EMBEDDED_DEFAULT, load_state, state_sha256

    pack = _mkdir(tmp_path / "pack")
    _photo_pack(_mkdir(pack / "photos"))
    _sky_pack(_mkdir(pack / "skies"))
    out, work = tmp_path / "out", tmp_path / "work"
    env = {
        **os.environ, "OUT": str(out), "GPU_SESSION_WORK": str(work), "GPU_SESSION_PACK": str(pack),
        "GPU_SESSION_TRAIN_SECONDS": "4", "GPU_SESSION_TRAIN_SAMPLES": "4", "GPU_SESSION_VAL_SAMPLES": "2",
        "GPU_SESSION_WORKERS": "1", "GPU_SESSION_PROBE_STEPS": "1", "PYTHON": sys.executable,
        # the real config (init_from the embedded default, the image head trainable), at CPU sizes
        "GPU_SESSION_SET": 'optim.batch_size=2 data.unlabelled_batch_size=1 data.num_workers=0 run.device="cpu" '
        "run.threads=1 run.log_interval=1",
    }  # fmt: skip
    done = subprocess.run([str(REPO / "scripts" / "gpu_session")], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    record = json.loads((out / "trained.json").read_text())
    returned = sorted(p.name for p in out.iterdir())
    # a busy host can make the 4 s run stop at its time limit: then it also sends back what resumes it
    resumable = [] if record["finished"] else ["resume.pt"]
    assert returned == sorted(["metrics.jsonl", "session.log", "trained.json", "trained.safetensors", *resumable])
    assert all(p.stat().st_size < 16 << 20 for p in out.iterdir())  # what a device call can send back
    provenance = record["weights_config"]["provenance"]
    assert 1 <= record["steps"] <= record["planned_steps"] == provenance["train_config"]["run"]["steps"]
    if record["finished"]:  # the exported weights' provenance: the command, the data, the device
        assert f"run.steps={record['planned_steps']}" in provenance["command"] and "manifest_sha256" in str(provenance)
    log = (out / "session.log").read_text()
    assert "steady_wall_step_s" in log and "gpu_session: [" in log and log.rstrip().endswith("done")
    assert "skybox-set: 12 frames" in log  # the pack's one sky, 12 square views
    if record["finished"]:  # the label-free stream is the photographs and the skies' square frames, one after another
        roots = provenance["data"]["unlabelled"]["roots"]
        assert [Path(r["root"]).name for r in roots] == ["photo-bf", "sky-train"] and roots[1]["samples"] == 12

    from safetensors.torch import load_file

    changed = load_file(str(out / "trained.safetensors"))
    assert changed and all(name.startswith(IMAGE_HEAD) for name in changed)  # the frozen part never travels
    rebuilt = apply_delta(out, tmp_path / "rebuilt")
    if record["finished"]:  # a run stopped at its time limit exported no weights: its delta is its last checkpoint's
        assert state_sha256(load_state(rebuilt)) == state_sha256(load_state(work / "run" / "weights"))
    assert state_sha256(load_state(rebuilt)) != state_sha256(load_state(EMBEDDED_DEFAULT))
    with pytest.raises(DeltaError, match="not the base"):
        apply_delta(out, tmp_path / "wrong", base=work / "run" / "weights")


def test_a_run_longer_than_a_lease_comes_back_resumable_and_the_next_lease_finishes_it(tmp_path: Path) -> None:
    """GPU_SESSION_STEPS fixes the run's length; a lease that ends first also sends back resume.pt (a compact
    checkpoint under the 16 MiB a file), and the same command with it goes on from there to the end."""
    from model.weights import load_state, state_sha256

    pack = _mkdir(tmp_path / "pack")
    _photo_pack(_mkdir(pack / "photos"))
    base = {
        **os.environ, "GPU_SESSION_PACK": str(pack), "GPU_SESSION_STEPS": "4", "GPU_SESSION_TRAIN_SAMPLES": "4",
        "GPU_SESSION_VAL_SAMPLES": "2", "GPU_SESSION_WORKERS": "1", "PYTHON": sys.executable,
        "GPU_SESSION_SET": 'optim.batch_size=2 data.unlabelled_batch_size=1 data.num_workers=0 run.device="cpu" '
        "run.threads=1 run.log_interval=1",
    }  # fmt: skip

    def lease(name: str, seconds: str, **extra: str) -> Path:
        out = tmp_path / name
        env = {**base, "OUT": str(out), "GPU_SESSION_WORK": str(tmp_path / "work"),
               "GPU_SESSION_TRAIN_SECONDS": seconds, **extra}  # fmt: skip
        done = subprocess.run([str(REPO / "scripts" / "gpu_session")], cwd=REPO, env=env, capture_output=True,
                              text=True, timeout=600)  # fmt: skip
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        return out

    first = lease("first", "1")  # stopped by the time limit after its first step or so
    record = json.loads((first / "trained.json").read_text())
    assert not record["finished"] and 1 <= record["steps"] < record["planned_steps"] == 4
    assert (first / "resume.pt").stat().st_size < 16 << 20
    assert "steady_wall_step_s" not in (first / "session.log").read_text()  # no probe: the length was given
    second = lease("second", "600", GPU_SESSION_RESUME=str(first / "resume.pt"), GPU_SESSION_STEPS="8")
    assert not (second / "resume.pt").exists()
    assert "GPU_SESSION_STEPS=8 ignored" in (second / "session.log").read_text()  # the run keeps its schedule
    record_two = json.loads((second / "trained.json").read_text())
    assert record_two["finished"] and record_two["steps"] == 4
    steps = [json.loads(line)["step"] for line in (second / "metrics.jsonl").read_text().splitlines()]
    assert min(steps) == record["steps"] + 1 and max(steps) == 4  # it went on, it did not start again
    from model.train.delta import apply_delta

    rebuilt = apply_delta(second, tmp_path / "rebuilt")
    assert state_sha256(load_state(rebuilt)) == record_two["trained_state_sha256"]
