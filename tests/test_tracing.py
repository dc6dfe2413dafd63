"""OpenTelemetry traces of a real ``fishdreamer serve``, exported over OTLP/HTTP to a real receiver here.

The server runs as its own process with the standard ``OTEL_*`` variables; the receiver decodes the
OTLP protobuf it is sent (tests/otlp_receiver.py). No part is mocked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import grpc
import httpx
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

from service.core.tracing import tracing_wanted
from tests.otlp_receiver import ReceivedSpan, tree
from tests.service_support import fisheye_png

CALLER_TRACE = "4bf92f3577b34da6a3ce929d0e0e4736"
CALLER_SPAN = "00f067aa0ba902b7"
TRACEPARENT = f"00-{CALLER_TRACE}-{CALLER_SPAN}-01"
STAGES = ["decode", "prepare", "queue wait", "inference", "finish", "encode"]
SERVER_KIND = 2  # opentelemetry.proto.trace.v1.Span.SpanKind.SPAN_KIND_SERVER


@pytest.fixture(scope="module")
def receiver(otlp_receiver):
    return otlp_receiver


@pytest.fixture(scope="module")
def server(observed_server):
    return observed_server


def request_span(spans: list[ReceivedSpan], trace_id: str, route: str) -> ReceivedSpan | None:
    return next((s for s in spans if s.trace_id == trace_id and s.name == route and s.kind == SERVER_KIND), None)


def wait_for_request(receiver, trace_id: str, route: str) -> tuple[list[ReceivedSpan], ReceivedSpan]:
    def complete(spans):  # the server span ends last: with it come its stage spans
        root = request_span(spans, trace_id, route)
        return root is not None and len([s for s in spans if s.parent_span_id == root.span_id]) >= len(STAGES)

    spans = receiver.wait_for(complete)
    return spans, tree(spans, request_span(spans, trace_id, route))


def test_http_request_continues_the_callers_trace_with_a_span_per_stage(server, receiver):
    response = httpx.post(
        server.url + "/complete",
        files={"image": ("frame.png", fisheye_png(seed=3), "image/png")},
        headers={"traceparent": TRACEPARENT, "x-request-id": "traced-http-1"},
        timeout=60,
    )
    assert response.status_code == 200, response.text
    _, root = wait_for_request(receiver, CALLER_TRACE, "POST /complete")
    assert root.parent_span_id == CALLER_SPAN  # the caller's span is the parent: one trace across services
    assert root.service_name == "fishdreamer-under-test"
    assert [child.name for child in root.children] == ["body receive", *STAGES]
    for child in root.children:
        assert root.start_ns <= child.start_ns <= child.end_ns <= root.end_ns, child.name
    assert root.attributes["fishdreamer.fov_source"] == "detected"
    assert root.attributes["fishdreamer.frame_width"] == 96 and root.attributes["fishdreamer.frame_height"] == 80
    assert root.attributes["fishdreamer.batch_size"] >= 1
    assert root.attributes["fishdreamer.runtime"] == response.json()["metrics"]["runtime"]
    assert root.attributes["http.response.status_code"] == 200
    assert root.children[0].attributes["fishdreamer.body_bytes"] > 0
    # the caller learns where its request sits: W3C traceresponse = 00-<trace>-<server span>-<flags>
    assert response.headers["traceresponse"] == f"00-{CALLER_TRACE}-{root.span_id}-01"


def test_grpc_request_continues_the_callers_trace(server, receiver):
    trace_id = "0af7651916cd43dd8448eb211c80319c"
    with grpc.insecure_channel(server.grpc_address) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        _, call = stub.Complete.with_call(
            pb.CompleteRequest(image=fisheye_png(seed=4)),
            metadata=(("traceparent", f"00-{trace_id}-b7ad6b7169203331-01"),),
            timeout=60,
        )
    _, root = wait_for_request(receiver, trace_id, "/fishdreamer.v1.FishDreamer/Complete")
    assert root.parent_span_id == "b7ad6b7169203331"
    assert [child.name for child in root.children] == STAGES  # no body stage: gRPC hands over a whole message
    assert root.attributes["rpc.system"] == "grpc" and root.attributes["rpc.grpc.status_code"] == "OK"
    assert dict(call.trailing_metadata())["traceresponse"].startswith(f"00-{trace_id}-{root.span_id}-")


def test_a_batch_span_links_every_request_it_ran(server, receiver):
    trace_ids = [f"{index:032x}" for index in range(0xA1, 0xA4)]
    barrier = threading.Barrier(len(trace_ids))

    def send(trace_id: str) -> None:
        barrier.wait()
        response = httpx.post(
            server.url + "/complete",
            files={"image": ("frame.png", fisheye_png(seed=5), "image/png")},
            headers={"traceparent": f"00-{trace_id}-{'1' * 16}-01"},
            timeout=60,
        )
        assert response.status_code == 200

    threads = [threading.Thread(target=send, args=(trace_id,)) for trace_id in trace_ids]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    roots = {}
    for trace_id in trace_ids:
        spans, roots[trace_id] = wait_for_request(receiver, trace_id, "POST /complete")
    batches = [s for s in spans if s.name == "batch inference" and s.links]
    linked = {link for batch in batches for link in batch.links}
    assert {(t, root.span_id) for t, root in roots.items()} <= linked  # every request is reached from its batch
    for batch in batches:
        assert batch.attributes["fishdreamer.batch_size"] == len(batch.links)
        assert batch.parent_span_id == ""  # a batch serves many traces: it roots its own and links theirs
    for trace_id, root in roots.items():
        batch = next(b for b in batches if (trace_id, root.span_id) in b.links)
        assert root.attributes["fishdreamer.batch_size"] == batch.attributes["fishdreamer.batch_size"]


def test_a_refused_request_is_an_error_span_with_its_code(server, receiver):
    trace_id = "ee" * 16
    response = httpx.post(
        server.url + "/complete",
        content=b"not an image",
        headers={"content-type": "image/png", "traceparent": f"00-{trace_id}-{'2' * 16}-01"},
        timeout=30,
    )
    assert response.status_code == 400
    spans = receiver.wait_for(lambda spans: request_span(spans, trace_id, "POST /complete") is not None)
    root = request_span(spans, trace_id, "POST /complete")
    assert root.attributes["fishdreamer.error_code"] == response.json()["error"]
    assert root.attributes["http.response.status_code"] == 400
    assert root.status_code == 2  # STATUS_CODE_ERROR


def test_every_log_line_of_a_request_names_its_request_and_trace(server, receiver):
    trace_id = "cd" * 16
    response = httpx.post(
        server.url + "/complete",
        files={"image": ("frame.png", fisheye_png(seed=6), "image/png")},
        headers={"traceparent": f"00-{trace_id}-{'3' * 16}-01", "x-request-id": "log-line-check"},
        timeout=60,
    )
    assert response.status_code == 200
    receiver.wait_for(lambda spans: request_span(spans, trace_id, "POST /complete") is not None)
    lines = [json.loads(line) for line in server.log().splitlines() if line.startswith("{")]
    mine = [line for line in lines if line.get("request_id") == "log-line-check"]
    assert mine and all(line["trace_id"] == trace_id for line in mine), mine


@pytest.mark.parametrize(
    ("environ", "wanted"),
    [
        ({}, None),  # off by default
        ({"OTEL_EXPORTER_OTLP_ENDPOINT": "http://collector:4318"}, "otlp"),
        ({"OTEL_TRACES_EXPORTER": "otlp"}, "otlp"),
        ({"OTEL_TRACES_EXPORTER": "console"}, "console"),
        ({"OTEL_TRACES_EXPORTER": "none", "OTEL_EXPORTER_OTLP_ENDPOINT": "http://collector:4318"}, None),
        ({"OTEL_SDK_DISABLED": "true", "OTEL_TRACES_EXPORTER": "otlp"}, None),
    ],
)
def test_the_otel_environment_turns_tracing_on_and_off(environ, wanted):
    assert tracing_wanted(environ) == wanted


def test_an_unknown_exporter_is_refused_with_the_ones_supported():
    with pytest.raises(ValueError, match="otlp"):
        tracing_wanted({"OTEL_TRACES_EXPORTER": "zipkin"})


def test_tracing_off_imports_nothing_of_opentelemetry():
    """Off costs nothing: no SDK, no exporter, no span objects; the request path only checks for None."""
    code = (
        "import sys\n"
        "from service.core.serving import ServingCore\n"
        "from service.core.settings import ServiceSettings\n"
        "core = ServingCore(ServiceSettings())\n"
        "assert core.tracing is None\n"
        "print(sorted(m for m in sys.modules if m.startswith('opentelemetry')))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("OTEL_")}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
