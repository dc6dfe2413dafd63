"""KServe v2 (Open Inference Protocol) against a real ``fishdreamer serve``, with the real tritonclient.

tritonclient.http and tritonclient.grpc run health, metadata, config and inference (binary and JSON
tensors, batch 1 and 3); every output equals what ``POST /complete`` returns for the same frame.
Bad input is refused before any batch runs, with the protocol's status and a message.
"""

from __future__ import annotations

import base64
import json

import grpc
import httpx
import numpy as np
import pytest

from service.core.frame_metrics import flat_metrics, metric_names
from tests.service_support import (
    SHARED_MAX_BATCH_SIZE,
    decode_png,
    fisheye_png,
    metric,
)

httpclient = pytest.importorskip("tritonclient.http")
grpcclient = pytest.importorskip("tritonclient.grpc")
from tritonclient.utils import InferenceServerException  # noqa: E402

MODEL = "fishdreamer"
PNG_OUTPUTS = {
    "COMPLETED_IMAGE": "completed_image_png",
    "LABEL": "label_png",
    "LABEL_COLOR": "label_color_png",
    "CONFIDENCE": "confidence_png",
}
TRANSPORTS = ["http", "grpc"]


@pytest.fixture(scope="module")
def server(shared_server):
    return shared_server


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=60) as client:
        yield client


@pytest.fixture(scope="module")
def clients(server):
    http_client = httpclient.InferenceServerClient(server.url.removeprefix("http://"), network_timeout=60)
    grpc_client = grpcclient.InferenceServerClient(server.grpc_address)
    yield {"http": http_client, "grpc": grpc_client}
    http_client.close()
    grpc_client.close()


def _module(transport: str):
    return httpclient if transport == "http" else grpcclient


def infer(
    clients,
    transport: str,
    images: list[bytes],
    *,
    binary: bool = True,
    outputs: list[str] | None = None,
    fov: np.ndarray | None = None,
    parameters: dict | None = None,
    model: str = MODEL,
    version: str = "",
):
    module = _module(transport)
    image = module.InferInput("IMAGE", [len(images)], "BYTES")
    if binary:
        image.set_data_from_numpy(np.array(images, dtype=np.object_))
    else:  # a JSON BYTES element is text: the image goes as its base64
        image.set_data_from_numpy(np.array([base64.b64encode(i) for i in images], dtype=np.object_), binary_data=False)
    inputs = [image]
    if fov is not None:
        circle = module.InferInput("FOV_CIRCLE", list(fov.shape), "FP32")
        if transport == "http":
            circle.set_data_from_numpy(fov.astype(np.float32), binary_data=binary)
        else:
            circle.set_data_from_numpy(fov.astype(np.float32))
        inputs.append(circle)
    requested = None
    if outputs is not None:
        requested = [
            module.InferRequestedOutput(name, binary_data=binary)
            if transport == "http"
            else module.InferRequestedOutput(name)
            for name in outputs
        ]
    timeout = {"client_timeout": 60} if transport == "grpc" else {}  # HTTP: the client's network_timeout
    return clients[transport].infer(
        model, inputs, model_version=version, outputs=requested, parameters=parameters, **timeout
    )


def output_bytes(result, name: str, binary: bool) -> list[bytes]:
    values = result.as_numpy(name).reshape(-1)
    return [bytes(v) if binary else base64.b64decode(v) for v in values]


def response_parameters(result, transport: str) -> dict:
    if transport == "http":
        return result.get_response()["parameters"]
    return {k: v.string_param for k, v in result.get_response().parameters.items()}


def complete(http, image: bytes, **params) -> dict:
    response = http.post(
        "/complete",
        content=image,
        headers={"content-type": "image/png"},
        params={"include_confidence": "true", **params},
    )
    assert response.status_code == 200, response.text
    return response.json()


# --- health, metadata, config --------------------------------------------------------------------
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_health_and_server_metadata(clients, transport):
    client = clients[transport]
    assert client.is_server_live() and client.is_server_ready()
    assert client.is_model_ready(MODEL) and client.is_model_ready(MODEL, "1")
    metadata = client.get_server_metadata(**({"as_json": True} if transport == "grpc" else {}))
    assert metadata["name"] == "fishdreamer" and "binary_tensor_data" in metadata["extensions"]


def test_unknown_models_are_not_ready(clients):
    assert not clients["http"].is_model_ready("nope") and not clients["http"].is_model_ready(MODEL, "7")
    with pytest.raises(InferenceServerException) as raised:
        clients["grpc"].is_model_ready("nope")
    assert "NOT_FOUND" in raised.value.status() and "unknown model 'nope'" in raised.value.message()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_model_metadata_names_the_contract(clients, transport):
    kwargs = {"as_json": True} if transport == "grpc" else {}
    metadata = clients[transport].get_model_metadata(MODEL, **kwargs)
    assert metadata["name"] == MODEL and metadata["versions"] == ["1"]
    inputs = {t["name"]: (t["datatype"], [int(d) for d in t["shape"]]) for t in metadata["inputs"]}
    assert inputs == {"IMAGE": ("BYTES", [-1]), "FOV_CIRCLE": ("FP32", [-1, 3])}
    assert [t["name"] for t in metadata["outputs"]] == [*PNG_OUTPUTS, "SOURCE"]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_model_config_reports_the_served_batching(clients, transport, http):
    config = clients[transport].get_model_config(MODEL, **({"as_json": True} if transport == "grpc" else {}))
    config = config.get("config", config)  # gRPC wraps it in ModelConfigResponse
    served = http.get("/v1/model").json()["batching"]
    assert int(config["max_batch_size"]) == served["max_batch_size"] == SHARED_MAX_BATCH_SIZE
    assert int(config["dynamic_batching"]["max_queue_delay_microseconds"]) == served["max_batch_delay_ms"] * 1000
    assert [i["name"] for i in config["input"]] == ["IMAGE", "FOV_CIRCLE"] and config["input"][1]["optional"]
    assert config["parameters"]["variant"]["string_value"] == "fishdreamer-compact"


# --- inference equals POST /complete -------------------------------------------------------------
CASES = [
    ("http", True, 1),
    ("http", True, 3),
    ("http", False, 1),
    ("http", False, 3),
    ("grpc", True, 1),
    ("grpc", True, 3),
]


@pytest.mark.parametrize(
    "transport,binary,batch", CASES, ids=[f"{t}-{'binary' if b else 'json'}-{n}" for t, b, n in CASES]
)
def test_inference_equals_post_complete_for_the_same_frames(clients, http, transport, binary, batch):
    images = [fisheye_png((72, 64), seed=1400 + batch * 10 + i) for i in range(batch)]
    # Binary: no outputs named (the defaults, all four with include_confidence); JSON: each named, binary_data false.
    outputs = None if binary else list(PNG_OUTPUTS)
    result = infer(clients, transport, images, binary=binary, outputs=outputs, parameters={"include_confidence": True})
    frames = json.loads(response_parameters(result, transport)["frames"])
    assert len(frames) == batch
    for index, image in enumerate(images):
        expected = complete(http, image)
        for name, key in PNG_OUTPUTS.items():
            served = decode_png(output_bytes(result, name, binary)[index])
            np.testing.assert_array_equal(served, decode_png(base64.b64decode(expected[key])), err_msg=name)
        frame = frames[index]
        assert (frame["width"], frame["height"]) == (72, 64) and frame["fov_circle"] == expected["fov_circle"]
        assert frame["metrics"]["class_fractions"] == expected["metrics"]["class_fractions"]
        # float32 sums over a batch of 3 vs 1 may differ in the last bits; the PNGs above are exact
        assert frame["metrics"]["mean_confidence"] == pytest.approx(expected["metrics"]["mean_confidence"], rel=1e-5)
    if batch > 1:  # the elements entered the shared batcher as frames of one batch
        assert max(f["metrics"]["batch_size"] for f in frames) > 1


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_v2_exposes_the_same_metric_names_as_http_and_grpc(clients, transport):
    result = infer(clients, transport, [fisheye_png((64, 56), seed=1450)])
    frame = json.loads(response_parameters(result, transport)["frames"])[0]
    assert set(flat_metrics(frame["metrics"])) == metric_names()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_requested_outputs_only_and_the_fov_circle_input(clients, transport):
    images = [fisheye_png((64, 64), seed=1460 + i) for i in range(2)]
    result = infer(clients, transport, images, outputs=["LABEL"], fov=np.array([32, 32, 27], np.float32))
    response = result.get_response()
    names = [o["name"] for o in response["outputs"]] if transport == "http" else [o.name for o in response.outputs]
    assert names == ["LABEL"]
    frames = json.loads(response_parameters(result, transport)["frames"])
    assert [f["fov_circle"] for f in frames] == [{"cx": 32.0, "cy": 32.0, "r": 27.0}] * 2
    assert decode_png(output_bytes(result, "LABEL", True)[1]).shape == (64, 64)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_the_source_map_is_an_opt_in_output_equal_to_post_completes(clients, http, transport):
    """Per pixel what was observed, what the model painted, what the fill painted: as POST /complete says it,
    as PNG and as raw UINT8, and its fractions are the frame's metrics."""
    image = fisheye_png((96, 64), seed=1490)  # wider than its circle: the side bands beyond the canvas are fill

    def names(result) -> list[str]:
        response = result.get_response()
        return [o["name"] for o in response["outputs"]] if transport == "http" else [o.name for o in response.outputs]

    assert "SOURCE" not in names(infer(clients, transport, [image]))  # not asked for: not computed into the answer
    result = infer(clients, transport, [image], parameters={"include_source": True})
    assert names(result)[-1] == "SOURCE"
    sources = decode_png(output_bytes(result, "SOURCE", True)[0])
    expected = complete(http, image, include_source="true")
    np.testing.assert_array_equal(sources, decode_png(base64.b64decode(expected["source_png"])))
    assert set(np.unique(sources)) == {0, 1, 2}
    fractions = json.loads(response_parameters(result, transport)["frames"])[0]["metrics"]["source_fractions"]
    for value, key in enumerate(("observed", "model", "fill")):
        assert fractions[key] == pytest.approx(float((sources == value).mean()), abs=1e-9), key
    raw = infer(clients, transport, [image], outputs=["SOURCE"], parameters={"format": "raw"})
    assert raw.as_numpy("SOURCE").dtype == np.uint8
    np.testing.assert_array_equal(raw.as_numpy("SOURCE")[0], sources)


def test_raw_uint8_outputs_by_output_parameter(http, server):
    """format=raw: UINT8 [N, H, W(, 3)] tensors, the same pixels as the PNGs."""
    images = [fisheye_png((64, 56), seed=1470 + i) for i in range(2)]
    request = {
        "inputs": [
            {"name": "IMAGE", "datatype": "BYTES", "shape": [2], "data": [base64.b64encode(i).decode() for i in images]}
        ],
        "outputs": [
            {"name": "COMPLETED_IMAGE", "parameters": {"format": "raw"}},
            {"name": "LABEL", "parameters": {"format": "raw", "binary_data": True}},
        ],
    }
    response = http.post(f"/v2/models/{MODEL}/infer", content=json.dumps(request))
    assert response.status_code == 200, response.text
    header_length = int(response.headers["inference-header-content-length"])
    body = json.loads(response.content[:header_length])
    completed, label = body["outputs"]
    assert (completed["datatype"], completed["shape"]) == ("UINT8", [2, 56, 64, 3])
    assert (label["datatype"], label["shape"]) == ("UINT8", [2, 56, 64])
    completed_pixels = np.array(completed["data"], np.uint8).reshape(completed["shape"])
    label_pixels = np.frombuffer(response.content[header_length:], np.uint8).reshape(label["shape"])
    for index, image in enumerate(images):
        expected = complete(http, image)
        expected_completed = decode_png(base64.b64decode(expected["completed_image_png"]))
        np.testing.assert_array_equal(completed_pixels[index], expected_completed)
        np.testing.assert_array_equal(label_pixels[index], decode_png(base64.b64decode(expected["label_png"])))


def test_raw_outputs_over_grpc(server, http):
    from fishdreamer_client.grpc_gen import grpc_service_pb2 as pb
    from fishdreamer_client.grpc_gen import grpc_service_pb2_grpc as pb_grpc

    image = fisheye_png((64, 56), seed=1480)
    request = pb.ModelInferRequest(model_name=MODEL, raw_input_contents=[len(image).to_bytes(4, "little") + image])
    request.inputs.add(name="IMAGE", datatype="BYTES", shape=[1, 1])
    request.outputs.add(name="CONFIDENCE").parameters["format"].string_param = "raw"
    request.parameters["include_confidence"].bool_param = True
    with grpc.insecure_channel(server.grpc_address) as channel:
        reply = pb_grpc.GRPCInferenceServiceStub(channel).ModelInfer(request, timeout=60)
    assert (reply.outputs[0].datatype, list(reply.outputs[0].shape)) == ("UINT8", [1, 56, 64])
    confidence = np.frombuffer(reply.raw_output_contents[0], np.uint8).reshape(56, 64)
    expected = complete(http, image)
    np.testing.assert_array_equal(confidence, decode_png(base64.b64decode(expected["confidence_png"])))


# --- bad input -----------------------------------------------------------------------------------
def _huge_header_png() -> bytes:
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 20000, 20000, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


GOOD = fisheye_png((64, 56), seed=1490)


def _wrong_datatype(module):
    tensor = module.InferInput("IMAGE", [1], "FP32")
    tensor.set_data_from_numpy(np.zeros(1, np.float32))
    return [tensor]


def _bytes_input(module, name: str, shape: list[int], elements: list[bytes]):
    tensor = module.InferInput(name, shape, "BYTES")
    tensor.set_data_from_numpy(np.array(elements, dtype=np.object_).reshape(shape))
    return [tensor]


def _fov_only(module):
    tensor = module.InferInput("FOV_CIRCLE", [3], "FP32")
    tensor.set_data_from_numpy(np.array([1, 2, 3], np.float32))
    return [tensor]


def _bad_fov(module, circle):
    tensor = module.InferInput("FOV_CIRCLE", [len(circle)], "FP32")
    tensor.set_data_from_numpy(np.array(circle, np.float32))
    return [*_bytes_input(module, "IMAGE", [1], [GOOD]), tensor]


# case → (inputs builder, requested outputs, model, version, HTTP status, gRPC status, message)
BAD = {
    "wrong datatype": (_wrong_datatype, None, MODEL, "", 400, "INVALID_ARGUMENT", "must be BYTES"),
    "wrong shape": (
        lambda m: _bytes_input(m, "IMAGE", [1, 2], [GOOD, GOOD]),
        None,
        MODEL,
        "",
        400,
        "INVALID_ARGUMENT",
        "[N] or [N, 1]",
    ),
    "unknown input": (
        lambda m: _bytes_input(m, "PICTURE", [1], [GOOD]),
        None,
        MODEL,
        "",
        400,
        "INVALID_ARGUMENT",
        "unknown input 'PICTURE'",
    ),
    "missing input": (_fov_only, None, MODEL, "", 400, "INVALID_ARGUMENT", "missing input IMAGE"),
    "unknown output": (
        lambda m: _bytes_input(m, "IMAGE", [1], [GOOD]),
        ["DEPTH"],
        MODEL,
        "",
        400,
        "INVALID_ARGUMENT",
        "unknown output 'DEPTH'",
    ),
    "undecodable bytes": (
        lambda m: _bytes_input(m, "IMAGE", [1], [b"this is not an image"]),
        None,
        MODEL,
        "",
        400,
        "INVALID_ARGUMENT",
        "not a recognised image",
    ),
    "oversized image": (
        lambda m: _bytes_input(m, "IMAGE", [1], [_huge_header_png()]),
        None,
        MODEL,
        "",
        400,
        "INVALID_ARGUMENT",
        "limit",
    ),
    "batch over max_batch_size": (
        lambda m: _bytes_input(m, "IMAGE", [SHARED_MAX_BATCH_SIZE + 1], [GOOD] * (SHARED_MAX_BATCH_SIZE + 1)),
        None,
        MODEL,
        "",
        400,
        "INVALID_ARGUMENT",
        "max_batch_size",
    ),
    "fov circle of 2 values": (lambda m: _bad_fov(m, [1, 2]), None, MODEL, "", 400, "INVALID_ARGUMENT", "[3]"),
    "fov circle radius 0": (lambda m: _bad_fov(m, [30, 30, 0]), None, MODEL, "", 400, "INVALID_ARGUMENT", "positive"),
    "unknown model": (
        lambda m: _bytes_input(m, "IMAGE", [1], [GOOD]),
        None,
        "nope",
        "",
        404,
        "NOT_FOUND",
        "unknown model 'nope'",
    ),
    "unknown version": (
        lambda m: _bytes_input(m, "IMAGE", [1], [GOOD]),
        None,
        MODEL,
        "7",
        404,
        "NOT_FOUND",
        "unknown version '7'",
    ),
}


@pytest.mark.parametrize("transport", TRANSPORTS)
@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_refused_with_the_protocol_status_before_any_batch(clients, server, transport, case):
    build, outputs, model, version, http_status, grpc_status, message = BAD[case]
    module = _module(transport)
    requested = None if outputs is None else [module.InferRequestedOutput(name) for name in outputs]
    batches_before = metric(server.url, "fishdreamer_batch_size_count")
    with pytest.raises(InferenceServerException) as raised:
        clients[transport].infer(model, build(module), model_version=version, outputs=requested)
    expected_status = str(http_status) if transport == "http" else f"StatusCode.{grpc_status}"
    assert raised.value.status() == expected_status, raised.value
    assert message.lower() in raised.value.message().lower(), raised.value.message()
    assert metric(server.url, "fishdreamer_batch_size_count") == batches_before  # refused before the model


RAW_BAD = {
    "elements fewer than the shape": (
        {"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [5], "data": [base64.b64encode(GOOD).decode()]}]},
        None,
        "needs 5",
    ),
    "JSON image not base64": (
        {"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": ["%%% not base64"]}]},
        None,
        "base64",
    ),
    "binary size past the body": (
        {"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "parameters": {"binary_data_size": 99999}}]},
        b"\0" * 8,
        "binary_data_size",
    ),
    "binary bytes nobody claims": (
        {"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": [base64.b64encode(GOOD).decode()]}]},
        b"\0" * 8,
        "belong to no input",
    ),
    "not JSON": (None, b"{nope", "not valid"),
    "include_confidence not a bool": (
        {
            "parameters": {"include_confidence": "yes"},
            "inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": [base64.b64encode(GOOD).decode()]}],
        },
        None,
        "bool",
    ),
}


@pytest.mark.parametrize("case", list(RAW_BAD))
def test_malformed_rest_bodies_are_400_with_an_error_message(http, case):
    document, tail, message = RAW_BAD[case]
    head = json.dumps(document).encode() if document is not None else b""
    headers = {"inference-header-content-length": str(len(head))} if tail is not None else {}
    body = head + (tail or b"") if document is not None else tail
    response = http.post(f"/v2/models/{MODEL}/infer", content=body, headers=headers)
    assert response.status_code == 400, response.text
    assert set(response.json()) == {"error"} and message in response.json()["error"]


def test_unknown_model_metadata_is_404_with_an_error(http):
    for path in ("/v2/models/nope", "/v2/models/nope/config", f"/v2/models/{MODEL}/versions/9"):
        response = http.get(path)
        assert response.status_code == 404 and "unknown" in response.json()["error"], path


def test_v2_requests_are_counted_and_the_server_still_serves(http, server):
    exposition = http.get("/metrics").text
    assert 'route="POST /v2/models/{name}/infer",status="200"' in exposition
    assert 'route="POST /v2/models/{name}/infer",status="400"' in exposition
    assert 'route="/inference.GRPCInferenceService/ModelInfer",status="OK"' in exposition
    assert complete(http, GOOD)["width"] == 64


def test_grpc_typed_contents_work_like_raw_contents(server, http):
    """Clients that fill InferTensorContents (bytes_contents, fp32_contents) instead of raw_input_contents."""
    from fishdreamer_client.grpc_gen import grpc_service_pb2 as pb
    from fishdreamer_client.grpc_gen import grpc_service_pb2_grpc as pb_grpc

    image = fisheye_png((64, 64), seed=1495)
    request = pb.ModelInferRequest(model_name=MODEL, model_version="1", id="typed-1")
    request.inputs.add(name="IMAGE", datatype="BYTES", shape=[1]).contents.bytes_contents.append(image)
    request.inputs.add(name="FOV_CIRCLE", datatype="FP32", shape=[1, 3]).contents.fp32_contents.extend([32, 32, 27])
    request.outputs.add(name="COMPLETED_IMAGE")
    with grpc.insecure_channel(server.grpc_address) as channel:
        reply = pb_grpc.GRPCInferenceServiceStub(channel).ModelInfer(request, timeout=60)
    assert reply.id == "typed-1" and [o.name for o in reply.outputs] == ["COMPLETED_IMAGE"]
    (length,) = np.frombuffer(reply.raw_output_contents[0][:4], "<u4")
    served = decode_png(reply.raw_output_contents[0][4 : 4 + length])
    expected = complete(http, image, cx=32, cy=32, r=27)
    np.testing.assert_array_equal(served, decode_png(base64.b64decode(expected["completed_image_png"])))


def test_raw_as_a_request_parameter_for_clients_without_output_parameters(http, server):
    """tritonclient's InferRequestedOutput takes no parameters: the request parameter format=raw reaches it."""
    import tritonclient.http as httpclient

    image = fisheye_png((64, 56), seed=1475)
    client = httpclient.InferenceServerClient(server.url.split("://", 1)[1])
    image_input = httpclient.InferInput("IMAGE", [1], "BYTES")
    image_input.set_data_from_numpy(np.array([image], dtype=np.object_))
    result = client.infer(
        MODEL,
        [image_input],
        outputs=[httpclient.InferRequestedOutput("LABEL", binary_data=True)],
        parameters={"format": "raw"},
    )
    label = result.as_numpy("LABEL")
    assert label.dtype == np.uint8 and label.shape == (1, 56, 64)
    np.testing.assert_array_equal(label[0], decode_png(base64.b64decode(complete(http, image)["label_png"])))
    refused = http.post(
        f"/v2/models/{MODEL}/infer",
        content=json.dumps(
            {
                "inputs": [
                    {"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": [base64.b64encode(image).decode()]}
                ],
                "parameters": {"format": "jpeg"},
            }
        ),
    )
    assert refused.status_code == 400 and "request parameter format='jpeg'" in refused.text


# --- an input's name and datatype are checked before its data; the data's framing before use --------------
_IMAGE_JSON = {"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": [base64.b64encode(GOOD).decode()]}
HEADER_BAD = {
    "IMAGE as FP32 with base64 data": (
        [{"name": "IMAGE", "datatype": "FP32", "shape": [1], "data": [base64.b64encode(GOOD).decode()]}],
        None,
        "input IMAGE must be BYTES (one encoded image per batch element), not FP32",
    ),
    "IMAGE as UINT8 with base64 data": (
        [{"name": "IMAGE", "datatype": "UINT8", "shape": [1], "data": [base64.b64encode(GOOD).decode()]}],
        None,
        "input IMAGE must be BYTES (one encoded image per batch element), not UINT8",
    ),
    "FOV_CIRCLE as BYTES": (
        [_IMAGE_JSON, {"name": "FOV_CIRCLE", "datatype": "BYTES", "shape": [3], "data": ["a", "b", "c"]}],
        None,
        "input FOV_CIRCLE must be FP32 (cx, cy, r in pixels), not BYTES",
    ),
    "a later input's datatype before an earlier input's data": (
        [
            {"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": ["%%% not base64"]},
            {"name": "FOV_CIRCLE", "datatype": "FP64", "shape": [3], "data": [1, 2, 3]},
        ],
        None,
        "input FOV_CIRCLE must be FP32",
    ),
    "unknown input with non-base64 data": (
        [{"name": "X", "datatype": "BYTES", "shape": [1], "data": ["%%% not base64"]}],
        None,
        "unknown input 'X'; the inputs are IMAGE and FOV_CIRCLE",
    ),
    "unknown input with non-numeric data": (
        [{"name": "X", "datatype": "FP32", "shape": [1], "data": ["zz"]}],
        None,
        "unknown input 'X'; the inputs are IMAGE and FOV_CIRCLE",
    ),
    "negative binary_data_size": (
        [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "parameters": {"binary_data_size": -5}}],
        b"\0" * 8,
        "input IMAGE: parameter binary_data_size must be a non-negative integer",
    ),
    "binary_data_size as a string": (
        [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "parameters": {"binary_data_size": "8"}}],
        b"\0" * 8,
        "input IMAGE: parameter binary_data_size must be a non-negative integer",
    ),
    "binary_data_size as a bool": (
        [{"name": "IMAGE", "datatype": "BYTES", "shape": [1], "parameters": {"binary_data_size": True}}],
        b"\0" * 8,
        "input IMAGE: parameter binary_data_size must be a non-negative integer",
    ),
}


@pytest.mark.parametrize("case", list(HEADER_BAD))
def test_rest_names_datatypes_and_binary_sizes_are_checked_before_any_data(http, case):
    inputs, tail, message = HEADER_BAD[case]
    head = json.dumps({"inputs": inputs}).encode()
    headers = {"inference-header-content-length": str(len(head))} if tail is not None else {}
    response = http.post(f"/v2/models/{MODEL}/infer", content=head + (tail or b""), headers=headers)
    assert response.status_code == 400, response.text
    assert set(response.json()) == {"error"} and message in response.json()["error"], response.json()["error"]


def _grpc_infer(server, request):
    from fishdreamer_client.grpc_gen import grpc_service_pb2_grpc as pb_grpc

    with grpc.insecure_channel(server.grpc_address) as channel:
        return pb_grpc.GRPCInferenceServiceStub(channel).ModelInfer(request, timeout=60)


def _grpc_refusal(server, request) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.RpcError) as raised:
        _grpc_infer(server, request)
    return raised.value.code(), raised.value.details()


def test_grpc_names_and_datatypes_are_checked_before_any_data(server):
    from fishdreamer_client.grpc_gen import grpc_service_pb2 as pb

    framed = len(GOOD).to_bytes(4, "little") + GOOD
    mistyped = pb.ModelInferRequest(model_name=MODEL, raw_input_contents=[framed])
    mistyped.inputs.add(name="IMAGE", datatype="FP32", shape=[1])  # raw bytes of the wrong length for FP32 [1]
    code, details = _grpc_refusal(server, mistyped)
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    assert details == "input IMAGE must be BYTES (one encoded image per batch element), not FP32"
    unknown = pb.ModelInferRequest(model_name=MODEL, raw_input_contents=[b"\x01"])  # not BYTES framing either
    unknown.inputs.add(name="X", datatype="BYTES", shape=[1])
    code, details = _grpc_refusal(server, unknown)
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    assert details == "unknown input 'X'; the inputs are IMAGE and FOV_CIRCLE"


def test_grpc_contents_and_raw_input_contents_for_one_input_are_refused(server):
    """The protocol: raw_input_contents replaces contents, and giving both is an error (not one silently picked)."""
    from fishdreamer_client.grpc_gen import grpc_service_pb2 as pb

    framed = len(GOOD).to_bytes(4, "little") + GOOD
    request = pb.ModelInferRequest(model_name=MODEL, raw_input_contents=[framed])
    request.inputs.add(name="IMAGE", datatype="BYTES", shape=[1]).contents.bytes_contents.append(GOOD)
    code, details = _grpc_refusal(server, request)
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    assert "contents.bytes_contents and raw_input_contents" in details and "send them in one" in details
    del request.inputs[0].contents.bytes_contents[:]  # either alone is served
    assert _grpc_infer(server, request).outputs[0].name == "COMPLETED_IMAGE"


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_unknown_request_parameters_are_ignored_as_triton_does(clients, http, transport):
    """Triton's parameters extension: request parameters are free-form (gateways and clients add their own);
    ours are read, the rest ignored, including the reserved ones tritonclient sets itself."""
    result = infer(
        clients, transport, [GOOD], parameters={"my_gateway_tag": "abc", "include_confidnce": True}, outputs=["LABEL"]
    )
    assert result.as_numpy("LABEL").shape == (1,)
    document = {
        "parameters": {
            "binary_data_output": False,
            "sequence_id": 7,
            "sequence_start": True,
            "priority": 1,
            "timeout": 60_000_000,
            "triton_enable_empty_final_response": False,
            "shared_memory_region": "none",
            "something_else": [1, {"a": 2}],
        },
        "inputs": [_IMAGE_JSON],
        "outputs": [{"name": "LABEL", "parameters": {"binary_data": False, "classification": 0}}],
    }
    response = http.post(f"/v2/models/{MODEL}/infer", content=json.dumps(document))
    assert response.status_code == 200, response.text
    assert [o["name"] for o in response.json()["outputs"]] == ["LABEL"]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_bad_element_of_a_batch_is_named_in_the_refusal(clients, transport):
    module = _module(transport)
    batch = _bytes_input(module, "IMAGE", [3], [GOOD, GOOD, b"this is not an image"])
    with pytest.raises(InferenceServerException) as raised:
        clients[transport].infer(MODEL, batch)
    expected_status = "400" if transport == "http" else "StatusCode.INVALID_ARGUMENT"
    assert raised.value.status() == expected_status, raised.value
    assert "element 2: data is not a recognised image" in raised.value.message(), raised.value.message()
