"""Malformed and random gRPC traffic against a real ``fishdreamer serve``: always a proper status.

Random bytes go to every method through raw (identity-serialised) calls; hypothesis-built
``CompleteRequest`` / ``StreamFrame`` messages carry hostile fields (undecodable or mutated images,
NaN/inf FoV circles, odd request ids). Every call has a deadline: a DEADLINE_EXCEEDED answer means
the server hung, which fails the test. Bounded by ``max_examples``; ``derandomize`` for CI.
"""

from __future__ import annotations

import re

import grpc
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.core.serving import REQUEST_ID_PATTERN
from service.grpc.server import CLIENT_OPTIONS, METHOD_COMPLETE, METHOD_MODEL_INFO, METHOD_STREAM
from tests.service_support import decode_png, fisheye_png

CALL_TIMEOUT_S = 30.0  # far above any honest answer at these sizes; reaching it means a hang
FUZZ = settings(
    max_examples=40, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck), database=None
)
# The statuses a well-behaved server may give to input it cannot use (never UNKNOWN or INTERNAL:
# those mean a bug). Bytes that do not parse as the method's message are INVALID_ARGUMENT too.
REFUSALS = {grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.RESOURCE_EXHAUSTED}
UNPARSABLE = "are not its request message"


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


def _assert_proper_refusal(error: grpc.RpcError, raw: bool) -> None:
    code, details = error.code(), error.details() or ""
    assert code is not grpc.StatusCode.DEADLINE_EXCEEDED, "the server did not answer: it hung"
    assert code in REFUSALS, f"{code.name}: {details}"
    assert details, "a refusal must say what is wrong"
    if not raw:  # a well-formed message is never mistaken for garbage
        assert UNPARSABLE not in details, details


# --- raw bytes ------------------------------------------------------------------------------------
@FUZZ
@given(payload=st.binary(max_size=4096), method=st.sampled_from([METHOD_COMPLETE, METHOD_MODEL_INFO]))
def test_random_bytes_to_unary_methods_get_a_proper_status(channel, payload: bytes, method: str) -> None:
    call = channel.unary_unary(method)  # no serialisers: the bytes go on the wire as they are
    try:
        answer = call(payload, timeout=CALL_TIMEOUT_S)
    except grpc.RpcError as error:
        _assert_proper_refusal(error, raw=True)
        return
    if method == METHOD_MODEL_INFO:  # any bytes parse as the empty GetModelInfoRequest
        assert pb.ModelInfo.FromString(answer).input_size > 0
    else:  # random bytes that parse as a CompleteRequest with a decodable image: a real completion
        assert pb.CompleteResponse.FromString(answer).width > 0


@FUZZ
@given(frames=st.lists(st.binary(max_size=1024), min_size=1, max_size=5))
def test_random_bytes_on_the_stream_get_a_proper_status(channel, frames: list[bytes]) -> None:
    call = channel.stream_stream(METHOD_STREAM)
    try:
        answers = list(call(iter(frames), timeout=CALL_TIMEOUT_S))
    except grpc.RpcError as error:
        _assert_proper_refusal(error, raw=True)
        return
    for answer in answers:  # every frame parsed: each got its own tagged outcome
        result = pb.StreamResult.FromString(answer)
        if result.WhichOneof("outcome") == "error":
            assert grpc.StatusCode.INVALID_ARGUMENT.value[0] == result.error.code, result.error
    assert len(answers) == len(frames)


# --- well-formed messages with hostile fields -----------------------------------------------------
SEED_IMAGE = fisheye_png((48, 40), seed=5)


@st.composite
def hostile_image(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["valid", "truncated", "flipped", "random", "empty"]))
    if kind == "valid":
        return SEED_IMAGE
    if kind == "truncated":
        return SEED_IMAGE[: draw(st.integers(0, len(SEED_IMAGE) - 1))]
    if kind == "flipped":
        data = bytearray(SEED_IMAGE)
        for _ in range(draw(st.integers(1, 6))):
            data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
        return bytes(data)
    if kind == "random":
        return draw(st.binary(min_size=1, max_size=512))
    return b""


plausible_circles = st.builds(pb.FovCircle, cx=st.floats(0, 48), cy=st.floats(0, 40), r=st.floats(0, 80))
fov_circles = st.one_of(
    st.none(), st.builds(pb.FovCircle, cx=st.floats(), cy=st.floats(), r=st.floats()), plausible_circles
)


@st.composite
def complete_requests(draw: st.DrawFn) -> pb.CompleteRequest:
    """Half the time a usable request with fuzzed options (so answers are checked too), else hostile."""
    usable = draw(st.booleans())
    request = pb.CompleteRequest(
        image=SEED_IMAGE if usable else draw(hostile_image()),
        gt_image=b"" if usable else draw(st.one_of(st.just(b""), hostile_image())),
        gt_label=b"" if usable else draw(st.one_of(st.just(b""), st.binary(max_size=64))),
        include_confidence=draw(st.booleans()),
        omit_label=draw(st.booleans()),
        request_id=draw(st.text(max_size=64)),
    )
    circle = draw(st.one_of(st.none(), plausible_circles) if usable else fov_circles)
    if circle is not None:
        request.fov_circle.CopyFrom(circle)
    return request


def _check_completion(request: pb.CompleteRequest, response: pb.CompleteResponse) -> None:
    assert (response.width, response.height) == (48, 40)
    if REQUEST_ID_PATTERN.fullmatch(request.request_id):  # the one sanitiser both transports share
        assert response.request_id == request.request_id
    else:
        assert re.fullmatch(r"[0-9a-f]{32}", response.request_id)
    assert decode_png(response.completed_image_png).shape == (40, 48, 3)
    assert bool(response.label_png) is not request.omit_label
    assert bool(response.confidence_png) is request.include_confidence


@FUZZ
@given(request=complete_requests())
def test_hostile_complete_requests_get_ok_or_invalid_argument(stub, request: pb.CompleteRequest) -> None:
    try:
        response = stub.Complete(request, timeout=CALL_TIMEOUT_S)
    except grpc.RpcError as error:
        _assert_proper_refusal(error, raw=False)
        assert error.code() is grpc.StatusCode.INVALID_ARGUMENT
        return
    _check_completion(request, response)


@FUZZ
@given(frames=st.lists(st.tuples(st.text(max_size=16), complete_requests()), min_size=1, max_size=4))
def test_hostile_stream_frames_each_get_their_own_outcome(stub, frames: list[tuple[str, pb.CompleteRequest]]) -> None:
    messages = [pb.StreamFrame(frame_id=frame_id, request=request) for frame_id, request in frames]
    results = list(stub.CompleteStream(iter(messages), timeout=CALL_TIMEOUT_S))  # the stream itself ends OK
    assert sorted(r.frame_id for r in results) == sorted(frame_id for frame_id, _ in frames)
    for result in results:
        if result.WhichOneof("outcome") == "error":
            assert result.error.code_name == "INVALID_ARGUMENT" and result.error.detail, result.error
        else:
            assert result.result.width == 48


# --- protocol edges -------------------------------------------------------------------------------
def test_unknown_method_is_unimplemented(channel) -> None:
    with pytest.raises(grpc.RpcError) as raised:
        channel.unary_unary("/fishdreamer.v1.FishDreamer/Explode")(b"", timeout=CALL_TIMEOUT_S)
    assert raised.value.code() is grpc.StatusCode.UNIMPLEMENTED


def test_stream_abandoned_mid_way_leaves_the_server_serving(stub, channel) -> None:
    frames = iter([pb.StreamFrame(frame_id="a", request=pb.CompleteRequest(image=SEED_IMAGE))] * 3)
    call = stub.CompleteStream(frames, timeout=CALL_TIMEOUT_S)
    next(call)
    call.cancel()
    assert stub.Complete(pb.CompleteRequest(image=SEED_IMAGE), timeout=CALL_TIMEOUT_S).width == 48


def test_server_survived_the_fuzzing(server, channel) -> None:
    assert server.process.poll() is None, server.log()
    health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
    assert health.status == health_pb2.HealthCheckResponse.SERVING
