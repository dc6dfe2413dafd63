"""``fishdreamer batch --engine ray`` on a local Ray: same outputs as the gRPC engine, resumable, bad frames listed.

One Ray session for the module (Ray takes seconds to start on two shared cores), bound to loopback;
tiny frames, few of them. The CLI runs in-process so it joins that session.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from service.batch.ray_batch import RAY_MISSING
from service.cli import main
from tests.service_support import REPO, decode_png, fisheye_png, free_port, start_server

ray = pytest.importorskip("ray", reason="Ray Data is an optional extra: pip install 'ray[data]'")

FRAMES = 4  # plus one broken file


@pytest.fixture(scope="module")
def local_ray():
    from service.batch.ray_batch import LOOPBACK_ONLY

    os.environ.update(LOOPBACK_ONLY)  # only effective before Ray's first import; nothing imports it earlier
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    for index in range(FRAMES):
        (folder / f"f{index}.png").write_bytes(fisheye_png((64, 48), seed=60 + index))
    (folder / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    return folder


def ray_batch(frames, out, weights, *extra: str) -> int:
    return main(
        [
            "batch",
            str(frames),
            "--engine",
            "ray",
            "--out",
            str(out),
            "--weights",
            str(weights),
            "--device",
            "cpu",
            "--torch-threads",
            "1",
            *extra,
        ]
    )


def rows(out) -> dict[str, dict]:
    with (out / "metrics.csv").open(newline="") as handle:
        return {row["frame"]: row for row in csv.DictReader(handle)}


def shape(value):
    """A JSON value's structure (keys and types), not its numbers."""
    if isinstance(value, dict):
        return {k: shape(v) for k, v in value.items()}
    return type(value).__name__


def test_ray_writes_what_the_grpc_engine_writes(tmp_path, local_ray, frames, compact_weights, capsys):
    server = start_server(compact_weights, max_batch_size=1, max_batch_delay_ms=0)
    try:
        grpc_exit = main(
            ["batch", str(frames), "--grpc", server.grpc_address, "--out", str(tmp_path / "grpc"), "--include-source"]
        )
    finally:
        assert server.terminate() == 0, server.log()
    ray_exit = ray_batch(frames, tmp_path / "ray", compact_weights, "--batch-size", "1", "--include-source")
    printed = capsys.readouterr().out
    assert grpc_exit == ray_exit == 1  # the broken frame
    assert f"{FRAMES}/{FRAMES + 1} frames completed" in printed and "failed broken.png: INVALID_ARGUMENT" in printed
    by_grpc, by_ray = tmp_path / "grpc", tmp_path / "ray"
    assert sorted(p.name for p in by_ray.iterdir()) == sorted(p.name for p in by_grpc.iterdir())
    grpc_rows, ray_rows = rows(by_grpc), rows(by_ray)
    assert list(ray_rows) == list(grpc_rows) and len(ray_rows) == FRAMES + 1
    assert ray_rows["broken.png"]["status"] == "failed"
    assert ray_rows["broken.png"]["error"] == grpc_rows["broken.png"]["error"]  # same error text, both engines
    for index in range(FRAMES):
        stem = f"f{index}"
        assert ray_rows[f"{stem}.png"]["status"] == "ok" and ray_rows[f"{stem}.png"]["batch_size"] == "1"
        for suffix in ("_completed.png", "_label.png", "_label_color.png", "_source.png"):
            np.testing.assert_array_equal(
                decode_png((by_ray / f"{stem}{suffix}").read_bytes()),
                decode_png((by_grpc / f"{stem}{suffix}").read_bytes()),
                err_msg=stem,
            )
        ray_json = json.loads((by_ray / f"{stem}_metrics.json").read_text())
        grpc_json = json.loads((by_grpc / f"{stem}_metrics.json").read_text())
        assert shape(ray_json) == shape(grpc_json)
        assert (ray_json["width"], ray_json["height"], ray_json["fov_circle"]) == (
            grpc_json["width"],
            grpc_json["height"],
            grpc_json["fov_circle"],
        )
        assert ray_json["metrics"]["class_fractions"] == grpc_json["metrics"]["class_fractions"]


def test_ray_batches_frames_and_resumes_where_it_stopped(tmp_path, local_ray, frames, compact_weights, capsys):
    out = tmp_path / "out"
    assert ray_batch(frames, out, compact_weights, "--batch-size", "2") == 1
    first = rows(out)
    assert max(int(first[f"f{i}.png"]["batch_size"]) for i in range(FRAMES)) == 2
    done_at = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name.startswith("f")}

    (out / "f2_metrics.json").unlink()  # as if the job died while writing f2
    capsys.readouterr()
    assert ray_batch(frames, out, compact_weights, "--batch-size", "2") == 1  # broken.png is retried, fails again
    printed = capsys.readouterr().out
    assert f"{FRAMES}/{FRAMES + 1} frames completed ({FRAMES - 1} done in an earlier run)" in printed
    again = rows(out)
    assert again["f0.png"] == first["f0.png"]  # an earlier frame keeps its row
    assert again["f2.png"]["status"] == "ok" and (out / "f2_metrics.json").is_file()
    for name, mtime in done_at.items():
        if not name.startswith("f2_"):
            assert (out / name).stat().st_mtime_ns == mtime, f"{name} was rewritten"


@pytest.fixture
def good(tmp_path, frames) -> Path:
    """A folder of the two frames that complete (no broken one)."""
    folder = tmp_path / "good"
    folder.mkdir()
    for index in range(2):
        (folder / f"f{index}.png").write_bytes((frames / f"f{index}.png").read_bytes())
    return folder


def test_the_grpc_engine_resumes_from_the_same_outputs(tmp_path, local_ray, good, compact_weights, capsys):
    out = tmp_path / "out"
    assert ray_batch(good, out, compact_weights) == 0
    capsys.readouterr()
    nobody = f"127.0.0.1:{free_port()}"  # nothing listens: only a frame still to do would need it
    assert main(["batch", str(good), "--grpc", nobody, "--out", str(out)]) == 0
    assert "2/2 frames completed (2 done in an earlier run)" in capsys.readouterr().out
    assert main(["batch", str(good), "--grpc", nobody, "--out", str(out), "--overwrite", "--retries", "0"]) == 2
    assert f"cannot reach a gRPC server at {nobody} within" in capsys.readouterr().err  # bounded, not retried


def test_a_resumed_batch_redoes_frames_that_lack_an_output_this_run_asks_for(
    tmp_path, local_ray, good, compact_weights, capsys
):
    out = tmp_path / "out"
    assert ray_batch(good, out, compact_weights) == 0
    assert not list(out.glob("*_source.png"))
    capsys.readouterr()
    assert ray_batch(good, out, compact_weights, "--include-source") == 0
    assert "2/2 frames completed; outputs" in capsys.readouterr().out  # none counted as done earlier
    assert sorted(p.name for p in out.glob("*_source.png")) == ["f0_source.png", "f1_source.png"]
    assert ray_batch(good, out, compact_weights, "--include-source") == 0  # now they are done, maps and all
    assert "2/2 frames completed (2 done in an earlier run)" in capsys.readouterr().out


def test_a_listing_of_paths_and_uris(tmp_path, local_ray, frames, compact_weights):
    listing = tmp_path / "frames.txt"
    listing.write_text(f"# two frames\n{frames / 'f0.png'}\n\nfile://{frames / 'f1.png'}\n")
    out = tmp_path / "out"
    assert ray_batch(listing, out, compact_weights) == 0
    assert {name: row["status"] for name, row in rows(out).items()} == {"f0.png": "ok", "f1.png": "ok"}
    assert main(["batch", str(listing), "--grpc", "127.0.0.1:1"]) == 2  # a URI needs the ray engine, a list --out


def cli(*args: str, prelude: str = "") -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_") or k == "FISHDREAMER_CACHE"}
    code = f"import sys; {prelude}from service.cli import main; sys.exit(main())"
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )


def test_no_ray_installed_is_a_one_line_error(frames, tmp_path):
    result = cli("batch", str(frames), "--engine", "ray", "--out", str(tmp_path), prelude="sys.modules['ray'] = None; ")
    assert result.returncode == 2
    assert result.stderr.strip() == f"fishdreamer batch: error: {RAY_MISSING}"
    assert "pip install 'fishdreamer-serving[ray]'" in RAY_MISSING


@pytest.mark.parametrize(
    "address, message",
    [
        ("127.0.0.1:{port}", "cannot reach the Ray cluster at 127.0.0.1:{port}: Connection refused"),
        ("nonsense", "--ray-address 'nonsense' is not HOST:PORT"),
    ],
)
def test_an_unreachable_ray_address_is_a_one_line_error(frames, tmp_path, address, message):
    port = free_port()
    result = cli(
        "batch", str(frames), "--engine", "ray", "--ray-address", address.format(port=port), "--out", str(tmp_path)
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith("fishdreamer batch: error: " + message.format(port=port)), result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["--engine", "grpc"], "--engine grpc needs --grpc ADDR"),
        (["--engine", "ray", "--grpc", "127.0.0.1:1"], "--grpc is for --engine grpc"),
        (["--engine", "ray", "--replicas", "0"], "--replicas must be at least 1"),
    ],
)
def test_engine_flags_that_do_not_fit_are_one_line_errors(frames, tmp_path, args, message, capsys):
    assert main(["batch", str(frames), "--out", str(tmp_path / "out"), *args]) == 2
    assert message in capsys.readouterr().err


def test_linked_missing_and_unreadable_frames_are_named_as_listed(tmp_path, local_ray, frames, compact_weights, capsys):
    # frames are named by the path listed, as the gRPC engine names them: a link's outputs are the link's, and a
    # frame that cannot be read fails alone instead of ending the job
    folder = tmp_path / "linked"
    folder.mkdir()
    (folder / "a.png").write_bytes((frames / "f0.png").read_bytes())
    (folder / "b.png").symlink_to("a.png")
    (folder / "c.png").symlink_to(frames / "f1.png")
    (folder / "dangling.png").symlink_to(tmp_path / "gone.png")
    listing = tmp_path / "frames.txt"
    names = ["a.png", "b.png", "c.png", "dangling.png"]
    missing = [tmp_path / "missing.png", f"file://{tmp_path / 'missing-uri.png'}"]
    listing.write_text("\n".join([*(str(folder / name) for name in names), *map(str, missing)]) + "\n")
    out = tmp_path / "out"
    assert ray_batch(listing, out, compact_weights) == 1
    printed = capsys.readouterr().out
    assert "3/6 frames completed" in printed, printed
    by_frame = rows(out)
    assert list(by_frame) == [*names, "missing.png", "missing-uri.png"]
    assert [by_frame[name]["status"] for name in ("a.png", "b.png", "c.png")] == ["ok"] * 3
    assert sorted(p.name for p in out.glob("*_metrics.json")) == ["a_metrics.json", "b_metrics.json", "c_metrics.json"]
    assert by_frame["dangling.png"]["error"].endswith(
        "is a dangling symbolic link (to " + str(tmp_path / "gone.png") + ")"
    )
    assert "No such file or directory" in by_frame["missing.png"]["error"]
    assert by_frame["missing-uri.png"]["error"] == f"cannot read the frame: Ray Data found no file at {missing[1]}"
    for name in ("dangling.png", "missing.png", "missing-uri.png"):
        assert by_frame[name]["status"] == "failed" and f"failed {name}: cannot read the frame" in printed
