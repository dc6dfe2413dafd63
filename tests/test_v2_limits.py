"""The API key and max_queue apply to KServe v2 exactly as to our own routes (real server, real tritonclient)."""

from __future__ import annotations

import grpc
import httpx
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from tests.service_support import fisheye_png, start_server

httpclient = pytest.importorskip("tritonclient.http")
grpcclient = pytest.importorskip("tritonclient.grpc")
from tritonclient.utils import InferenceServerException  # noqa: E402

API_KEY = "v2-key-0123456789"
MAX_QUEUE = 2
MODEL = "fishdreamer"


@pytest.fixture(scope="module")
def server(compact_weights):
    process = start_server(
        compact_weights, max_batch_size=4, max_batch_delay_ms=20, max_queue=MAX_QUEUE, api_key=API_KEY
    )
    yield process
    assert process.terminate() == 0, process.log()


def _images(module, count: int, seed: int):
    tensor = module.InferInput("IMAGE", [count], "BYTES")
    tensor.set_data_from_numpy(np.array([fisheye_png((64, 56), seed=seed + i) for i in range(count)], np.object_))
    return [tensor]


def test_rest_v2_needs_the_key_except_its_probes(server):
    for path in ("/v2", f"/v2/models/{MODEL}", f"/v2/models/{MODEL}/config", f"/v2/models/{MODEL}/ready"):
        refused = httpx.get(server.url + path, timeout=10)
        assert refused.status_code == 401 and "API key" in refused.json()["detail"], path
    infer = httpx.post(f"{server.url}/v2/models/{MODEL}/infer", content=b"{}", timeout=10)
    assert infer.status_code == 401
    for probe in ("/v2/health/live", "/v2/health/ready"):
        assert httpx.get(server.url + probe, timeout=10).status_code == 200, probe
    client = httpclient.InferenceServerClient(server.url.removeprefix("http://"), network_timeout=60)
    with pytest.raises(InferenceServerException) as raised:
        client.infer(MODEL, _images(httpclient, 1, 1700))
    assert raised.value.status() == "401"
    result = client.infer(MODEL, _images(httpclient, 1, 1700), headers={"x-api-key": API_KEY})
    assert result.as_numpy("COMPLETED_IMAGE")[0][:4] == b"\x89PNG"
    assert client.get_model_config(MODEL, headers={"x-api-key": API_KEY})["max_batch_size"] == 4


GRPC_METHODS = {
    "ServerLive": lambda c, h: c.is_server_live(headers=h),
    "ServerReady": lambda c, h: c.is_server_ready(headers=h),
    "ModelReady": lambda c, h: c.is_model_ready(MODEL, headers=h),
    "ServerMetadata": lambda c, h: c.get_server_metadata(headers=h),
    "ModelMetadata": lambda c, h: c.get_model_metadata(MODEL, headers=h),
    "ModelConfig": lambda c, h: c.get_model_config(MODEL, headers=h),
    "ModelInfer": lambda c, h: c.infer(MODEL, _images(grpcclient, 1, 1710), headers=h, client_timeout=60),
}


@pytest.mark.parametrize("method", list(GRPC_METHODS))
def test_every_grpc_v2_method_needs_the_key(server, method):
    client = grpcclient.InferenceServerClient(server.grpc_address)
    for headers in (None, {"authorization": "Bearer wrong"}):
        with pytest.raises(InferenceServerException) as raised:
            GRPC_METHODS[method](client, headers)
        assert raised.value.status() == "StatusCode.UNAUTHENTICATED", (method, headers)
    assert GRPC_METHODS[method](client, {"authorization": f"Bearer {API_KEY}"})


def test_health_and_reflection_stay_open_and_reflection_lists_both_apis(server):
    with grpc.insecure_channel(server.grpc_address) as channel:
        for service in ("", "inference.GRPCInferenceService", "fishdreamer.v1.FishDreamer"):
            reply = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(service=service), timeout=10
            )
            assert reply.status == health_pb2.HealthCheckResponse.SERVING, service
        stub = reflection_pb2_grpc.ServerReflectionStub(channel)
        requests = [
            reflection_pb2.ServerReflectionRequest(list_services=""),
            reflection_pb2.ServerReflectionRequest(file_containing_symbol="inference.ModelInferRequest"),
        ]
        listed, described = list(stub.ServerReflectionInfo(iter(requests), timeout=10))
    names = {s.name for s in listed.list_services_response.service}
    assert {"fishdreamer.v1.FishDreamer", "inference.GRPCInferenceService", "grpc.health.v1.Health"} <= names
    assert described.file_descriptor_response.file_descriptor_proto, described


@pytest.mark.parametrize("transport", ["http", "grpc"])
def test_a_batch_holds_one_queue_slot_per_element(server, transport):
    """max_queue bounds frames held: 3 elements need 3 of the 2 slots and are refused before decoding."""
    module = httpclient if transport == "http" else grpcclient
    if transport == "http":
        client = httpclient.InferenceServerClient(server.url.removeprefix("http://"), network_timeout=60)
        headers = {"x-api-key": API_KEY}
    else:
        client = grpcclient.InferenceServerClient(server.grpc_address)
        headers = {"authorization": f"Bearer {API_KEY}"}
    with pytest.raises(InferenceServerException) as raised:
        client.infer(MODEL, _images(module, MAX_QUEUE + 1, 1720), headers=headers)
    assert raised.value.status() == ("429" if transport == "http" else "StatusCode.RESOURCE_EXHAUSTED")
    assert "queue is full" in raised.value.message()
    result = client.infer(MODEL, _images(module, MAX_QUEUE, 1720), headers=headers)
    assert result.as_numpy("LABEL").shape == (MAX_QUEUE,)
