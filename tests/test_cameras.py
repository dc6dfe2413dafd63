"""Camera health: the bounded store alone, then a real ``fishdreamer serve`` fed by cameras that change."""

from __future__ import annotations

import base64
import gc
import json
import os

import grpc
import httpx
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from prometheus_client import CollectorRegistry, generate_latest

from service.core.cameras import RECORD_BYTES, CameraHealth
from tests.service_support import fisheye_frame, fisheye_png, metric, png_bytes

CIRCLE = (48.0, 40.0, 36.0)


def observe(store: CameraHealth, camera: str, circle=CIRCLE, source: str = "detected") -> None:
    store.observe(camera, source, circle, 0.5, 10.0)


# --- the store -----------------------------------------------------------------------------------
def test_a_circle_that_moves_marks_the_camera_drifted_once_until_it_is_reset():
    registry = CollectorRegistry()
    store = CameraHealth(10, drift_px=4.0, registry=registry)
    for _ in range(5):
        observe(store, "cam")
    assert store.get("cam").drift_px == 0 and not store.get("cam").drifted
    for _ in range(3):  # the lens was knocked: the centre moved 10 px
        observe(store, "cam", (58.0, 40.0, 36.0))
    record = store.get("cam")
    assert record.drifted and record.max_drift_px == pytest.approx(10.0)
    assert record.drift_px < record.max_drift_px  # the estimate follows the new mounting...
    assert store.drifted_count == 1  # ...but the camera stays marked until someone looks
    assert metric_value(registry, "fishdreamer_camera_drift_events_total") == 1.0
    assert metric_value(registry, "fishdreamer_cameras_drifted") == 1.0
    store.reset("cam")
    assert not store.get("cam").drifted and store.drifted_count == 0 and store.get("cam").estimate is None


def test_a_camera_that_stops_being_fisheye_is_counted_as_falling_back():
    store = CameraHealth(10)
    for _ in range(5):
        observe(store, "cam")
    assert store.get("cam").fisheye
    for _ in range(10):  # a plain photo: no border, the inscribed circle assumed
        store.observe("cam", "fallback", (48.0, 40.0, 40.0), 0.5, 10.0)
    record = store.get("cam")
    assert not record.fisheye and record.fallback_rate > 0.5 and store.falling_back_count == 1
    assert record.max_drift_px == 0  # a fallback's inscribed circle is no measurement of the lens
    assert [r.camera_id for r in store.recent(10, "not_fisheye")] == ["cam"]


def test_the_store_at_its_size_limit_forgets_the_least_recently_seen_within_its_memory_bound():
    size = 100_000
    store = CameraHealth(size, drift_px=4.0)
    gc.collect()
    before = resident_bytes()
    for index in range(size):
        # ids as long as a fleet's (a site, a pole, a lens): 32 characters
        observe(store, f"site-{index // 1000:04d}/pole-{index:08d}/ln0")
        observe(store, f"site-{index // 1000:04d}/pole-{index:08d}/ln0", (60.0, 40.0, 36.0))  # drifted
    held = resident_bytes() - before  # what the process grew by (tracemalloc would say ~10 % less, 4x slower)
    assert len(store) == size and store.drifted_count == size
    assert held / size <= RECORD_BYTES, f"{held / size:.0f} bytes per camera"
    observe(store, "one-more")
    assert len(store) == size and store.get("site-0000/pole-00000000/ln0") is None  # the oldest went
    assert store.drifted_count == size - 1  # the forgotten camera's mark went with it
    assert store.recent(1)[0].camera_id == "one-more"


def test_a_camera_seen_again_is_not_the_next_forgotten():
    store = CameraHealth(2)
    observe(store, "a")
    observe(store, "b")
    observe(store, "a")
    observe(store, "c")
    assert store.get("a") is not None and store.get("b") is None


def resident_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def metric_value(registry: CollectorRegistry, sample: str) -> float:
    for line in generate_latest(registry).decode().splitlines():
        if line.startswith(sample + " "):
            return float(line.split()[1])
    raise AssertionError(f"{sample} not exported")


# --- a real server -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def server(observed_server):
    return observed_server  # redetection every 3rd frame, 4 px drift, 50 cameras (tests/conftest.py)


def send(server, camera: str, image: bytes, **form: str) -> dict:
    response = httpx.post(
        server.url + "/complete",
        files={"image": ("frame.png", image, "image/png")},
        data={"camera_id": camera, "label_format": "none", "include_completed": "false", **form},
        timeout=60,
    )
    assert response.status_code == 200, response.text
    return response.json()


def health(server, camera: str) -> dict:
    response = httpx.get(f"{server.url}/v1/cameras/{camera}", timeout=10)
    assert response.status_code == 200, response.text
    return response.json()


def test_a_knocked_lens_is_found_by_redetection_and_shown_at_the_endpoints_and_metrics(server):
    for seed in range(3):
        send(server, "pole-7", fisheye_png(seed=seed, radius_frac=0.45))
    assert health(server, "pole-7")["drifted"] is False
    # the lens was knocked: its circle is smaller now; the cached circle hides it until the redetection
    for seed in range(4):
        send(server, "pole-7", fisheye_png(seed=seed, radius_frac=0.3))
    record = health(server, "pole-7")
    assert record["drifted"] is True and record["max_drift_px"] > 4, record
    assert record["fov_sources"]["detected"] == 7 and record["frames"] == 7
    assert record["fov_circle"]["r"] < 30 < record["estimated_fov_circle"]["r"] + 4
    assert 0 <= record["mean_confidence_beyond_fov"] <= 1 and record["latency_ms"] > 0
    listing = httpx.get(server.url + "/v1/cameras", params={"only": "drifted"}, timeout=10).json()
    assert "pole-7" in [camera["camera_id"] for camera in listing["cameras"]] and listing["max_cameras"] == 50
    assert metric(server.url, "fishdreamer_cameras_drifted") >= 1
    assert metric(server.url, "fishdreamer_camera_drift_events_total") >= 1
    assert metric(server.url, 'fishdreamer_camera_frames_total{fov_source="detected"}') >= 7
    # the operator refits the lens and says so: the mark is cleared, a new estimate begins
    send(server, "pole-7", fisheye_png(seed=9, radius_frac=0.3), reset_camera="true")
    assert health(server, "pole-7")["drifted"] is False


def test_a_camera_that_stops_being_fisheye_falls_back_and_is_listed(server):
    send(server, "pole-8", fisheye_png(seed=1))
    plain = png_bytes(fisheye_frame(seed=2)[1])  # the whole scene: no dark border at all
    sources = [send(server, "pole-8", plain)["metrics"]["fov_source"] for _ in range(12)]
    # the cached circle serves until the redetection (every 3rd frame); then no border, and no cache, every frame
    assert sources == ["detected"] * 2 + ["fallback"] * 10, sources
    record = health(server, "pole-8")
    assert record["fisheye"] is False and record["fov_sources"]["fallback"] == 10 and record["fallback_rate"] > 0.5
    listing = httpx.get(server.url + "/v1/cameras", params={"only": "not_fisheye"}, timeout=10).json()
    assert [camera["camera_id"] for camera in listing["cameras"]] == ["pole-8"]
    assert metric(server.url, "fishdreamer_cameras_falling_back") == 1
    # refused with require_fov, the frame still counts against the camera
    refused = httpx.post(
        server.url + "/complete",
        files={"image": ("frame.png", plain, "image/png")},
        data={"camera_id": "pole-8", "require_fov": "true"},
        timeout=60,
    )
    assert refused.status_code == 422
    assert health(server, "pole-8")["fov_sources"]["fallback"] == 11


def test_a_given_circle_that_moves_is_drift(server):
    for cx in (48, 48, 48, 56):
        send(server, "given-1", fisheye_png(seed=3), cx=str(cx), cy="40", r="34")
    record = health(server, "given-1")
    assert record["fov_sources"]["given"] == 4 and record["drifted"] and record["drift_px"] == pytest.approx(8)


def test_camera_health_over_grpc(server):
    with grpc.insecure_channel(server.grpc_address) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        stub.Complete(pb.CompleteRequest(image=fisheye_png(seed=4), camera_id="grpc-cam"), timeout=60)
        answer = stub.GetCameraHealth(pb.GetCameraHealthRequest(camera_id="grpc-cam"), timeout=10)
        assert [c.camera_id for c in answer.cameras] == ["grpc-cam"] and answer.cameras[0].frames == 1
        assert answer.cameras[0].fov_detected == 1 and answer.cameras[0].HasField("fov_circle")
        assert answer.max_cameras == 50 and answer.tracked >= 1
        recent = stub.GetCameraHealth(pb.GetCameraHealthRequest(limit=1), timeout=10)
        assert [c.camera_id for c in recent.cameras] == ["grpc-cam"]
        with pytest.raises(grpc.RpcError) as unknown:
            stub.GetCameraHealth(pb.GetCameraHealthRequest(camera_id="never-seen"), timeout=10)
        assert unknown.value.code() == grpc.StatusCode.NOT_FOUND and "never-seen" in unknown.value.details()
        with pytest.raises(grpc.RpcError) as bad:
            stub.GetCameraHealth(pb.GetCameraHealthRequest(only="sideways"), timeout=10)
        assert bad.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_v2_frames_name_their_camera_in_a_parameter(server):
    image = base64.b64encode(fisheye_png(seed=5)).decode()
    document = {
        "parameters": {"camera_id": "v2-cam"},
        "inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": [image]}],
    }
    response = httpx.post(server.url + "/v2/models/fishdreamer/infer", content=json.dumps(document), timeout=60)
    assert response.status_code == 200, response.text
    assert health(server, "v2-cam")["frames"] == 1
    document["parameters"]["camera_id"] = 7
    refused = httpx.post(server.url + "/v2/models/fishdreamer/infer", content=json.dumps(document), timeout=60)
    assert refused.status_code == 400 and "camera_id" in refused.text


@pytest.mark.parametrize(
    ("path", "status"),
    [("/v1/cameras/never-seen", 404), ("/v1/cameras?limit=0", 422), ("/v1/cameras?only=sideways", 422)],
)
def test_bad_camera_queries_get_a_4xx_with_a_message(server, path, status):
    response = httpx.get(server.url + path, timeout=10)
    assert response.status_code == status and response.json()["detail"], response.text


def test_metrics_carry_no_camera_label_and_the_python_collectors(server):
    text = httpx.get(server.url + "/metrics", timeout=10).text
    assert "camera_id=" not in text and "pole-7" not in text  # cardinality: a fleet's ids never become series
    for family in ("process_resident_memory_bytes", "process_open_fds", "python_info", "python_gc_collections_total"):
        assert f"\n{family}" in text, family
