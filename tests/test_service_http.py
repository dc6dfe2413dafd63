"""POST /complete and the operational endpoints against a real ``fishdreamer serve`` process."""

from __future__ import annotations

import asyncio
import base64
import gzip
import io
import re
import struct
import zlib

import grpc
import httpx
import numpy as np
import pytest
from PIL import Image

from tests.service_support import (
    SHARED_MAX_BODY,
    SHARED_MAX_PIXELS,
    assert_observed_pixels_kept,
    decode_png,
    fisheye_frame,
    fisheye_png,
    metric,
    png_bytes,
    start_server,
)

MAX_BODY = SHARED_MAX_BODY
MAX_PIXELS = SHARED_MAX_PIXELS


@pytest.fixture(scope="module")
def server(shared_server):
    return shared_server


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.url, timeout=60) as http:
        yield http


def test_multipart_round_trip_keeps_observed_pixels_and_reports_metrics(client):
    image = fisheye_png((96, 80), seed=1)
    response = client.post("/complete", files={"image": ("frame.png", image, "image/png")})
    assert response.status_code == 200, response.text
    body = response.json()
    assert (body["width"], body["height"]) == (96, 80)
    assert response.headers["x-request-id"] == body["request_id"]
    assert_observed_pixels_kept(body, image)

    labels = decode_png(base64.b64decode(body["label_png"]))
    assert labels.shape == (80, 96) and labels.dtype == np.uint8
    assert set(np.unique(labels)) <= set(range(19)) | {255}
    assert decode_png(base64.b64decode(body["label_color_png"])).shape == (80, 96, 3)
    assert body["confidence_png"] is None

    metrics = body["metrics"]
    timings = metrics["timings_ms"]
    assert set(timings) >= {"decode", "queue_wait", "inference", "postprocess", "encode", "total"}
    assert all(v >= 0 for v in timings.values()) and timings["inference"] > 0
    assert timings["total"] >= timings["inference"] + timings["decode"]
    assert metrics["batch_size"] >= 1
    assert metrics["runtime"] in ("torch", "onnxruntime", "openvino")  # the default runtime=auto's pick
    assert (metrics["device"], metrics["precision"]) == ("cpu", "fp32")
    r = body["fov_circle"]["r"]
    assert metrics["blind_fraction"] == pytest.approx(1 - np.pi * r * r / (96 * 80), abs=0.03)
    for region in ("in_fov", "beyond_fov"):
        assert sum(metrics["class_fractions"][region].values()) == pytest.approx(1.0, abs=1e-6)
        assert 0 < metrics["mean_confidence"][region] <= 1
    assert metrics["quality"] is None


def test_raw_body_with_fov_circle_and_confidence(client):
    image = fisheye_png((64, 64), seed=2)
    response = client.post(
        "/complete",
        content=image,
        headers={"content-type": "image/png"},
        params={"cx": 32, "cy": 32, "r": 28, "include_confidence": "true"},
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["fov_circle"] == {"cx": 32.0, "cy": 32.0, "r": 28.0}
    assert_observed_pixels_kept(body, image)
    confidence = decode_png(base64.b64decode(body["confidence_png"]))
    assert confidence.shape == (64, 64) and confidence.dtype == np.uint8 and confidence.max() > 0


def test_ground_truth_gives_quality_metrics(client):
    observed, complete = fisheye_frame((64, 64), seed=7)
    labels = np.random.default_rng(7).integers(0, 19, size=(64, 64)).astype(np.uint8)
    labels[:4] = 255
    files = {
        "image": ("frame.png", png_bytes(observed), "image/png"),
        "gt_image": ("gt.png", png_bytes(complete), "image/png"),
        "gt_label": ("gt_label.png", png_bytes(labels), "image/png"),
    }
    response = client.post("/complete", files=files)
    assert response.status_code == 200, response.text
    quality = response.json()["metrics"]["quality"]
    # Observed pixels are exact, so the whole-frame error is the blind error diluted: PSNR is higher.
    assert 0 < quality["psnr_blind"] < quality["psnr"]
    assert -1 <= quality["ssim_blind"] <= quality["ssim"] <= 1
    for key in ("miou", "miou_in_fov", "miou_beyond_fov", "pixel_accuracy"):
        assert 0 <= quality[key] <= 100

    files["gt_label"] = ("gt_label.png", png_bytes(labels[:32]), "image/png")
    mismatch = client.post("/complete", files=files)
    assert mismatch.status_code == 400 and "pixel for pixel" in mismatch.json()["detail"]


def test_accept_png_returns_only_the_completed_image(client):
    image = fisheye_png((64, 48), seed=3)
    response = client.post(
        "/complete", content=image, headers={"content-type": "application/octet-stream", "accept": "image/png"}
    )
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    assert decode_png(response.content).shape == (48, 64, 3)


def test_concurrent_requests_each_get_their_own_result_in_shared_batches(client, server):
    images = [fisheye_png((72, 64), seed=100 + i) for i in range(8)]

    async def send_all() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=server.url, timeout=60) as http:
            return await asyncio.gather(
                *(http.post("/complete", content=im, headers={"content-type": "image/png"}) for im in images)
            )

    responses = asyncio.run(send_all())
    assert [r.status_code for r in responses] == [200] * 8
    bodies = [r.json() for r in responses]
    completed = [assert_observed_pixels_kept(body, im) for body, im in zip(bodies, images, strict=True)]
    assert len({c.tobytes() for c in completed}) == 8
    assert len({b["request_id"] for b in bodies}) == 8
    assert max(b["metrics"]["batch_size"] for b in bodies) > 1
    exposition = client.get("/metrics").text
    assert float(re.search(r'fishdreamer_batch_size_bucket\{le="1.0"\} (\S+)', exposition).group(1)) < float(
        re.search(r"fishdreamer_batch_size_count (\S+)", exposition).group(1)
    )


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header claims width×height, with (almost) no pixel data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def _bomb_png() -> bytes:
    """A valid 6000×6000 PNG of zeros: ~36 MP that compresses to a few tens of kB."""
    buffer = io.BytesIO()
    Image.new("L", (6000, 6000)).save(buffer, format="PNG", compress_level=9)
    return buffer.getvalue()


def _cmyk_jpeg() -> bytes:
    buffer = io.BytesIO()
    Image.new("CMYK", (64, 64), (10, 20, 30, 40)).save(buffer, format="JPEG")
    return buffer.getvalue()


PNG = {"content-type": "image/png"}
BAD_REQUESTS = {
    "empty body": (dict(content=b"", headers=PNG), {400}, "empty"),
    "not an image": (dict(content=b"hello, this is text" * 10, headers=PNG), {400}, "not a recognised image"),
    "truncated png": (dict(content=fisheye_png((96, 96), seed=4)[:300], headers=PNG), {400}, "truncated"),
    "1x1 px": (dict(content=png_bytes(np.zeros((1, 1, 3), np.uint8)), headers=PNG), {400, 422}, "too small"),
    "huge dimensions": (dict(content=_png_header_only(30000, 30000), headers=PNG), {413}, "limit"),
    "decompression bomb": (dict(content=_bomb_png(), headers=PNG), {413}, "limit"),
    "wrong content type": (dict(content=b"{}", headers={"content-type": "application/json"}), {415}, "multipart"),
    "body over the limit": (dict(content=b"\0" * (MAX_BODY + 10), headers=PNG), {413}, "limit"),
    "multipart without image": (dict(files={"picture": ("a.png", b"x", "image/png")}), {400}, "'image'"),
    "negative radius": (
        dict(content=fisheye_png(seed=5), headers=PNG, params={"cx": 40, "cy": 40, "r": -3}),
        {422},
        "positive",
    ),
    "partial circle": (dict(content=fisheye_png(seed=5), headers=PNG, params={"cx": 40}), {422}, "missing"),
    "circle off the image": (
        dict(content=fisheye_png(seed=5), headers=PNG, params={"cx": 900, "cy": 900, "r": 30}),
        {422},
        "overlap",
    ),
    "circle not a number": (
        dict(content=fisheye_png(seed=5), headers=PNG, params={"cx": "x", "cy": 1, "r": 2}),
        {422},
        "cx",
    ),
}


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_input_gets_a_4xx_with_a_message(client, case):
    kwargs, statuses, message = BAD_REQUESTS[case]
    response = client.post("/complete", **kwargs)
    assert response.status_code in statuses, response.text
    body = response.json()
    assert set(body) == {"error", "detail"}
    assert message.lower() in body["detail"].lower(), body


def test_a_cmyk_jpeg_is_served_as_rgb(client):
    response = client.post("/complete", content=_cmyk_jpeg(), headers={"content-type": "image/jpeg"})
    assert response.status_code == 200, response.text
    assert (response.json()["width"], response.json()["height"]) == (64, 64)


def test_service_still_healthy_after_bad_inputs(client):
    assert client.get("/readyz").status_code == 200
    response = client.post("/complete", content=fisheye_png(seed=6), headers=PNG)
    assert response.status_code == 200


def test_operational_endpoints(client):
    assert client.get("/healthz").json()["status"] == "ok"
    assert client.get("/readyz").json() == {"status": "ready"}
    info = client.get("/v1/model").json()
    assert info["variant"] == "fishdreamer-compact" and info["input_size"] == 128
    assert info["classes"][0] == {"train_id": 0, "name": "road", "color": [128, 64, 128]}
    assert info["runtime"] in ("torch", "onnxruntime", "openvino") and info["device"] == "cpu"
    assert "source" in info["provenance"]
    schema = client.get("/openapi.json").json()
    assert "multipart/form-data" in schema["paths"]["/complete"]["post"]["requestBody"]["content"]
    assert client.get("/docs").status_code == 200
    missing = client.get("/no-such-route")
    assert missing.status_code == 404 and missing.json()["error"] == "not_found"
    exposition = client.get("/metrics").text
    for name in (
        "fishdreamer_requests_total",
        "fishdreamer_request_latency_seconds_bucket",
        "fishdreamer_batch_size_bucket",
        "fishdreamer_queue_depth",
        "fishdreamer_inference_seconds_bucket",
    ):
        assert name in exposition
    assert re.search(r'fishdreamer_requests_total\{route="POST /complete",status="200"\} [1-9]', exposition)
    assert re.search(r'fishdreamer_requests_total\{route="POST /complete",status="415"\} [1-9]', exposition)


def test_http_and_grpc_requests_share_batches(server):
    """Two HTTP and two gRPC requests at once: a batch larger than 2 must mix the transports. Up to three rounds:
    the pairs' arrival may straddle the shared server's 60 ms window (2 of 48 rounds did on a quiet host), while
    transports that never share a batch fail every round."""
    from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
    from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

    from service.grpc.server import CLIENT_OPTIONS

    images = [fisheye_png((64, 64), seed=600 + i) for i in range(4)]

    async def send_all() -> list[int]:
        async with (
            httpx.AsyncClient(base_url=server.url, timeout=60) as http,
            grpc.aio.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel,
        ):
            stub = pb_grpc.FishDreamerStub(channel)
            replies = await asyncio.gather(
                *(http.post("/complete", content=im, headers=PNG) for im in images[:2]),
                *(stub.Complete(pb.CompleteRequest(image=im), timeout=60) for im in images[2:]),
            )
        return [r.json()["metrics"]["batch_size"] for r in replies[:2]] + [r.metrics.batch_size for r in replies[2:]]

    rounds = []
    for _ in range(3):
        rounds.append(asyncio.run(send_all()))
        if max(rounds[-1]) > 2:
            break
    assert max(rounds[-1]) > 2, f"batch sizes per round (HTTP, HTTP, gRPC, gRPC): {rounds}"


def test_a_frame_without_a_fov_border_is_answered_as_a_visible_fallback(server, client):
    counted = 'fishdreamer_fov_circles_total{source="fallback"}'
    before = metric(server.url, counted)
    photo = png_bytes(np.random.default_rng(17).integers(30, 220, (80, 96, 3), dtype=np.uint8))  # no dark border
    response = client.post("/complete", content=photo, headers={"content-type": "image/png"})
    assert response.status_code == 200, response.text
    assert response.headers["x-fov-source"] == "fallback"
    assert response.json()["metrics"]["fov_source"] == "fallback"
    assert response.json()["fov_circle"] == {"cx": 48.0, "cy": 40.0, "r": 40.0}  # the inscribed circle
    assert metric(server.url, counted) == before + 1

    fisheye = client.post("/complete", content=fisheye_png(seed=18), headers={"content-type": "image/png"})
    assert fisheye.headers["x-fov-source"] == "detected" and fisheye.json()["metrics"]["fov_source"] == "detected"
    given = client.post(
        "/complete", content=photo, headers={"content-type": "image/png"}, params={"cx": 48, "cy": 40, "r": 30}
    )
    assert given.headers["x-fov-source"] == "given"


def test_a_lone_request_does_not_wait_out_the_batch_delay(compact_weights):
    # The default batch_wait="arriving": with no other frame being decoded, nothing can join the batch,
    # so a lone caller is not held for max_batch_delay_ms (5 s here) on the chance of a partner.
    from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
    from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

    from service.grpc.server import CLIENT_OPTIONS

    server = start_server(compact_weights, max_batch_size=4, max_batch_delay_ms=5000)
    try:
        image = fisheye_png((64, 56), seed=880)
        for _ in range(2):
            response = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=60)
            assert response.status_code == 200, response.text
            metrics = response.json()["metrics"]
            assert metrics["batch_size"] == 1 and metrics["timings_ms"]["queue_wait"] < 2500, metrics
        assert httpx.get(server.url + "/v1/model", timeout=10).json()["batching"]["batch_wait"] == "arriving"
        with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
            info = pb_grpc.FishDreamerStub(channel).GetModelInfo(pb.GetModelInfoRequest(), timeout=10)
        assert info.batch_wait == "arriving" and info.max_batch_delay_ms == 5000
    finally:
        assert server.terminate() == 0, server.log()


def test_require_fov_refuses_a_plain_photo_and_the_default_says_fallback(client):
    photo = png_bytes(np.random.default_rng(23).integers(30, 220, (80, 96, 3), dtype=np.uint8))  # no dark border
    refused = client.post("/complete", params={"require_fov": "true"}, files={"image": ("p.png", photo, "image/png")})
    assert refused.status_code == 422, refused.text
    assert refused.json()["error"] == "fov_not_found"
    assert "require_fov" in refused.json()["detail"]
    served = client.post("/complete", files={"image": ("p.png", photo, "image/png")})  # default: served, flagged
    assert served.status_code == 200 and served.json()["metrics"]["fov_source"] == "fallback"
    assert served.headers["x-fov-source"] == "fallback"


def test_model_info_has_a_palette_and_void_is_the_label_value(client):
    info = client.get("/v1/model").json()
    assert info["palette"] == [entry["color"] for entry in info["classes"]]
    by_name = {entry["name"]: entry for entry in info["classes"]}
    assert by_name["void"]["train_id"] == 255, "label PNGs mark void 255: the class table must say the same"
    body = client.post("/complete", content=fisheye_png(seed=24), headers={"content-type": "image/png"}).json()
    labels = decode_png(base64.b64decode(body["label_png"]))
    assert set(np.unique(labels)) <= {entry["train_id"] for entry in info["classes"]}


# --- what a request says once, and only once -----------------------------------------------------
def test_a_repeated_field_or_image_part_is_refused_not_guessed(client):
    image = fisheye_png((64, 64), seed=31)
    twice = client.post("/complete", files=[("image", ("a.png", image, "image/png")), ("image", ("b.png", image))])
    assert twice.status_code == 422 and "'image' given more than once" in twice.json()["detail"], twice.text
    radii = client.post(
        "/complete", files={"image": ("a.png", image)}, data={"r": ["30", "20"], "cx": "32", "cy": "32"}
    )
    assert radii.status_code == 422 and "'r' given more than once" in radii.json()["detail"], radii.text
    query = client.post("/complete?r=30&r=20&cx=32&cy=32", content=image, headers=PNG)
    assert query.status_code == 422 and "query parameter 'r'" in query.json()["detail"], query.text


def test_a_circle_split_between_query_and_form_is_one_circle(client):
    image = fisheye_png((64, 64), seed=32)
    response = client.post("/complete?cx=32&cy=32", files={"image": ("a.png", image)}, data={"r": "20"})
    assert response.status_code == 200, response.text
    assert response.json()["fov_circle"] == {"cx": 32.0, "cy": 32.0, "r": 20.0}
    partial = client.post("/complete?cx=32", files={"image": ("a.png", image)}, data={"cy": "32"})
    assert partial.status_code == 422 and "missing r" in partial.json()["detail"], partial.text


def test_a_gzip_body_is_inflated_and_an_unknown_coding_is_415(client):
    image = fisheye_png((64, 64), seed=33)
    plain = client.post("/complete", content=image, headers=PNG | {"accept": "image/png"})
    gzipped = client.post(
        "/complete", content=gzip.compress(image), headers=PNG | {"accept": "image/png", "content-encoding": "gzip"}
    )
    assert gzipped.status_code == 200, gzipped.text
    np.testing.assert_array_equal(decode_png(gzipped.content), decode_png(plain.content))
    brotli = client.post("/complete", content=image, headers=PNG | {"content-encoding": "br"})
    assert brotli.status_code == 415 and "gzip, deflate or unencoded" in brotli.json()["detail"], brotli.text
    assert brotli.headers["accept-encoding"] == "gzip, deflate, identity"


def test_a_camera_id_with_a_slash_reads_back_and_an_invisible_character_is_refused(client):
    image = fisheye_png((64, 64), seed=34)
    assert client.post("/complete", content=image, headers=PNG, params={"camera_id": "site-3/cam 1"}).status_code == 200
    record = client.get("/v1/cameras/site-3%2Fcam%201")
    assert record.status_code == 200 and record.json()["camera_id"] == "site-3/cam 1", record.text
    for hidden in ("cam\x001", "cam\u202e1"):
        refused = client.post("/complete", content=image, headers=PNG, params={"camera_id": hidden})
        assert refused.status_code == 400 and "visible characters" in refused.json()["detail"], refused.text
    for raw, message in (("%FF", "not UTF-8"), ("%20%20", "white space"), ("cam%201%20", "white space")):
        refused = client.post(f"/complete?camera_id={raw}", content=image, headers=PNG)  # %FF, %FE: one camera
        assert refused.status_code == 400 and message in refused.json()["detail"], (raw, refused.text)


def test_ground_truth_labels_must_be_lossless_train_ids(client):
    observed, _ = fisheye_frame((64, 64), seed=35)
    labels = np.full((64, 64), 7, np.uint8)
    jpeg = io.BytesIO()
    Image.fromarray(labels).save(jpeg, format="JPEG")
    cases = {
        "a JPEG": (jpeg.getvalue(), "send it as a PNG"),
        "labelIds": (png_bytes(np.full((64, 64), 26, np.uint8)), "26, which are no trainId"),
    }
    for name, (data, message) in cases.items():
        files = {"image": ("frame.png", png_bytes(observed)), "gt_label": ("gt.png", data)}
        response = client.post("/complete", files=files)
        assert response.status_code == 400 and message in response.json()["detail"], (name, response.text)


def test_repeated_accept_and_content_encoding_headers_are_read_as_one_list(client):
    image = fisheye_png((64, 64), seed=36)
    accept = [("content-type", "image/png"), ("accept", "application/json;q=0.1"), ("accept", "image/png")]
    answered = client.post("/complete", content=image, headers=accept)
    assert answered.status_code == 200 and answered.headers["content-type"] == "image/png", answered.text
    coded = [("content-type", "image/png"), ("content-encoding", "identity"), ("content-encoding", "gzip")]
    inflated = client.post("/complete", content=gzip.compress(image), headers=coded)
    assert inflated.status_code == 200, inflated.text


def test_an_empty_ground_truth_part_is_refused_not_scored_as_nothing(client):
    observed, _ = fisheye_frame((64, 64), seed=37)
    files = {"image": ("frame.png", png_bytes(observed)), "gt_label": ("gt.png", b"")}
    response = client.post("/complete", files=files)
    assert response.status_code == 400 and "'gt_label' field is empty" in response.json()["detail"], response.text
