"""One contract behind every front end: error vocabulary, request ids, metric names, /complete options.

Against a real ``fishdreamer serve`` with real clients (httpx, grpc stubs); the tables and the
core's imports are checked directly.
"""

from __future__ import annotations

import ast
import base64

import grpc
import httpx
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

from service.core.errors import ErrorCode
from service.core.frame_metrics import flat_metrics, metric_names
from service.core.serving import REQUEST_ID_PATTERN, sanitized_request_id
from service.grpc.server import CLIENT_OPTIONS, GRPC_STATUS
from service.http.handling import HTTP_STATUS
from service.http.v2 import V2_HTTP_STATUS
from tests.service_support import REPO, fisheye_png

PNG = {"content-type": "image/png"}


@pytest.fixture(scope="module")
def server(shared_server):
    return shared_server


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=60) as client:
        yield client


@pytest.fixture(scope="module")
def stub(server):
    with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
        yield pb_grpc.FishDreamerStub(channel)


# --- error vocabulary ----------------------------------------------------------------------------
@pytest.mark.parametrize("table", [HTTP_STATUS, GRPC_STATUS, V2_HTTP_STATUS], ids=["http", "grpc", "v2-rest"])
def test_every_error_code_has_a_status_in_each_front_end(table):
    assert set(table) == set(ErrorCode)


def test_caller_faults_and_server_faults_never_share_a_status():
    server_side = {ErrorCode.INFERENCE_FAILED, ErrorCode.INTERNAL}
    assert all(HTTP_STATUS[code] >= 500 for code in server_side)
    assert all(
        HTTP_STATUS[code] < 500
        for code in set(ErrorCode) - server_side - {ErrorCode.NOT_READY, ErrorCode.DEADLINE_EXCEEDED}
    )
    assert {GRPC_STATUS[code] for code in server_side} == {grpc.StatusCode.INTERNAL}


@pytest.mark.parametrize(
    "module",
    [
        "service/core/serving.py",
        "service/core/errors.py",
        "service/core/pipeline.py",
        "service/core/frame_metrics.py",
        "service/core/batcher.py",
        "service/core/v2_contract.py",
    ],
)
def test_the_core_imports_no_transport(module):
    tree = ast.parse((REPO / module).read_text())
    imported = {
        alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names
    }
    imported |= {
        node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module
    }
    assert not imported & {"grpc", "fastapi", "starlette", "httpx"}, imported


# --- request ids ---------------------------------------------------------------------------------
@pytest.mark.parametrize("given", ["frame-7:cam.2", "a" * 128])
def test_a_sane_request_id_is_kept_by_both_transports(http, stub, given):
    image = fisheye_png((64, 56), seed=900)
    response = http.post("/complete", content=image, headers={**PNG, "x-request-id": given})
    assert response.status_code == 200 and response.headers["x-request-id"] == given == response.json()["request_id"]
    assert stub.Complete(pb.CompleteRequest(image=image, request_id=given), timeout=60).request_id == given


@pytest.mark.parametrize("given", ["two words", "a" * 129, "naïve", "id\twith\ttabs"])
def test_an_unsafe_request_id_is_replaced_the_same_way_by_both_transports(http, stub, given):
    image = fisheye_png((64, 56), seed=901)
    http_headers = {**PNG, "x-request-id": given.encode("utf-8")}  # raw bytes: httpx would refuse non-ASCII
    http_id = http.post("/complete", content=image, headers=http_headers).headers["x-request-id"]
    grpc_id = stub.Complete(pb.CompleteRequest(image=image, request_id=given), timeout=60).request_id
    for fresh in (http_id, grpc_id):
        assert fresh != given and REQUEST_ID_PATTERN.fullmatch(fresh) and len(fresh) == 32
    assert sanitized_request_id(given) != given


# --- metrics -------------------------------------------------------------------------------------
def _proto_metric_names(message: type, prefix: str = "") -> set[str]:
    names: set[str] = set()
    for field in message.DESCRIPTOR.fields:
        name = f"{prefix}{field.name}"
        nested = field.message_type
        if nested is not None and not nested.GetOptions().map_entry:
            names |= _proto_metric_names(getattr(pb, nested.name), f"{name}_")
        else:
            names.add(name)
    return names


def test_http_and_grpc_expose_the_same_metric_names(http, stub):
    image = fisheye_png((64, 56), seed=902)
    http_metrics = http.post("/complete", content=image, headers=PNG).json()["metrics"]
    assert set(flat_metrics(http_metrics)) == metric_names()
    assert _proto_metric_names(pb.CompletionMetrics) == metric_names()
    http_schema = http.get("/openapi.json").json()["components"]["schemas"]["FrameMetrics"]["properties"]
    assert {"completed_fraction", "uncovered_fraction"} <= set(http_schema) and "fov_circle" not in http_schema
    reply = stub.Complete(pb.CompleteRequest(image=image), timeout=60).metrics
    assert reply.completed_fraction == pytest.approx(http_metrics["completed_fraction"])
    assert reply.uncovered_fraction == pytest.approx(http_metrics["uncovered_fraction"])
    assert reply.mean_confidence_in_fov == pytest.approx(http_metrics["mean_confidence"]["in_fov"])


def test_a_missing_confidence_is_absent_on_both_transports(http, stub):
    # A circle enclosing the whole frame leaves no pixel beyond the FoV: its confidence is undefined.
    image = fisheye_png((64, 64), seed=903, radius_frac=0.9)
    response = http.post("/complete", content=image, headers=PNG, params={"cx": 32, "cy": 32, "r": 64})
    assert response.status_code == 200, response.text
    confidence = response.json()["metrics"]["mean_confidence"]
    assert confidence["beyond_fov"] is None and confidence["in_fov"] > 0
    circle = pb.FovCircle(cx=32, cy=32, r=64)
    metrics = stub.Complete(pb.CompleteRequest(image=image, fov_circle=circle), timeout=60).metrics
    assert not metrics.HasField("mean_confidence_beyond_fov") and metrics.HasField("mean_confidence_in_fov")


# --- /complete options: one pydantic model for query and form -----------------------------------
@pytest.mark.parametrize("field,value", [("cx", "abc"), ("include_confidence", "maybe"), ("include_label", "2")])
def test_a_bad_option_gets_the_same_answer_from_the_query_and_the_form(http, field, value):
    image = fisheye_png((64, 56), seed=904)
    extra = {"cy": "30", "r": "20"} if field == "cx" else {}
    by_query = http.post("/complete", content=image, headers=PNG, params={field: value, **extra})
    by_form = http.post("/complete", files={"image": ("f.png", image, "image/png")}, data={field: value, **extra})
    assert by_query.status_code == by_form.status_code == 422
    assert by_query.json() == by_form.json()
    assert field in by_query.json()["detail"]
    expected = "invalid_fov_circle" if field == "cx" else "invalid_request"
    assert by_query.json()["error"] == expected


def test_a_misspelt_option_is_refused_with_the_name_it_meant_not_ignored(http):
    image = fisheye_png((64, 56), seed=906)
    by_query = http.post("/complete", content=image, headers=PNG, params={"include_sourse": "true"})
    by_form = http.post("/complete", files={"image": ("f.png", image, "image/png")}, data={"include_sourse": "true"})
    for response, where in ((by_query, "query parameter"), (by_form, "form field")):
        assert response.status_code == 422 and response.json()["error"] == "invalid_request", response.text
        assert f"unknown {where} 'include_sourse' (did you mean 'include_source'?)" in response.json()["detail"]
    long_names = {f"{'x' * 5000}{i}": "1" for i in range(8)}  # echoed back bounded, however many and long
    flood = http.post("/complete", content=image, headers=PNG, params=long_names)
    assert flood.status_code == 422 and len(flood.json()["detail"]) < 600 and "and 3 more" in flood.json()["detail"]
    short = http.post("/complete", content=image, headers=PNG, params={"zz": "1"}).json()["detail"]
    escapes = http.post("/complete", content=image, headers=PNG, params={"\x01" * 400: "1"})  # 4 chars each escaped
    assert escapes.status_code == 422 and len(escapes.json()["detail"]) <= len(short) + 40, escapes.text
    files = {"image": ("f.png", image, "image/png"), "gt_image": ("g.png", image, "image/png")}
    assert http.post("/complete", files=files, data={"include_source": "true"}).status_code == 200  # uploads known


def test_include_label_works_from_the_form_and_the_query_wins(http):
    image = fisheye_png((64, 56), seed=905)
    files = {"image": ("f.png", image, "image/png")}
    off_in_form = http.post("/complete", files=files, data={"include_label": "false"}).json()
    assert off_in_form["label_png"] is None and off_in_form["label_color_png"] is None
    query_wins = http.post("/complete", files=files, data={"include_label": "false"}, params={"include_label": "1"})
    assert base64.b64decode(query_wins.json()["label_png"]).startswith(b"\x89PNG")


def test_the_openapi_schema_documents_every_option_from_the_model(http):
    operation = http.get("/openapi.json").json()["paths"]["/complete"]["post"]
    options = {
        "cx",
        "cy",
        "r",
        "include_confidence",
        "include_label",
        "include_completed",
        "image_format",
        "image_quality",
        "label_format",
        "camera_id",
        "reset_camera",
        "require_fov",
        "include_source",
    }
    assert {p["name"] for p in operation["parameters"] if p["in"] == "query"} == options
    form = operation["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert set(form["properties"]) == options | {"image", "gt_image", "gt_label"}
    assert form["required"] == ["image"]
    label = next(p for p in operation["parameters"] if p["name"] == "include_label")
    assert label["schema"]["default"] is True and label["description"]


def test_the_source_map_says_what_every_pixel_is_with_the_metrics_fractions_on_both_transports(http, stub):
    import io

    import numpy as np
    from PIL import Image

    image = fisheye_png((320, 240), radius_frac=0.42)  # a 4:3 frame: side bands beyond the model's canvas
    reply = http.post("/complete", content=image, headers=PNG, params={"include_source": "true"}).json()
    sources = np.asarray(Image.open(io.BytesIO(base64.b64decode(reply["source_png"]))))
    assert sources.shape == (240, 320) and set(np.unique(sources)) <= {0, 1, 2}
    fractions = reply["metrics"]["source_fractions"]
    for code, name in enumerate(("observed", "model", "fill")):
        assert fractions[name] == pytest.approx(float(np.mean(sources == code)))
    assert fractions["fill"] > 0 and reply["metrics"]["uncovered_fraction"] == 0.0
    assert reply["metrics"]["completed_fraction"] == pytest.approx(reply["metrics"]["blind_fraction"])
    assert http.post("/complete", content=image, headers=PNG).json()["source_png"] is None  # only when asked
    grpc_reply = stub.Complete(pb.CompleteRequest(image=image, include_source=True), timeout=60)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(grpc_reply.source_png))), sources)
    assert grpc_reply.metrics.source_fractions.fill == pytest.approx(fractions["fill"])
