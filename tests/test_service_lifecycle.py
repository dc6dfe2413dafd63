"""Start-up readiness, overload and shutdown of a real ``fishdreamer serve`` process."""

from __future__ import annotations

import asyncio
import re
import signal
import threading
import time

import grpc
import httpx
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service.grpc.server import CLIENT_OPTIONS
from tests.service_support import (
    ServerProcess,
    abandoned_request,
    assert_observed_pixels_kept,
    decode_png,
    fisheye_png,
    metric,
    start_server,
    wait_until,
)

PNG = {"content-type": "image/png"}


def observe_startup(server: ServerProcess, timeout: float = 120.0) -> dict[str, object]:
    """Poll both transports until ready; record what they answered while the model warmed up."""
    seen: dict[str, object] = {}
    deadline = time.monotonic() + timeout
    with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        health = health_pb2_grpc.HealthStub(channel)
        while time.monotonic() < deadline:
            assert server.process.poll() is None, server.log()
            try:
                ready = httpx.get(server.url + "/readyz", timeout=2)
            except httpx.HTTPError:
                time.sleep(0.05)
                continue
            if ready.status_code == 200:
                return seen
            seen.setdefault("readyz", (ready.status_code, ready.json(), ready.headers.get("retry-after")))
            post = httpx.post(server.url + "/complete", content=fisheye_png(seed=1), headers=PNG, timeout=10)
            seen.setdefault("complete", (post.status_code, post.json()))
            try:
                status = health.Check(health_pb2.HealthCheckRequest(service="fishdreamer.v1.FishDreamer"), timeout=2)
                seen.setdefault("health", status.status)
                stub.Complete(pb.CompleteRequest(image=fisheye_png(seed=1)), timeout=5)
                seen.setdefault("grpc", "OK")
            except grpc.RpcError as exc:
                if (
                    exc.code() != grpc.StatusCode.UNAVAILABLE
                    or "ready" in (exc.details() or "")
                    or "loading" in (exc.details() or "")
                ):
                    seen.setdefault("grpc", (exc.code(), exc.details()))
            time.sleep(0.05)
    raise AssertionError(f"not ready after {timeout} s:\n{server.log()}")


@pytest.fixture(scope="module")
def started(compact_weights):
    # A long warm-up (many batches of one) widens the window in which the server is up but not ready.
    server = ServerProcess(compact_weights, max_batch_size=1, max_batch_delay_ms=0, max_queue=2, warmup_batches=15)
    try:
        seen = observe_startup(server)
    except BaseException:
        server.terminate()
        raise
    yield server, seen
    assert server.terminate() == 0, server.log()


def test_not_ready_until_warmed_up(started):
    _, seen = started
    status, body, retry_after = seen["readyz"]
    assert status == 503 and body["error"] == "not_ready" and retry_after
    assert seen["complete"][0] == 503 and "warming up" in seen["complete"][1]["detail"]
    assert seen["health"] == health_pb2.HealthCheckResponse.NOT_SERVING
    code, detail = seen["grpc"]
    assert code == grpc.StatusCode.UNAVAILABLE and "warming up" in detail


def test_overload_is_rejected_at_once_and_nothing_else_breaks(started):
    server, _ = started
    images = [fisheye_png((80, 80), seed=300 + i) for i in range(24)]

    async def flood_http() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=server.url, timeout=60) as http:
            return await asyncio.gather(*(http.post("/complete", content=im, headers=PNG) for im in images))

    async def flood_grpc() -> list[object]:
        async with grpc.aio.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
            stub = pb_grpc.FishDreamerStub(channel)

            async def one(image: bytes) -> object:
                try:
                    return await stub.Complete(pb.CompleteRequest(image=image), timeout=60)
                except grpc.aio.AioRpcError as exc:
                    return exc

            return await asyncio.gather(*(one(im) for im in images[:12]))

    async def flood() -> tuple[list[httpx.Response], list[object]]:
        return await asyncio.gather(flood_http(), flood_grpc())

    http_results, grpc_results = asyncio.run(flood())
    statuses = [r.status_code for r in http_results]
    assert set(statuses) <= {200, 429}, statuses
    assert statuses.count(429) >= 1
    rejected = next(r for r in http_results if r.status_code == 429)
    assert rejected.json()["error"] == "queue_full" and int(rejected.headers["retry-after"]) >= 1
    for response, image in zip(http_results, images, strict=True):
        if response.status_code == 200:
            assert_observed_pixels_kept(response.json(), image)

    codes = [r.code() if isinstance(r, grpc.aio.AioRpcError) else grpc.StatusCode.OK for r in grpc_results]
    assert set(codes) <= {grpc.StatusCode.OK, grpc.StatusCode.RESOURCE_EXHAUSTED}, codes
    assert grpc.StatusCode.RESOURCE_EXHAUSTED in codes
    assert statuses.count(200) + codes.count(grpc.StatusCode.OK) >= 2  # the queue holds 2: those were served

    assert httpx.get(server.url + "/readyz").status_code == 200
    after = httpx.post(server.url + "/complete", content=images[0], headers=PNG, timeout=60)
    assert after.status_code == 200
    exposition = httpx.get(server.url + "/metrics").text
    assert re.search(r'fishdreamer_requests_total\{route="POST /complete",status="429"\} [1-9]', exposition)
    assert re.search(r'status="RESOURCE_EXHAUSTED"\} [1-9]', exposition)


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_stop_signal_with_requests_in_flight_loses_none(compact_weights, stop_signal):
    # A long batch delay holds every frame in the queue for a while: the signal surely finds them in flight. The
    # window opens with the abandoned frame and is not restarted by its cancellation: 10 s, not 3, leaves a busy
    # host time to start the clients before the first batch (0.73 s of 3 s were used on a quiet one).
    server = start_server(
        compact_weights, max_batch_size=16, max_batch_delay_ms=10_000, batch_wait="delay", drain_timeout_s=60
    )
    # First, a client that hangs up while its frame waits: the frame must leave the queue unbatched.
    abandoned = abandoned_request(server, fisheye_png((80, 80), seed=399))
    wait_until(lambda: metric(server.url, "fishdreamer_queue_depth") >= 1)
    abandoned.close()

    http_images = [fisheye_png((80, 80), seed=400 + i) for i in range(10)]
    stream_images = {f"s{i}": fisheye_png((72, 72), seed=500 + i) for i in range(4)}
    http_results: list[httpx.Response | Exception] = []
    stream_results: list[pb.StreamResult] = []
    lock = threading.Lock()

    def post(image: bytes) -> None:
        try:
            result: httpx.Response | Exception = httpx.post(
                server.url + "/complete", content=image, headers=PNG, timeout=120
            )
        except Exception as exc:
            result = exc
        with lock:
            http_results.append(result)

    def stream() -> None:
        with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
            frames = (pb.StreamFrame(frame_id=k, request=pb.CompleteRequest(image=v)) for k, v in stream_images.items())
            for result in pb_grpc.FishDreamerStub(channel).CompleteStream(frames, timeout=120):
                with lock:
                    stream_results.append(result)

    threads = [threading.Thread(target=post, args=(im,)) for im in http_images] + [threading.Thread(target=stream)]
    for thread in threads:
        thread.start()
    total = len(http_images) + len(stream_images)
    depth, deadline = 0.0, time.monotonic() + 60
    while time.monotonic() < deadline:  # wait until every frame is inside the server (queued or answered)
        depth = metric(server.url, "fishdreamer_queue_depth")
        with lock:
            answered = len(http_results) + len(stream_results)
        if depth + answered >= total or answered == total:
            break
        time.sleep(0.01)
    assert depth >= total // 2, "too little was in flight when the signal was sent; the test would prove nothing"
    assert metric(server.url, 'fishdreamer_dropped_frames_total{reason="cancelled"}') == 1
    assert metric(server.url, "fishdreamer_batch_size_count") == 0  # no batch ran yet: it never reached the model
    server.process.send_signal(stop_signal)
    for thread in threads:
        thread.join(timeout=120)
    assert server.terminate() == 0, server.log()

    assert [r.status_code if isinstance(r, httpx.Response) else repr(r) for r in http_results] == [200] * 10
    for response in http_results:
        assert response.json()["width"] == 80
    assert sorted(r.frame_id for r in stream_results) == sorted(stream_images)
    assert all(r.WhichOneof("outcome") == "result" for r in stream_results)
    assert decode_png(stream_results[0].result.completed_image_png).shape == (72, 72, 3)
    with pytest.raises(httpx.ConnectError):
        httpx.get(server.url + "/healthz", timeout=2)


def test_an_upload_still_arriving_at_shutdown_gets_a_503_before_the_drain_ends(compact_weights):
    import socket

    server = start_server(compact_weights, drain_timeout_s=3)
    with socket.create_connection(("127.0.0.1", server.http_port), timeout=15) as sock:
        head = "POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 100000\r\n\r\n"
        sock.sendall(head.encode() + b"\x89PNG" + b"\0" * 996)  # then nothing: the rest never comes
        wait_until(lambda: metric(server.url, 'fishdreamer_held_bytes{account="body_buffer"}') >= 1000)
        server.process.send_signal(signal.SIGTERM)
        answer = b""
        while chunk := sock.recv(65536):  # uvicorn's graceful timeout used to cancel it: text 500, a traceback
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 503"), answer
    assert b"shut down before this request's body had arrived" in answer and b"retry-after" in answer.lower()
    assert server.terminate() == 0, server.log()
    assert "Traceback" not in server.log() and "ERROR" not in server.log(), server.log()
