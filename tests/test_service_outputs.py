"""Caller-chosen outputs and the FoV circle per camera, against the real shared ``fishdreamer serve``.

HTTP (query parameters, Accept) and gRPC (request fields) reach the same output options: the completed
image as PNG / JPEG / WebP / raw uint8, labels as PNGs or one palette PNG, a camera's circle reused
until reset. Defaults are unchanged; bad choices get 400 / INVALID_ARGUMENT saying what is supported.
"""

from __future__ import annotations

import base64
import io
import threading

import grpc
import httpx
import numpy as np
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from PIL import Image

from model.fov import inside_circle_mask
from model.frame import FovCircle
from model.imageio import decode_label_png
from service.grpc.server import CLIENT_OPTIONS
from tests.service_support import decode_png, fisheye_frame, fisheye_png


@pytest.fixture(scope="module")
def client(shared_server):
    with httpx.Client(base_url=shared_server.url, timeout=60) as http:
        yield http


@pytest.fixture(scope="module")
def stub(shared_server):
    with grpc.insecure_channel(shared_server.grpc_address, options=CLIENT_OPTIONS) as channel:
        yield pb_grpc.FishDreamerStub(channel)


def observed(body_or_response, width: int, height: int) -> np.ndarray:
    circle = body_or_response["fov_circle"] if isinstance(body_or_response, dict) else body_or_response.fov_circle
    if not isinstance(circle, dict):
        circle = {"cx": circle.cx, "cy": circle.cy, "r": circle.r}
    return inside_circle_mask(FovCircle(**circle), width, height)


def post(client, image: bytes, params: dict | None = None, accept: str | None = None) -> httpx.Response:
    headers = {"content-type": "image/png"} | ({"accept": accept} if accept else {})
    return client.post("/complete", content=image, params=params or {}, headers=headers)


# --- HTTP ----------------------------------------------------------------------------------------
def test_default_outputs_are_unchanged_pngs(client):
    image = fisheye_png((96, 80), seed=21)
    body = post(client, image).json()
    assert body["completed_image_format"] == "png" and body["completed_image"] is None
    completed = decode_png(base64.b64decode(body["completed_image_png"]))
    original = decode_png(image)
    inside = observed(body, 96, 80)
    np.testing.assert_array_equal(completed[inside], original[inside])  # lossless: observed pixels exact
    labels = decode_png(base64.b64decode(body["label_png"]))
    colour = decode_png(base64.b64decode(body["label_color_png"]))
    assert labels.shape == (80, 96) and colour.shape == (80, 96, 3)


@pytest.mark.parametrize(("fmt", "pil_format"), [("jpeg", "JPEG"), ("webp", "WEBP")])
def test_completed_image_as_jpeg_or_webp_in_json(client, fmt: str, pil_format: str):
    image = fisheye_png((96, 80), seed=22)
    body = post(client, image, {"image_format": fmt, "image_quality": 95}).json()
    assert body["completed_image_format"] == fmt and body["completed_image_png"] == ""
    completed = Image.open(io.BytesIO(base64.b64decode(body["completed_image"])))
    assert completed.format == pil_format and completed.size == (96, 80)
    error = np.asarray(completed.convert("RGB"), dtype=float) - decode_png(image)
    inside = observed(body, 96, 80)
    assert np.sqrt(np.mean(error[inside] ** 2)) < 12  # the same picture, lossy


@pytest.mark.parametrize(
    ("accept", "media_type"),
    [
        ("image/jpeg", "image/jpeg"),
        ("image/webp", "image/webp"),
        ("image/png", "image/png"),
        ("image/gif, image/webp", "image/webp"),
        # q-values count (RFC 9110 §12.5.1); a tie goes to the more specific match, then to the one named first
        ("image/jpeg;q=0.1, application/json;q=0.9", "application/json"),
        ("image/*", "image/png"),
        ("*/*", "application/json"),
        ("application/json, image/*", "application/json"),
        ("image/webp;q=0.4, image/jpeg;q=0.8, */*;q=0.1", "image/jpeg"),
    ],
)
def test_accept_header_answers_with_the_image_alone(client, accept: str, media_type: str):
    response = post(client, fisheye_png((96, 80), seed=23), accept=accept)
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == media_type
    if media_type == "application/json":
        assert response.json()["width"] == 96
    else:
        assert Image.open(io.BytesIO(response.content)).size == (96, 80)


@pytest.mark.parametrize(
    ("params", "accept", "message"),
    [
        ({"image_format": "gif"}, None, "use png, jpeg or webp"),
        ({"image_format": "raw"}, None, "raw uint8 pixels are a gRPC option"),
        (
            {"label_format": "rainbow"},
            None,
            "palette (one 8-bit palette PNG in label_png that is both); gray (label_png only)",
        ),
        ({"image_format": "png", "image_quality": 50}, None, "applies to jpeg and webp only"),
        ({}, "image/gif", "accepts neither JSON nor an image type this service produces"),
        ({"camera_id": "never-seen-camera", "reset_camera": "true"}, None, "has no cached FoV circle to reset"),
        ({"reset_camera": "true"}, None, "reset_camera needs a camera_id"),
    ],
)
def test_unsupported_choices_are_a_clear_400(client, params: dict, accept: str | None, message: str):
    response = post(client, fisheye_png((96, 80), seed=24), params, accept)
    assert response.status_code == 400, response.text
    assert message in response.json()["detail"]


def test_palette_label_png_is_the_label_map_and_the_colour_rendering(client):
    image = fisheye_png((96, 80), seed=25)
    default = post(client, image).json()
    palette = post(client, image, {"label_format": "palette"}).json()
    assert palette["label_color_png"] is None
    data = base64.b64decode(palette["label_png"])
    assert Image.open(io.BytesIO(data)).mode == "P"
    np.testing.assert_array_equal(decode_label_png(data), decode_png(base64.b64decode(default["label_png"])))
    rendered = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
    np.testing.assert_array_equal(rendered, decode_png(base64.b64decode(default["label_color_png"])))
    colour_only = post(client, image, {"label_format": "color", "include_completed": "false"}).json()
    assert (
        colour_only["label_png"] is None and colour_only["label_color_png"] and not colour_only["completed_image_png"]
    )


def test_camera_id_reuses_its_circle_until_reset(client):
    wide = fisheye_png((96, 80), seed=26, radius_frac=0.45)
    narrow = fisheye_png((96, 80), seed=27, radius_frac=0.3)
    camera = {"camera_id": "test-camera-26"}
    first = post(client, wide, camera).json()["fov_circle"]
    second = post(client, narrow, camera).json()["fov_circle"]
    assert second == first  # the camera's circle, not the narrow frame's own
    assert post(client, narrow).json()["fov_circle"]["r"] < first["r"] - 5  # without camera_id: detected
    reset = post(client, narrow, camera | {"reset_camera": "true"}).json()["fov_circle"]
    assert reset["r"] < first["r"] - 5  # forgotten, detected afresh (and cached for the camera)
    assert post(client, wide, camera).json()["fov_circle"] == reset
    other_size = post(client, fisheye_png((112, 80), seed=26), camera).json()["fov_circle"]
    assert other_size["cx"] == pytest.approx(56, abs=2)  # a new frame size never gets the old circle


def test_large_jpeg_keeps_observed_pixels_of_its_full_decode(client):
    frame, _ = fisheye_frame((704, 528), seed=28)
    buffer = io.BytesIO()
    Image.fromarray(frame).save(buffer, format="JPEG", quality=95)
    data = buffer.getvalue()
    response = client.post("/complete", content=data, headers={"content-type": "image/jpeg"})
    body = response.json()
    completed = decode_png(base64.b64decode(body["completed_image_png"]))
    original = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
    inside = observed(body, 704, 528)
    np.testing.assert_array_equal(completed[inside], original[inside])


def test_model_info_says_which_runtime_and_why(client, stub):
    info = client.get("/v1/model").json()
    # runtime=auto (the default): the winner of the start-up probe, with every candidate's time
    assert info["runtime_selection"].startswith(f"{info['runtime']} fp32 was fastest in a start-up probe")
    for candidate in ("torch fp32", "onnxruntime fp32"):
        assert candidate in info["runtime_selection"]
    assert stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=10).runtime_selection == info["runtime_selection"]


# --- gRPC ----------------------------------------------------------------------------------------
def test_raw_pixels_over_grpc_are_the_completed_image(stub):
    image = fisheye_png((80, 72), seed=31)
    png = stub.Complete(pb.CompleteRequest(image=image), timeout=60)
    raw = stub.Complete(pb.CompleteRequest(image=image, image_format="raw"), timeout=60)
    assert raw.completed_image_format == "raw" and raw.completed_image_png == b""
    pixels = np.frombuffer(raw.completed_image, dtype=np.uint8).reshape(raw.height, raw.width, 3)
    np.testing.assert_array_equal(pixels, decode_png(png.completed_image_png))  # same pixels, no codec
    assert png.completed_image_format == "png" and png.completed_image == b""


def test_grpc_palette_and_jpeg(stub):
    image = fisheye_png((80, 72), seed=32)
    response = stub.Complete(pb.CompleteRequest(image=image, image_format="jpeg", label_format="palette"), timeout=60)
    assert Image.open(io.BytesIO(response.completed_image)).format == "JPEG"
    assert Image.open(io.BytesIO(response.label_png)).mode == "P" and response.label_color_png == b""


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"image_format": "bmp"}, "use one of png, jpeg, webp, raw"),
        ({"label_format": "rgb"}, "use png (trainId label_png + RGB label_color_png (the default)); palette ("),
        ({"camera_id": "unknown-grpc-camera", "reset_camera": True}, "has no cached FoV circle to reset"),
        ({"camera_id": "x" * 200}, "at most 128"),
    ],
)
def test_grpc_unsupported_choices_are_invalid_argument(stub, fields: dict, message: str):
    with pytest.raises(grpc.RpcError) as caught:
        stub.Complete(pb.CompleteRequest(image=fisheye_png((64, 64), seed=33), **fields), timeout=60)
    assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert message in caught.value.details()


def test_stream_frames_of_one_camera_share_its_circle_and_others_keep_their_own(stub):
    frames = [fisheye_png((96, 80), seed=34, radius_frac=0.45), fisheye_png((96, 80), seed=35, radius_frac=0.3)]
    first_answered = threading.Event()

    def requests(camera_id: str):
        for index, image in enumerate(frames):
            yield pb.StreamFrame(frame_id=str(index), request=pb.CompleteRequest(image=image, camera_id=camera_id))
            assert first_answered.wait(60)  # the second frame goes once the first frame's circle is known

    def circles(camera_id: str) -> dict[str, tuple[float, float, float]]:
        first_answered.clear()
        found = {}
        for result in stub.CompleteStream(requests(camera_id), timeout=60):
            circle = result.result.fov_circle
            found[result.frame_id] = (circle.cx, circle.cy, circle.r)
            first_answered.set()
        return found

    shared = circles("stream-camera-34")
    assert shared["0"] == shared["1"]  # the camera's circle, detected on its first frame
    own = circles("")  # no camera_id (e.g. a folder of frames from many cameras): each frame is detected
    assert own["1"][2] < own["0"][2] - 5


@pytest.mark.parametrize(
    ("params", "accept", "message"),
    [
        ({}, "image/png;q=0", "accepts neither JSON nor an image type this service produces"),
        ({}, "*/*;q=0", "accepts neither JSON nor an image type this service produces"),
        ({"include_completed": "false"}, "image/png", "include_completed=false for none of it"),
    ],
)
def test_an_accept_header_that_rules_everything_out_is_a_400(client, params: dict, accept: str, message: str):
    response = post(client, fisheye_png((96, 80), seed=27), params, accept)
    assert response.status_code == 400 and message in response.json()["detail"], response.text
