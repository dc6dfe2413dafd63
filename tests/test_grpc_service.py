"""fishdreamer.v1 over gRPC against a real ``fishdreamer serve`` process, with real grpc stubs."""

from __future__ import annotations

import threading

import grpc
import numpy as np
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from model.fov import inside_circle_mask
from model.frame import FovCircle
from service.grpc.server import CLIENT_OPTIONS
from tests.service_support import (
    SHARED_MAX_BATCH_SIZE,
    SHARED_MAX_BODY,
    decode_png,
    fisheye_frame,
    fisheye_png,
    png_bytes,
)

MAX_MESSAGE = SHARED_MAX_BODY


@pytest.fixture(scope="module")
def server(shared_server):
    return shared_server


@pytest.fixture(scope="module")
def channel(server):
    with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as ch:
        yield ch


@pytest.fixture(scope="module")
def stub(channel):
    return pb_grpc.FishDreamerStub(channel)


def assert_observed_pixels_kept(response: pb.CompleteResponse, image_png: bytes) -> np.ndarray:
    original = decode_png(image_png)
    completed = decode_png(response.completed_image_png)
    assert completed.shape == original.shape == (response.height, response.width, 3)
    circle = FovCircle(response.fov_circle.cx, response.fov_circle.cy, response.fov_circle.r)
    inside = inside_circle_mask(circle, response.width, response.height)
    np.testing.assert_array_equal(completed[inside], original[inside])
    return completed


def test_unary_round_trip(stub):
    image = fisheye_png((80, 72), seed=11)
    response = stub.Complete(pb.CompleteRequest(image=image, include_confidence=True, request_id="abc"), timeout=60)
    assert response.request_id == "abc"
    assert (response.width, response.height) == (80, 72)
    assert_observed_pixels_kept(response, image)
    labels = decode_png(response.label_png)
    assert labels.shape == (72, 80) and set(np.unique(labels)) <= set(range(19)) | {255}
    assert decode_png(response.label_color_png).shape == (72, 80, 3)
    assert decode_png(response.confidence_png).shape == (72, 80)
    metrics = response.metrics
    assert metrics.batch_size >= 1 and metrics.timings_ms.inference > 0
    assert metrics.timings_ms.total >= metrics.timings_ms.inference
    # the default runtime=auto serves whichever fp32 runtime its start-up probe measured fastest
    assert metrics.runtime in ("torch", "onnxruntime", "openvino") and (metrics.device, metrics.precision) == (
        "cpu",
        "fp32",
    )
    assert 0 < metrics.blind_fraction < 1
    assert sum(metrics.class_fractions.in_fov.values()) == pytest.approx(1.0, abs=1e-6)
    assert 0 < metrics.mean_confidence_beyond_fov <= 1
    assert not metrics.quality


def test_fov_circle_given_and_label_omitted(stub):
    image = fisheye_png((64, 64), seed=12)
    request = pb.CompleteRequest(image=image, fov_circle=pb.FovCircle(cx=32, cy=32, r=27), omit_label=True)
    response = stub.Complete(request, timeout=60)
    assert (response.fov_circle.cx, response.fov_circle.cy, response.fov_circle.r) == (32, 32, 27)
    assert response.label_png == b"" and response.label_color_png == b""
    assert_observed_pixels_kept(response, image)


def test_ground_truth_gives_quality(stub):
    observed, complete = fisheye_frame((64, 64), seed=16)
    labels = np.random.default_rng(16).integers(0, 19, size=(64, 64)).astype(np.uint8)
    request = pb.CompleteRequest(image=png_bytes(observed), gt_image=png_bytes(complete), gt_label=png_bytes(labels))
    quality = stub.Complete(request, timeout=60).metrics.quality
    assert 0 < quality["psnr_blind"] < quality["psnr"]
    assert 0 <= quality["miou_beyond_fov"] <= 100 and 0 <= quality["miou"] <= 100


def test_model_info(stub):
    info = stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=10)
    assert info.variant == "fishdreamer-compact" and info.input_size == 128 and info.num_classes == 20
    assert info.classes[0].name == "road" and list(info.classes[0].color) == [128, 64, 128]
    assert info.max_batch_size == SHARED_MAX_BATCH_SIZE and "source" in info.provenance


def test_health_and_reflection(channel):
    health = health_pb2_grpc.HealthStub(channel)
    for service in ("", "fishdreamer.v1.FishDreamer"):
        reply = health.Check(health_pb2.HealthCheckRequest(service=service), timeout=10)
        assert reply.status == health_pb2.HealthCheckResponse.SERVING
    reflection = reflection_pb2_grpc.ServerReflectionStub(channel)
    replies = list(
        reflection.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=10)
    )
    names = {s.name for s in replies[0].list_services_response.service}
    assert {"fishdreamer.v1.FishDreamer", "grpc.health.v1.Health"} <= names


def test_stream_many_frames_in_flight_tagged_by_frame_id(stub):
    images = {f"frame-{i}": fisheye_png((72, 64), seed=200 + i) for i in range(9)}
    images["frame-bad"] = b"not an image at all"
    sent = threading.Event()

    def frames():
        for frame_id, image in images.items():
            yield pb.StreamFrame(frame_id=frame_id, request=pb.CompleteRequest(image=image))
        sent.set()

    results = list(stub.CompleteStream(frames(), timeout=120))
    assert sent.is_set()
    by_id = {r.frame_id: r for r in results}
    assert len(results) == len(images) and set(by_id) == set(images)
    bad = by_id.pop("frame-bad")
    assert bad.WhichOneof("outcome") == "error"
    assert bad.error.code_name == "INVALID_ARGUMENT" and bad.error.code == grpc.StatusCode.INVALID_ARGUMENT.value[0]
    assert "not a recognised image" in bad.error.detail
    completed = [assert_observed_pixels_kept(by_id[k].result, images[k]) for k in by_id]
    assert len({c.tobytes() for c in completed}) == len(completed)
    assert max(r.result.metrics.batch_size for r in by_id.values()) > 1


BAD_REQUESTS = {
    "empty image": (pb.CompleteRequest(), "empty"),
    "not an image": (pb.CompleteRequest(image=b"GIF89a-but-not-really"), "image"),
    "truncated png": (pb.CompleteRequest(image=fisheye_png((96, 96), seed=13)[:200]), "truncated"),
    "1x1 px": (pb.CompleteRequest(image=png_bytes(np.zeros((1, 1, 3), np.uint8))), "too small"),
    "too many pixels": (pb.CompleteRequest(image=png_bytes(np.zeros((1100, 1000), np.uint8))), "limit"),
    "zero radius": (
        pb.CompleteRequest(image=fisheye_png(seed=14), fov_circle=pb.FovCircle(cx=5, cy=5, r=0)),
        "positive",
    ),
    "nan centre": (
        pb.CompleteRequest(image=fisheye_png(seed=14), fov_circle=pb.FovCircle(cx=float("nan"), r=5)),
        "finite",
    ),
}


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_input_is_invalid_argument_with_detail(stub, case):
    request, message = BAD_REQUESTS[case]
    with pytest.raises(grpc.RpcError) as failure:
        stub.Complete(request, timeout=30)
    assert failure.value.code() == grpc.StatusCode.INVALID_ARGUMENT, failure.value.details()
    assert message.lower() in failure.value.details().lower()


def test_deadline_shorter_than_the_work_is_deadline_exceeded_and_the_server_goes_on(stub):
    image = fisheye_png((96, 96), seed=15)
    with pytest.raises(grpc.RpcError) as failure:
        stub.Complete(pb.CompleteRequest(image=image), timeout=0.005)
    assert failure.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert stub.Complete(pb.CompleteRequest(image=image), timeout=60).width == 96


def test_message_over_the_limit_is_resource_exhausted(stub):
    with pytest.raises(grpc.RpcError) as failure:
        stub.Complete(pb.CompleteRequest(image=b"\0" * (MAX_MESSAGE + 100)), timeout=30)
    assert failure.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert "larger than max" in failure.value.details()


def test_a_fov_fallback_is_in_the_metrics_and_the_trailing_metadata(stub):
    photo = png_bytes(np.random.default_rng(19).integers(30, 220, (80, 96, 3), dtype=np.uint8))  # no dark border
    reply, call = stub.Complete.with_call(pb.CompleteRequest(image=photo), timeout=60)
    assert reply.metrics.fov_source == "fallback"
    assert ("fishdreamer-fov-source", "fallback") in tuple(call.trailing_metadata())
    reply, call = stub.Complete.with_call(pb.CompleteRequest(image=fisheye_png(seed=20)), timeout=60)
    assert reply.metrics.fov_source == "detected"
    assert ("fishdreamer-fov-source", "detected") in tuple(call.trailing_metadata())


def test_require_fov_refuses_a_plain_photo_with_failed_precondition(stub):
    photo = png_bytes(np.random.default_rng(21).integers(30, 220, (80, 96, 3), dtype=np.uint8))  # no dark border
    with pytest.raises(grpc.RpcError) as failure:
        stub.Complete(pb.CompleteRequest(image=photo, require_fov=True), timeout=60)
    assert failure.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "no fisheye border was found" in failure.value.details()
    reply = stub.Complete(pb.CompleteRequest(image=fisheye_png(seed=22), require_fov=True), timeout=60)
    assert reply.metrics.fov_source == "detected"  # a fisheye frame passes
