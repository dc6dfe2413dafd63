"""``fishdreamer complete`` (in-process, --url, --grpc), ``fishdreamer batch`` and the serve flags."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.core.settings import ServiceSettings, flag_name
from tests.service_support import REPO, decode_png, fisheye_png, start_server, wait_until


def fishdreamer(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_") or k == "FISHDREAMER_CACHE"}
    base["FISHDREAMER_TORCH_THREADS"] = "1"
    return subprocess.run(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())", *args],
        cwd=REPO,
        env={**base, **(env or {})},
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def server(compact_weights):
    # A queue of one frame: streamed frames meet a full queue while other callers hold the slot, and are retried.
    process = start_server(compact_weights, max_batch_size=1, max_batch_delay_ms=0, max_queue=1)
    yield process
    assert process.terminate() == 0, process.log()


def check_outputs(folder, stem: str, size: tuple[int, int]) -> dict:
    width, height = size
    assert decode_png((folder / f"{stem}_completed.png").read_bytes()).shape == (height, width, 3)
    assert decode_png((folder / f"{stem}_label.png").read_bytes()).shape == (height, width)
    assert decode_png((folder / f"{stem}_label_color.png").read_bytes()).shape == (height, width, 3)
    summary = json.loads((folder / f"{stem}_metrics.json").read_text())
    assert (summary["width"], summary["height"]) == size
    return summary


def test_complete_in_process_writes_outputs_beside_the_image(tmp_path, compact_weights):
    image = tmp_path / "street.png"
    image.write_bytes(fisheye_png((80, 64), seed=21))
    result = fishdreamer(
        "complete", str(image), "--weights", str(compact_weights), "--device", "cpu", "--include-confidence",
        "--include-source",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = check_outputs(tmp_path, "street", (80, 64))
    assert summary["metrics"]["batch_size"] == 1 and summary["metrics"]["runtime"] in (
        "torch",
        "onnxruntime",
        "openvino",
    )
    assert decode_png((tmp_path / "street_confidence.png").read_bytes()).shape == (64, 80)
    sources = decode_png((tmp_path / "street_source.png").read_bytes())
    for value, name in enumerate(("observed", "model", "fill")):  # the map and the metrics say the same
        assert summary["metrics"]["source_fractions"][name] == pytest.approx((sources == value).mean(), abs=1e-9)


@pytest.mark.parametrize("transport", ["--url", "--grpc"])
def test_complete_through_a_server(tmp_path, server, transport):
    image = tmp_path / "frame.png"
    image.write_bytes(fisheye_png((72, 64), seed=22))
    address = server.url if transport == "--url" else server.grpc_address
    result = fishdreamer("complete", str(image), transport, address, "--cx", "36", "--cy", "32", "--r", "30")
    assert result.returncode == 0, result.stderr
    summary = check_outputs(tmp_path, "frame", (72, 64))
    assert summary["fov_circle"] == {"cx": 36.0, "cy": 32.0, "r": 30.0}


def test_complete_reports_a_server_error_in_one_line(tmp_path, server):
    image = tmp_path / "bad.png"
    image.write_bytes(b"not an image")
    result = fishdreamer("complete", str(image), "--url", server.url)
    assert result.returncode == 2
    assert "invalid_image" in result.stderr and "Traceback" not in result.stderr


def test_batch_streams_a_folder_retrying_a_full_queue(tmp_path, compact_weights):
    frames = tmp_path / "frames"
    frames.mkdir()
    for index in range(6):
        (frames / f"f{index}.png").write_bytes(fisheye_png((64, 64), seed=30 + index))
    (frames / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    out = tmp_path / "out"
    # A queue of one and a first batch that hangs 10 s: while an HTTP frame holds the queue's one place, the
    # stream's first frames meet a full queue and are retried until the model is free again.
    server = start_server(
        compact_weights, max_batch_size=1, max_batch_delay_ms=0, max_queue=1, fault_injection="hang@1:10"
    )

    def post() -> None:
        image = fisheye_png((64, 64), seed=29)
        httpx.post(server.url + "/complete", content=image, headers={"content-type": "image/png"}, timeout=60)

    caller = threading.Thread(target=post)
    try:
        caller.start()
        wait_until(lambda: "injected fault: batch 1 hangs" in server.log())
        result = fishdreamer(
            "batch",
            str(frames),
            "--grpc",
            server.grpc_address,
            "--out",
            str(out),
            "--max-in-flight",
            "6",
            "--backoff",
            "0.05",
            "--retries",
            "40",
        )
    finally:
        caller.join()
        assert server.terminate() == 0, server.log()
    assert result.returncode == 1, result.stderr  # one frame cannot be completed
    assert "6/7 frames completed" in result.stdout
    rows = {row["frame"]: row for row in csv.DictReader((out / "metrics.csv").open())}
    assert set(rows) == {f"f{i}.png" for i in range(6)} | {"broken.png"}
    assert rows["broken.png"]["status"] == "failed" and "INVALID_ARGUMENT" in rows["broken.png"]["error"]
    completed = []
    for index in range(6):
        row = rows[f"f{index}.png"]
        assert row["status"] == "ok" and row["batch_size"] == "1"
        check_outputs(out, f"f{index}", (64, 64))
        completed.append(decode_png((out / f"f{index}_completed.png").read_bytes()))
    assert max(int(row["attempts"]) for row in rows.values()) > 1, "a queue of one should have refused some frames"
    assert len({c.tobytes() for c in completed}) == 6
    assert not np.array_equal(completed[0], completed[1])


def test_every_setting_is_a_serve_flag():
    help_text = fishdreamer("serve", "--help").stdout
    for name in ServiceSettings.model_fields:
        assert flag_name(name) in help_text, name
        assert f"FISHDREAMER_{name.upper()}" in help_text


def test_flags_override_the_environment_and_bad_values_are_one_line_errors():
    from service.cli import build_parser
    from service.core.settings import settings_from_args

    args = build_parser().parse_args(["serve", "--max-batch-size", "3", "--log-format", "json"])
    env = {"FISHDREAMER_MAX_BATCH_SIZE": "7", "FISHDREAMER_MAX_QUEUE": "9"}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        settings = settings_from_args(args)
    finally:
        for key, value in old.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    assert (settings.max_batch_size, settings.max_queue, settings.log_format) == (3, 9, "json")
    result = fishdreamer("serve", "--max-batch-size", "-1")
    assert result.returncode == 2 and "max_batch_size" in result.stderr and "Traceback" not in result.stderr
    taken = fishdreamer("serve", "--weights", "/nonexistent/weights")
    assert taken.returncode == 2 and "/nonexistent/weights" in taken.stderr


def test_batch_size_auto_follows_the_device_and_an_explicit_size_wins(monkeypatch):
    from service.core.settings import ServiceSettings

    monkeypatch.delenv("FISHDREAMER_MAX_BATCH_SIZE", raising=False)

    auto = ServiceSettings()
    assert auto.max_batch_size == 0
    assert (auto.batch_size_for("cpu"), auto.batch_size_for("cuda"), auto.batch_size_for("cuda:1")) == (2, 8, 8)
    assert ServiceSettings(max_batch_size=5).batch_size_for("cuda") == 5


def test_json_log_lines_carry_the_extra_fields():
    import logging

    from service.core.logging import JsonFormatter

    record = logging.makeLogRecord(
        {
            "name": "service.http.app",
            "levelname": "INFO",
            "msg": "POST %s %d",
            "args": ("/complete", 200),
            "status": 200,
            "route": "/complete",
        }
    )
    line = json.loads(JsonFormatter().format(record))
    assert line["message"] == "POST /complete 200" and line["level"] == "info"
    assert line["status"] == 200 and line["route"] == "/complete" and line["ts"].endswith("Z")


def _plain_photo_png() -> bytes:
    import io

    from PIL import Image

    pixels = np.random.default_rng(31).integers(40, 220, (64, 80, 3), dtype=np.uint8)  # bright to the edges
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def test_complete_says_when_no_fisheye_border_was_found_and_can_refuse(tmp_path, compact_weights):
    photo = tmp_path / "photo.png"
    photo.write_bytes(_plain_photo_png())
    weights = ("--weights", str(compact_weights), "--device", "cpu")
    served = fishdreamer("complete", str(photo), *weights)
    assert served.returncode == 0, served.stderr
    assert "FoV circle fallback" in served.stdout and "no fisheye border was found" in served.stdout
    refused = fishdreamer("complete", str(photo), *weights, "--require-fov", "--out-dir", str(tmp_path / "no"))
    assert refused.returncode == 2
    assert "no fisheye border was found" in refused.stderr and "require_fov" in refused.stderr
    assert not (tmp_path / "no").exists()


def test_batch_writes_fov_source_and_names_the_fallback_frames(tmp_path, server):
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "fisheye.png").write_bytes(fisheye_png((64, 64), seed=32))
    (frames / "photo.png").write_bytes(_plain_photo_png())
    out = tmp_path / "out"
    result = fishdreamer("batch", str(frames), "--grpc", server.grpc_address, "--out", str(out), "--include-source")
    assert result.returncode == 0, result.stderr
    rows = {row["frame"]: row for row in csv.DictReader((out / "metrics.csv").open())}
    for name, row in rows.items():  # what was observed, painted by the model, filled: per frame, and per pixel
        sources = decode_png((out / f"{Path(name).stem}_source.png").read_bytes())
        for value, part in enumerate(("observed", "model", "fill")):
            assert float(row[f"{part}_fraction"]) == pytest.approx((sources == value).mean(), abs=1e-6), (name, part)
    assert {name: row["fov_source"] for name, row in rows.items()} == {
        "fisheye.png": "detected",
        "photo.png": "fallback",
    }
    assert "1 frame(s) had no fisheye border" in result.stdout and "photo.png" in result.stdout
    refused = fishdreamer(
        "batch", str(frames), "--grpc", server.grpc_address, "--out", str(tmp_path / "strict"), "--require-fov"
    )
    assert refused.returncode == 1
    strict = {row["frame"]: row for row in csv.DictReader((tmp_path / "strict" / "metrics.csv").open())}
    assert strict["photo.png"]["status"] == "failed" and "fov_not_found" in strict["photo.png"]["error"]
    assert strict["fisheye.png"]["status"] == "ok"


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "say where to complete the frames: --grpc HOST:PORT"),
        (["--url", "http://127.0.0.1:8000"], "give the server's --grpc HOST:PORT, not --url"),
    ],
)
def test_batch_asks_for_an_engine_instead_of_starting_ray(tmp_path, args, message):
    (tmp_path / "f.png").write_bytes(fisheye_png((64, 64), seed=33))
    result = fishdreamer("batch", str(tmp_path), *args)
    assert result.returncode == 2
    assert message in result.stderr, result.stderr
    assert "Ray" not in result.stdout and not (tmp_path / "completed").exists()


def test_batch_against_a_dead_grpc_port_gives_up_within_the_connect_timeout(tmp_path):
    import socket
    import time

    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        dead = f"127.0.0.1:{probe.getsockname()[1]}"
    (tmp_path / "f.png").write_bytes(fisheye_png((64, 64), seed=34))
    started = time.monotonic()
    result = fishdreamer("batch", str(tmp_path), "--grpc", dead, "--connect-timeout", "2")
    elapsed = time.monotonic() - started
    assert result.returncode == 2
    assert f"cannot reach a gRPC server at {dead} within 2 s" in result.stderr, result.stderr
    assert elapsed < 15, f"took {elapsed:.1f} s"


def test_calibrate_blend_defaults_to_the_embedded_default_s_fill_recipe():
    # a bare `fishdreamer calibrate-blend SETS` refits the served table, not a different fill
    from model.blend import load_policy
    from model.weights import EMBEDDED_DEFAULT
    from service.cli import build_parser

    served = load_policy(EMBEDDED_DEFAULT)
    args = build_parser().parse_args(["calibrate-blend", "data/photo-calib:calib"])
    assert args.fill_blur_rim == served.fill_blur_rim
    assert args.fill_long_side == [served.fill_long_side]


def test_batch_refuses_frames_whose_outputs_would_clash_or_be_listed_as_frames(tmp_path):
    # outputs are named by the stem: a.png and a.jpg would both write a_completed.png (one result lost)
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a.png").write_bytes(fisheye_png((64, 64), seed=35))
    (frames / "a.jpg").write_bytes(fisheye_png((64, 64), seed=36))
    result = fishdreamer("batch", str(frames), "--grpc", "127.0.0.1:1", "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert f"{frames / 'a.jpg'} and {frames / 'a.png'} would both write a_* outputs" in result.stderr
    assert not (tmp_path / "out").exists()
    # --out the folder of the frames: a rerun would complete the outputs as frames (a_label_color_label_color.png)
    (frames / "a.jpg").unlink()
    (tmp_path / "link").symlink_to(frames)
    for out in (frames, tmp_path / "link"):
        result = fishdreamer("batch", str(frames), "--grpc", "127.0.0.1:1", "--out", str(out))
        assert result.returncode == 2, result.stderr
        assert f"--out {out} is the folder of the frames" in result.stderr, result.stderr
    assert sorted(p.name for p in frames.iterdir()) == ["a.png"]


@pytest.mark.parametrize("command", ["complete", "batch"])
def test_an_output_folder_that_cannot_be_written_is_a_one_line_error(tmp_path, command):
    image = tmp_path / "frames" / "f.png"
    image.parent.mkdir()
    image.write_bytes(fisheye_png((64, 64), seed=37))
    flag, source = ("--out-dir", str(image)) if command == "complete" else ("--out", str(image.parent))
    bad = {image: "a file of that name is in the way", image / "x": "part of that path is a file, not a folder"}
    for out, message in bad.items():
        result = fishdreamer(command, source, "--grpc", "127.0.0.1:1", flag, str(out))
        assert result.returncode == 2, result.stderr
        assert result.stderr.strip() == f"fishdreamer {command}: error: {flag} {out}: {message}; give a folder"


def test_batch_lists_frames_it_cannot_read_as_failed(tmp_path, server):
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "good.png").write_bytes(fisheye_png((64, 64), seed=38))
    (frames / "dangling.png").symlink_to(tmp_path / "gone.png")
    os.mkfifo(frames / "fifo.png")  # read, it would block the batch
    listing = tmp_path / "frames.txt"
    listing.write_text(f"{frames / 'good.png'}\n{tmp_path / 'missing.png'}\n")
    for source, out in ((frames, tmp_path / "out"), (listing, tmp_path / "listed")):
        result = fishdreamer("batch", str(source), "--grpc", server.grpc_address, "--out", str(out))
        assert result.returncode == 1, result.stderr
        rows = {row["frame"]: row for row in csv.DictReader((out / "metrics.csv").open())}
        assert rows.pop("good.png")["status"] == "ok"
        assert {row["status"] for row in rows.values()} == {"failed"}
        assert f"1/{len(rows) + 1} frames completed" in result.stdout
        for name in rows:
            assert f"failed {name}: cannot read the frame: " in result.stdout
    errors = {row["frame"]: row["error"] for row in csv.DictReader((tmp_path / "out" / "metrics.csv").open())}
    assert errors["dangling.png"].endswith(f"is a dangling symbolic link (to {tmp_path / 'gone.png'})")
    assert errors["fifo.png"].endswith("is a FIFO, not an image file")
    assert "No such file or directory" in result.stdout  # the listing's missing.png
