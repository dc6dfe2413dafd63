"""Fault isolation of a real ``fishdreamer serve``: failing and hanging inference, vanishing clients,
SIGTERM under load.

Faults are injected with the test-only hook ``FISHDREAMER_FAULT_INJECTION`` (``service/core/faults.py``):
chosen batches after warm-up raise or hang inside the model call, as a broken or stuck device would.
"""

from __future__ import annotations

import asyncio
import base64
import json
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
    abandoned_request,
    assert_observed_pixels_kept,
    fisheye_png,
    metric,
    start_server,
    wait_until,
)

PNG = {"content-type": "image/png"}


async def _post_all(url: str, images: list[bytes], ids: list[str]) -> list[httpx.Response]:
    async with httpx.AsyncClient(base_url=url, timeout=60) as http:
        return await asyncio.gather(
            *(
                http.post("/complete", content=image, headers={**PNG, "x-request-id": rid})
                for image, rid in zip(images, ids, strict=True)
            )
        )


async def _grpc_complete(address: str, image: bytes, request_id: str) -> pb.CompleteResponse | grpc.aio.AioRpcError:
    async with grpc.aio.insecure_channel(address, options=CLIENT_OPTIONS) as channel:
        try:
            return await pb_grpc.FishDreamerStub(channel).Complete(
                pb.CompleteRequest(image=image, request_id=request_id), timeout=60
            )
        except grpc.aio.AioRpcError as error:
            return error


def _assert_inference_failed(response: httpx.Response, request_id: str) -> None:
    assert response.status_code == 500, response.text
    body = response.json()
    assert body["error"] == "inference_failed" and "injected fault" in body["detail"]
    assert body["request_id"] == response.headers["x-request-id"] == request_id


# --- an exception inside inference --------------------------------------------------------------
@pytest.fixture(scope="module")
def failing_server(compact_weights):
    # Batches of 3 close when full (or after 2 s): concurrent sends land in one batch. Batches 2 and 4 raise.
    server = start_server(
        compact_weights,
        max_batch_size=3,
        max_batch_delay_ms=2000,
        batch_wait="delay",
        fault_injection="raise@2,raise@4",
    )
    yield server
    assert server.terminate() == 0, server.log()


def test_an_inference_exception_fails_only_its_batch(failing_server):
    server = failing_server
    images = [fisheye_png((64, 56), seed=700 + i) for i in range(5)]
    first = httpx.post(server.url + "/complete", content=images[0], headers=PNG, timeout=60)  # batch 1
    assert first.status_code == 200, first.text

    # Five at once: the first three to arrive fill batch 2 (raises), the other two form batch 3.
    ids = [f"iso-{i}" for i in range(5)]
    responses = asyncio.run(_post_all(server.url, images, ids))
    failed = [(r, rid) for r, rid in zip(responses, ids, strict=True) if r.status_code != 200]
    assert len(failed) == 3, [r.status_code for r in responses]
    for response, request_id in failed:
        _assert_inference_failed(response, request_id)
    for response, image in zip(responses, images, strict=True):
        if response.status_code == 200:
            assert_observed_pixels_kept(response.json(), image)
            assert response.json()["metrics"]["batch_size"] == 2  # batch 3, untouched by batch 2's failure
    log = server.log()
    for _, request_id in failed:  # operators find each failure in the log by the id the caller got
        assert re.search(rf"request {request_id} failed: .*injected fault", log), log


def test_grpc_and_http_requests_of_a_failing_batch_all_carry_request_ids(failing_server):
    server = failing_server
    images = [fisheye_png((64, 56), seed=710 + i) for i in range(3)]

    async def batch_four() -> list[object]:  # two HTTP + one gRPC: one full batch (the 4th, which raises)
        return await asyncio.gather(
            _post_all(server.url, images[:2], ["mix-h0", "mix-h1"]),
            _grpc_complete(server.grpc_address, images[2], "mix-g0"),
        )

    http_responses, grpc_outcome = asyncio.run(batch_four())
    for response, request_id in zip(http_responses, ["mix-h0", "mix-h1"], strict=True):
        _assert_inference_failed(response, request_id)
    assert isinstance(grpc_outcome, grpc.aio.AioRpcError), grpc_outcome
    assert grpc_outcome.code() is grpc.StatusCode.INTERNAL
    assert "injected fault" in grpc_outcome.details() and "mix-g0" in grpc_outcome.details()
    assert ("fishdreamer-request-id", "mix-g0") in tuple(grpc_outcome.trailing_metadata())

    # The next batch (the 5th) is served normally, on both transports.
    async def batch_five() -> list[object]:
        return await asyncio.gather(
            _post_all(server.url, images[:1], ["after-h"]), _grpc_complete(server.grpc_address, images[2], "after-g")
        )

    (http_after,), grpc_after = asyncio.run(batch_five())
    assert http_after.status_code == 200
    assert_observed_pixels_kept(http_after.json(), images[0])
    assert isinstance(grpc_after, pb.CompleteResponse) and grpc_after.request_id == "after-g"
    assert httpx.get(server.url + "/readyz", timeout=5).status_code == 200


# --- a hung inference -----------------------------------------------------------------------------
HANG_S = 8.0
TIMEOUT_S = 2.0


def test_a_hung_inference_is_cut_off_by_the_request_timeout(compact_weights):
    server = start_server(
        compact_weights,
        max_batch_size=2,
        max_batch_delay_ms=0,
        request_timeout_s=TIMEOUT_S,
        fault_injection=f"hang@1:{HANG_S}",
    )
    try:
        image = fisheye_png((64, 56), seed=720)
        started = time.monotonic()
        hung = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=60)
        waited = time.monotonic() - started
        assert hung.status_code == 504, hung.text
        assert hung.json()["error"] == "deadline_exceeded"
        assert waited < HANG_S - 2, f"answered after {waited:.1f} s: the caller waited for the stuck batch"

        # A gRPC caller arriving while the batch is still stuck is cut off at the server's timeout too,
        # although its own deadline is much longer.
        outcome = asyncio.run(_grpc_complete(server.grpc_address, image, "while-hung"))
        assert isinstance(outcome, grpc.aio.AioRpcError) and outcome.code() is grpc.StatusCode.DEADLINE_EXCEEDED
        assert time.monotonic() - started < HANG_S, "the gRPC caller waited for the stuck batch"

        wait_until(lambda: time.monotonic() - started > HANG_S + 0.5, timeout=HANG_S + 5)
        after = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=60)
        assert after.status_code == 200, after.text  # once the device recovers, the next batch succeeds
        assert_observed_pixels_kept(after.json(), image)
        assert server.process.poll() is None
    finally:
        assert server.terminate() == 0, server.log()


def _health(address: str) -> int:
    with grpc.insecure_channel(address) as channel:
        request = health_pb2.HealthCheckRequest(service="fishdreamer.v1.FishDreamer")
        return health_pb2_grpc.HealthStub(channel).Check(request, timeout=5).status


def test_a_stalled_batch_takes_the_server_out_of_rotation_until_it_finishes(compact_weights):
    # The first batch hangs 15 s; past the 1 s stall timeout the server must stop taking traffic.
    server = start_server(
        compact_weights,
        max_batch_size=1,
        max_batch_delay_ms=0,
        request_timeout_s=2,
        stall_timeout_s=1,
        fault_injection="hang@1:15",
    )
    try:
        image = fisheye_png((64, 56), seed=750)
        assert _health(server.grpc_address) == health_pb2.HealthCheckResponse.SERVING
        stuck = threading.Thread(
            target=httpx.post,
            args=(server.url + "/complete",),
            kwargs={"content": image, "headers": PNG, "timeout": 60},
        )
        stuck.start()
        wait_until(lambda: httpx.get(server.url + "/readyz", timeout=5).status_code == 503, timeout=10)
        readyz = httpx.get(server.url + "/readyz", timeout=5)
        assert readyz.json()["error"] == "not_ready" and "stalled" in readyz.json()["detail"], readyz.text
        assert _health(server.grpc_address) == health_pb2.HealthCheckResponse.NOT_SERVING
        assert re.search(r"^fishdreamer_ready 0\.0$", httpx.get(server.url + "/metrics", timeout=5).text, re.MULTILINE)
        refused = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=60)
        assert refused.status_code == 503 and "stalled" in refused.json()["detail"], refused.text
        assert int(refused.headers["retry-after"]) >= 1

        wait_until(lambda: httpx.get(server.url + "/readyz", timeout=5).status_code == 200, timeout=60)
        assert _health(server.grpc_address) == health_pb2.HealthCheckResponse.SERVING
        after = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=60)
        assert after.status_code == 200, after.text  # the device recovered: traffic is taken again
        assert_observed_pixels_kept(after.json(), image)
        stuck.join(timeout=30)
    finally:
        assert server.terminate() == 0, server.log()


def test_sigterm_with_a_batch_stuck_in_the_model_exits_1_instead_of_hanging(compact_weights):
    # A device that never returns must not keep the process alive: after the grace it exits 1.
    server = start_server(
        compact_weights,
        max_batch_size=1,
        max_batch_delay_ms=0,
        request_timeout_s=1,
        drain_timeout_s=1,
        fault_injection="hang@1:300",
    )
    try:
        stuck = httpx.post(server.url + "/complete", content=fisheye_png((64, 56), seed=755), headers=PNG, timeout=60)
        assert stuck.status_code == 504, stuck.text  # the caller was cut off; the batch is still in the model
        server.process.send_signal(signal.SIGTERM)
        code = server.process.wait(timeout=120)  # far below the 300 s hang
    finally:
        server.terminate()
    log = server.log_path.read_text()
    assert code == 1, log[-3000:]
    assert "stuck in the model" in log


# --- overload ------------------------------------------------------------------------------------
def test_a_full_server_refuses_before_decoding(compact_weights):
    # Capacity = max queue 2 (held requests, wherever they are). The first batch hangs, so two requests
    # fill the server for a while.
    server = start_server(
        compact_weights, max_batch_size=1, max_batch_delay_ms=0, max_queue=2, fault_injection="hang@1:10"
    )
    try:
        images = [fisheye_png((64, 56), seed=725 + i) for i in range(2)]

        def both_inside() -> bool:
            hung = "injected fault: batch 1 hangs" in server.log()
            return hung and metric(server.url, "fishdreamer_queue_depth") == 1

        async def fill_then_probe() -> tuple[list[httpx.Response], httpx.Response, object]:
            async with httpx.AsyncClient(base_url=server.url, timeout=60) as http:
                filling = [asyncio.ensure_future(http.post("/complete", content=im, headers=PNG)) for im in images]
                await asyncio.to_thread(wait_until, both_inside)  # one in the hung batch, one queued
                garbage = b"not an image at all" * 10
                probe = await http.post("/complete", content=garbage, headers=PNG)
                grpc_probe = await _grpc_complete(server.grpc_address, garbage, "probe")
                return list(await asyncio.gather(*filling)), probe, grpc_probe

        filled, probe, grpc_probe = asyncio.run(fill_then_probe())
        # Undecodable input would be a 400 — a 429 proves the refusal came before any decoding.
        assert probe.status_code == 429, probe.text
        assert probe.json()["error"] == "queue_full" and int(probe.headers["retry-after"]) >= 1
        assert isinstance(grpc_probe, grpc.aio.AioRpcError), grpc_probe
        assert grpc_probe.code() is grpc.StatusCode.RESOURCE_EXHAUSTED
        assert [r.status_code for r in filled] == [200, 200]
        for response, image in zip(filled, images, strict=True):
            assert_observed_pixels_kept(response.json(), image)
        after = httpx.post(server.url + "/complete", content=b"not an image at all" * 10, headers=PNG, timeout=30)
        assert after.status_code == 400  # with room again, the same bytes reach the decoder
    finally:
        assert server.terminate() == 0, server.log()


# --- clients that go away -------------------------------------------------------------------------
def test_a_client_that_disconnects_frees_its_queue_slot(compact_weights):
    # A queue of two and a long batch delay: frames sit in the queue, so the slots are visible.
    # The window opens with the first frame and its cancellation does not restart it: 10 s leaves a busy host
    # time for every step before the last request joins the second frame's batch (0.47 s of 4 s on a quiet one).
    server = start_server(compact_weights, max_batch_size=8, max_batch_delay_ms=10_000, batch_wait="delay", max_queue=2)
    try:
        image = fisheye_png((64, 56), seed=730)
        queue_depth = "fishdreamer_queue_depth"
        first = abandoned_request(server, image)
        second = abandoned_request(server, image)
        wait_until(lambda: metric(server.url, queue_depth) == 2)
        full = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=30)
        assert full.status_code == 429, full.text  # both slots taken

        first.close()  # the client goes away: its slot must come free at once
        wait_until(lambda: metric(server.url, queue_depth) == 1, timeout=10)
        assert metric(server.url, 'fishdreamer_dropped_frames_total{reason="cancelled"}') == 1

        # The freed slot takes a gRPC call; cancelling that call frees the slot again.
        with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
            call = pb_grpc.FishDreamerStub(channel).Complete.future(pb.CompleteRequest(image=image), timeout=60)
            wait_until(lambda: metric(server.url, queue_depth) == 2, timeout=10)
            call.cancel()
            wait_until(lambda: metric(server.url, queue_depth) == 1, timeout=10)
        assert metric(server.url, 'fishdreamer_dropped_frames_total{reason="cancelled"}') == 2

        taken = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=60)
        assert taken.status_code == 200, taken.text  # queued in the freed slot, served with the second frame
        assert taken.json()["metrics"]["batch_size"] == 2
        second.close()
    finally:
        assert server.terminate() == 0, server.log()


# --- SIGTERM under load ---------------------------------------------------------------------------
Spans = dict[str, tuple[float, float]]  # request id → (sent, answered), time.monotonic()


def _http_load(
    url: str,
    images: list[bytes],
    worker: int,
    outcomes: dict[str, object],
    spans: Spans,
    lock: threading.Lock,
    stop: threading.Event,
) -> None:
    """Closed loop, a fresh connection per request, until the server refuses (or the test says stop)."""
    for index in range(10_000):
        request_id = f"load-{worker}-{index}"
        image = images[index % len(images)]
        sent = time.monotonic()
        try:
            with httpx.Client(timeout=120) as client:
                response = client.post(url + "/complete", content=image, headers={**PNG, "x-request-id": request_id})
            outcome: object = (response.status_code, response.json(), image)
        except httpx.TransportError as exc:
            outcome = exc
        with lock:
            outcomes[request_id] = outcome
            spans[request_id] = (sent, time.monotonic())
        if not isinstance(outcome, tuple) or outcome[0] != 200 or stop.is_set():
            return


def _grpc_load(
    address: str, images: list[bytes], outcomes: dict[str, object], lock: threading.Lock, stop: threading.Event
) -> None:
    with grpc.insecure_channel(address, options=CLIENT_OPTIONS) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        for index in range(10_000):
            request_id = f"grpc-{index}"
            try:
                outcome: object = stub.Complete(
                    pb.CompleteRequest(image=images[index % len(images)], request_id=request_id), timeout=120
                )
            except grpc.RpcError as error:
                outcome = error
            with lock:
                outcomes[request_id] = outcome
            if not isinstance(outcome, pb.CompleteResponse) or stop.is_set():
                return


def test_sigterm_under_load_loses_no_accepted_request(compact_weights):
    # The 4th batch hangs 8 s in the model and the signal comes while it does and frames queue behind it, so
    # frames are surely mid-way (a fast runtime otherwise answers them all between two client sends).
    server = start_server(
        compact_weights,
        max_batch_size=4,
        max_batch_delay_ms=50,
        max_queue=64,
        drain_timeout_s=60,
        log_format="json",
        fault_injection="hang@4:8",
    )
    images = [fisheye_png((64, 56), seed=740 + i) for i in range(6)]
    outcomes: dict[str, object] = {}
    lock, stop = threading.Lock(), threading.Event()
    spans: Spans = {}
    threads = [
        threading.Thread(target=_http_load, args=(server.url, images, w, outcomes, spans, lock, stop)) for w in range(6)
    ]
    threads.append(threading.Thread(target=_grpc_load, args=(server.grpc_address, images, outcomes, lock, stop)))
    try:
        for thread in threads:
            thread.start()
        wait_until(lambda: "injected fault: batch 4 hangs" in server.log(), timeout=120)  # under load, held
        # ≥ 3 waiting behind it: at most one is the gRPC client's, so ≥ 2 HTTP requests answered after the signal
        wait_until(lambda: metric(server.url, "fishdreamer_queue_depth") >= 3, timeout=6)
        signalled = time.monotonic()
        server.process.send_signal(signal.SIGTERM)
        for thread in threads:
            thread.join(timeout=120)
        assert not any(thread.is_alive() for thread in threads), "a client never got an answer"
        server.process.wait(timeout=90)  # the drain ends on its own: no second signal
    finally:
        stop.set()
        code = server.terminate()
    assert code == 0, server.log_path.read_text()[-5000:]

    # The server's own record: one JSON line per request it took in, with the caller's id.
    handled = {}
    for line in server.log_path.read_text().splitlines():
        entry = json.loads(line) if line.startswith("{") else {}
        if entry.get("request_id", "").startswith(("load-", "grpc-")):
            handled[entry["request_id"]] = entry["status"]
    assert handled, "the server logged no requests"
    for request_id, status in handled.items():  # every request the server accepted was answered in full
        outcome = outcomes[request_id]
        if isinstance(outcome, tuple):
            assert outcome[0] == status, (request_id, outcome[0], status)
            assert status in (200, 503), (request_id, outcome[1])
            if status == 200:
                assert_observed_pixels_kept(outcome[1], outcome[2])
            else:
                assert outcome[1]["error"] == "not_ready"
        elif isinstance(outcome, grpc.RpcError):
            assert outcome.code() is grpc.StatusCode.UNAVAILABLE and status == "UNAVAILABLE", (request_id, outcome)
        else:
            assert isinstance(outcome, pb.CompleteResponse) and status == "OK", (request_id, outcome)
    # What the server never saw may only have been refused at the door.
    for request_id, outcome in outcomes.items():
        if request_id not in handled:
            assert isinstance(outcome, httpx.TransportError | grpc.RpcError), (request_id, outcome)
    # The signal really caught requests mid-way: sent before it, answered 200 after it.
    caught = [rid for rid, (sent, answered) in spans.items() if sent < signalled < answered and handled.get(rid) == 200]
    assert len(caught) >= 2, f"only {len(caught)} requests were in flight at SIGTERM; the test would prove little"


def test_sigterm_ends_an_open_stream_after_its_taken_frames_are_answered(compact_weights):
    # A fleet client that never stops sending must not hold the shutdown until the drain timeout:
    # the stream stops taking frames, answers the ones it took, and ends with UNAVAILABLE.
    drain_timeout_s = 300
    server = start_server(compact_weights, max_batch_size=2, max_batch_delay_ms=5, drain_timeout_s=drain_timeout_s)
    images = [fisheye_png((64, 56), seed=760 + i) for i in range(4)]
    sent: dict[str, bytes] = {}
    results: list[pb.StreamResult] = []
    ended: list[grpc.RpcError] = []
    client_done = threading.Event()

    def frames():
        for index in range(100_000):  # longer than any drain timeout: only the server can end it
            if client_done.is_set():
                return
            frame_id = f"frame-{index}"
            sent[frame_id] = images[index % len(images)]
            yield pb.StreamFrame(frame_id=frame_id, request=pb.CompleteRequest(image=sent[frame_id]))
            time.sleep(0.05)

    def consume() -> None:
        with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
            try:
                for result in pb_grpc.FishDreamerStub(channel).CompleteStream(frames(), timeout=600):
                    results.append(result)
            except grpc.RpcError as error:
                ended.append(error)
            finally:
                client_done.set()

    reader = threading.Thread(target=consume)
    try:
        reader.start()
        wait_until(lambda: len(results) >= 4, timeout=120)
        server.process.send_signal(signal.SIGTERM)
        code = server.process.wait(timeout=drain_timeout_s / 2)  # well before the drain timeout
        reader.join(timeout=60)
    finally:
        client_done.set()
        server.terminate()
    assert code == 0, server.log()
    assert not reader.is_alive() and ended, "the stream did not end"
    assert ended[0].code() is grpc.StatusCode.UNAVAILABLE, ended[0]
    assert "shutting down" in ended[0].details() and "frames were answered" in ended[0].details()
    answered = [r.frame_id for r in results]
    assert len(answered) == len(set(answered)) and set(answered) <= set(sent)
    for result in results:  # every frame the server took got its full answer, none an error
        assert result.WhichOneof("outcome") == "result", result.error
        response = result.result
        body = {
            "completed_image_png": base64.b64encode(response.completed_image_png),
            "width": response.width,
            "height": response.height,
            "fov_circle": {"cx": response.fov_circle.cx, "cy": response.fov_circle.cy, "r": response.fov_circle.r},
        }
        assert_observed_pixels_kept(body, sent[result.frame_id])
    taken = int(re.search(r"(\d+) frames were answered", ended[0].details()).group(1))
    assert taken == len(results)  # the server's count of frames taken equals the answers the client got
