"""Hostile clients against a real ``fishdreamer serve`` on loopback: each attack gets its documented
answer, and a good request is still served while it runs.

Bounded: at most a few hundred sockets and a few seconds per attack (timeouts are set small).
"""

from __future__ import annotations

import asyncio
import re
import select
import socket
import struct
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc
import httpx
import pytest
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service.grpc.server import CLIENT_OPTIONS
from tests.h2_raw import CANCEL, DATA, END_HEADERS, END_STREAM, HEADERS, RST_STREAM, RawH2, frame, grpc_request_headers
from tests.service_support import assert_observed_pixels_kept, fisheye_png, metric, start_server, wait_until

PNG = {"content-type": "image/png"}
API_KEY = "attack-suite-key-0123456789"
KEY = {"x-api-key": API_KEY}
HEADER_TIMEOUT_S = 3.0
MAX_CONNECTIONS = 120
GOOD_IMAGE = fisheye_png((64, 56), seed=1700)


def rss_mib(pid: int, field: str = "VmRSS") -> float:
    found = re.search(rf"^{field}:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text(), re.MULTILINE)
    assert found, field
    return int(found.group(1)) / 1024


def reset_peak_rss(pid: int) -> None:
    """The peak-RSS mark (VmHWM) restarts from the current RSS (Linux clear_refs 5, own child process)."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")


def open_fds(pid: int) -> int:
    return len(list(Path(f"/proc/{pid}/fd").iterdir()))


def good_request(server, headers: dict[str, str] | None = None) -> None:
    response = httpx.post(server.url + "/complete", content=GOOD_IMAGE, headers={**PNG, **(headers or {})}, timeout=60)
    assert response.status_code == 200, response.text
    assert_observed_pixels_kept(response.json(), GOOD_IMAGE)


async def good_request_async(server, headers: dict[str, str] | None = None) -> int:
    async with httpx.AsyncClient(timeout=60) as client:
        response = await client.post(server.url + "/complete", content=GOOD_IMAGE, headers={**PNG, **(headers or {})})
    return response.status_code


def closed_by_server(sock: socket.socket, timeout: float) -> bytes | None:
    """What the server sent before closing ``sock`` within ``timeout`` s, or None if it is still open."""
    received = b""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        readable, _, _ = select.select([sock], [], [], left)
        if not readable:
            continue
        try:
            chunk = sock.recv(65536)
        except ConnectionResetError:
            return received
        if not chunk:
            return received
        received += chunk
    return None


def closed_together(socks: list[socket.socket], timeout: float) -> list[bytes | None]:
    """Per socket, what the server sent before closing it, waiting on all at once; None if still open."""
    received = {sock: b"" for sock in socks}
    closed: set[socket.socket] = set()
    deadline = time.monotonic() + timeout
    while len(closed) < len(socks) and (left := deadline - time.monotonic()) > 0:
        readable, _, _ = select.select([s for s in socks if s not in closed], [], [], left)
        for sock in readable:
            try:
                chunk = sock.recv(65536)
            except ConnectionResetError:
                chunk = b""
            if chunk:
                received[sock] += chunk
            else:
                closed.add(sock)
    return [received[sock] if sock in closed else None for sock in socks]


@pytest.fixture(scope="module")
def http_server(compact_weights):
    server = start_server(
        compact_weights,
        max_batch_size=2,
        max_batch_delay_ms=5,
        max_queue=8,
        http_header_timeout_s=HEADER_TIMEOUT_S,
        http_limit_concurrency=MAX_CONNECTIONS,
    )
    yield server
    assert server.terminate() == 0, server.log()


# --- D4: idle connections, slow headers ------------------------------------------------------------
def test_an_idle_flood_is_capped_at_accept_and_closed_after_the_header_timeout(http_server):
    server = http_server
    fds_before = open_fds(server.process.pid)
    idle = [socket.create_connection(("127.0.0.1", server.http_port)) for _ in range(MAX_CONNECTIONS - 20)]
    try:
        good_request(server)  # served while the server holds 100 idle connections
        extra = [socket.create_connection(("127.0.0.1", server.http_port)) for _ in range(60)]
        idle += extra
        refused = [closed_by_server(sock, 2.0) for sock in extra]
        refused_503 = [answer for answer in refused if answer is not None and answer.startswith(b"HTTP/1.1 503")]
        # 100 idle + 60 new against a cap of 120 (one more may be the good request's kept-alive socket)
        assert 38 <= len(refused_503) <= 41, [a[:20] if a else a for a in refused]
        assert b"maximum number of connections" in refused_503[0]

        # None of the idle ones sent a byte: past the header timeout each is closed, silently.
        outcomes = [closed_by_server(sock, HEADER_TIMEOUT_S + 3.0) for sock in idle]
        assert all(outcome is not None for outcome in outcomes), "idle connections left open"
        assert {outcome for outcome, sock in zip(outcomes, idle, strict=True) if sock not in extra} == {b""}
        assert open_fds(server.process.pid) <= fds_before + 5
        good_request(server)
    finally:
        for sock in idle:
            sock.close()


def test_a_slow_header_sender_gets_408_while_others_are_served(http_server):
    server = http_server
    with socket.create_connection(("127.0.0.1", server.http_port)) as slow:
        head = b"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nX-Padding: " + b"a" * 200
        good = ThreadPoolExecutor(1).submit(good_request, server)  # served meanwhile: the slow sender holds no slot
        started = time.monotonic()
        answer = None
        for byte in head:  # one byte every 50 ms: the head would take 11 s
            try:
                slow.sendall(bytes([byte]))
            except (BrokenPipeError, ConnectionResetError):
                break
            answer = closed_by_server(slow, 0.05)
            if answer is not None:
                break
        if answer is None:
            answer = closed_by_server(slow, HEADER_TIMEOUT_S + 3.0)
        waited = time.monotonic() - started
        good.result(timeout=60)
    assert answer is not None and answer.startswith(b"HTTP/1.1 408"), answer
    assert waited < HEADER_TIMEOUT_S + 3.0

    # The same guard on a kept-alive connection's second request.
    with socket.create_connection(("127.0.0.1", server.http_port)) as kept:
        kept.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        first = b""
        while not first.endswith(b"}"):  # the whole first answer (head and JSON body)
            first += kept.recv(4096)
        assert first.startswith(b"HTTP/1.1 200")
        kept.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")  # ... and the head never ends
        assert (closed_by_server(kept, HEADER_TIMEOUT_S + 3.0) or b"").startswith(b"HTTP/1.1 408")
    good_request(server)


# --- D5: undecodable static paths --------------------------------------------------------------
@pytest.mark.parametrize(
    "path",
    [
        "/static/app.js%00.png",
        "/static/%00",
        "/static/" + "a" * 5000,
        "/static/%FF%FE.js",
        "/static/..%2F..%2Fetc%2Fpasswd",
    ],
)
def test_a_static_path_naming_no_file_is_404_not_500(http_server, path):
    response = httpx.get(http_server.url + path, timeout=10)
    assert response.status_code == 404, response.text[:300]
    assert response.json()["error"] == "not_found"
    assert "Traceback" not in http_server.log()
    assert httpx.get(http_server.url + "/static/app.js", timeout=10).status_code == 200
    good_request(http_server)


# --- D8: HEAD and Allow ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "path", ["/healthz", "/readyz", "/v1/model", "/", "/samples", "/static/app.js", "/metrics", "/openapi.json"]
)
def test_head_answers_every_get_route_without_a_body(http_server, path):
    get = httpx.get(http_server.url + path, timeout=10)
    head = httpx.head(http_server.url + path, timeout=10)
    assert get.status_code == head.status_code == 200
    assert head.content == b""
    assert head.headers["content-type"] == get.headers["content-type"]
    if path != "/metrics":  # the exposition changes between the two calls
        assert head.headers["content-length"] == get.headers["content-length"]


def test_method_not_allowed_names_the_allowed_methods(http_server):
    on_complete = httpx.get(http_server.url + "/complete", timeout=10)
    assert on_complete.status_code == 405 and on_complete.headers["allow"] == "POST"
    assert on_complete.json()["error"] == "method_not_allowed"
    on_probe = httpx.post(http_server.url + "/healthz", timeout=10)
    assert on_probe.status_code == 405 and on_probe.headers["allow"] == "GET, HEAD"
    assert httpx.head(http_server.url + "/complete", timeout=10).status_code == 405
    good_request(http_server)


def test_a_request_framed_by_both_transfer_encoding_and_content_length_is_refused_and_closed(http_server):
    with socket.create_connection(("127.0.0.1", http_server.http_port), timeout=10) as sock:
        sock.sendall(
            b"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 5\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n0\r\n\r\n"
        )
        answer = closed_by_server(sock, 5.0)  # RFC 9112 §6.1: closed after the answer, not kept alive
    assert answer is not None and answer.startswith(b"HTTP/1.1 400"), answer
    assert b"both Transfer-Encoding and Content-Length" in answer
    good_request(http_server)


def test_made_up_method_tokens_share_one_metrics_series(http_server):
    for index in range(40):  # each distinct token used to add 16 series to /metrics, with no key needed
        with socket.create_connection(("127.0.0.1", http_server.http_port), timeout=10) as sock:
            sock.sendall(f"X{index:04d} /complete HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n".encode())
            answer = closed_by_server(sock, 5.0)
        assert answer is not None and answer.startswith(b"HTTP/1.1 405"), answer
    text = httpx.get(http_server.url + "/metrics", timeout=10).text
    assert "X0001" not in text and 'route="OTHER /complete"' in text
    good_request(http_server)


# --- D2: many concurrent big gRPC messages ---------------------------------------------------------
FLOOD_CALLS = 24
FLOOD_MESSAGE_BYTES = 12 * 1024 * 1024
MAX_CALLS = 6


@pytest.fixture(scope="module")
def keyed_server(compact_weights):
    server = start_server(
        compact_weights, max_batch_size=2, max_batch_delay_ms=5, api_key=API_KEY, grpc_max_concurrent_calls=MAX_CALLS
    )
    yield server
    assert server.terminate() == 0, server.log()


async def _flood(
    address: str, metadata: tuple[tuple[str, str], ...], message_bytes: int = FLOOD_MESSAGE_BYTES
) -> list[grpc.StatusCode]:
    """FLOOD_CALLS concurrent Complete calls, each ``message_bytes``, on separate channels."""
    request = pb.CompleteRequest(image=b"\x89PNG" + b"\0" * message_bytes)

    async def one() -> grpc.StatusCode:
        async with grpc.aio.insecure_channel(address, options=CLIENT_OPTIONS) as channel:
            try:
                await pb_grpc.FishDreamerStub(channel).Complete(request, metadata=metadata, timeout=60)
            except grpc.aio.AioRpcError as error:
                return error.code()
            return grpc.StatusCode.OK

    return list(await asyncio.gather(*(one() for _ in range(FLOOD_CALLS))))


async def _health(address: str) -> int:
    async with grpc.aio.insecure_channel(address) as channel:
        reply = await health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=10)
    return reply.status


async def _attack_with_probes(server, flood) -> tuple[list[grpc.StatusCode], int, int]:
    """The flood, and meanwhile a keyed HTTP request and a gRPC health check."""
    outcomes, http_status, health = await asyncio.gather(
        flood, good_request_async(server, KEY), _health(server.grpc_address)
    )
    return outcomes, http_status, health


def test_grpc_calls_without_a_key_are_refused_before_their_message_is_received(keyed_server):
    server = keyed_server
    pid = server.process.pid
    # The same calls and probes with 1 KiB messages first: what 24 connections, their threads and a keyed
    # request cost once is then in the baseline, and the growth is what the 12 MiB messages add.
    asyncio.run(_attack_with_probes(server, _flood(server.grpc_address, (), message_bytes=1024)))
    before = rss_mib(pid)
    reset_peak_rss(pid)
    outcomes, http_status, health = asyncio.run(_attack_with_probes(server, _flood(server.grpc_address, ())))
    growth = rss_mib(pid, "VmHWM") - before
    assert set(outcomes) <= {grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.RESOURCE_EXHAUSTED}, outcomes
    assert grpc.StatusCode.UNAUTHENTICATED in outcomes
    # Received, the flood would be FLOOD_CALLS × 12 MiB = 288 MiB in the server at once (twice that once
    # copied out of grpc). Refused before its message, each call still lands what its HTTP/2 window let
    # through in grpc's buffers: 40-120 MiB over 8 runs with the server's allocator keeping freed buffers
    # (malloc_trim_threshold_mib), 38-50 over 3 with glibc's defaults, which hand them back sooner. The bound
    # stays below the 288 MiB a received flood holds, with room for a loaded host's later frees.
    assert growth < 256, f"server RSS grew {growth:.0f} MiB under {FLOOD_CALLS} unauthenticated 12 MiB calls"
    assert http_status == 200 and health == health_pb2.HealthCheckResponse.SERVING


def test_grpc_calls_beyond_the_cap_are_refused_before_their_message_and_health_stays_up(keyed_server):
    server = keyed_server
    pid = server.process.pid
    metadata = tuple(KEY.items())

    async def attack() -> tuple[list[grpc.StatusCode], int, int, str]:
        async with grpc.aio.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
            stub = pb_grpc.FishDreamerStub(channel)
            holders = [stub.CompleteStream(metadata=metadata, timeout=120) for _ in range(MAX_CALLS)]
            for index, holder in enumerate(holders):  # each answered once: the call is open on the server
                await holder.write(pb.StreamFrame(frame_id=f"h{index}", request=pb.CompleteRequest(image=GOOD_IMAGE)))
                assert (await holder.read()).WhichOneof("outcome") == "result"
            before = rss_mib(pid)
            reset_peak_rss(pid)
            outcomes, http_status, health = await _attack_with_probes(server, _flood(server.grpc_address, metadata))
            growth = rss_mib(pid, "VmHWM") - before
            for holder in holders:
                await holder.done_writing()
                assert await holder.read() is grpc.aio.EOF
            reply = await stub.Complete(pb.CompleteRequest(image=GOOD_IMAGE), metadata=metadata, timeout=60)
            return outcomes, http_status, health, f"{growth:.1f}", reply

    outcomes, http_status, health, growth, reply = asyncio.run(attack())
    assert outcomes == [grpc.StatusCode.RESOURCE_EXHAUSTED] * FLOOD_CALLS, outcomes
    assert float(growth) < 64, f"server RSS grew {growth} MiB under {FLOOD_CALLS} 12 MiB calls beyond the cap"
    assert http_status == 200 and health == health_pb2.HealthCheckResponse.SERVING
    assert reply.width == 64  # once the open calls end, calls are served again


# --- D7: a stream's window never exceeds the queue --------------------------------------------------
def test_a_lone_stream_wider_than_the_queue_is_never_refused_queue_full(compact_weights):
    server = start_server(compact_weights, max_batch_size=2, max_batch_delay_ms=5, max_queue=3, stream_max_in_flight=32)
    try:
        assert "each CompleteStream keeps at most 3 frames in flight" in server.log()
        frames = [pb.StreamFrame(frame_id=str(i), request=pb.CompleteRequest(image=GOOD_IMAGE)) for i in range(24)]
        with grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel:
            results = list(pb_grpc.FishDreamerStub(channel).CompleteStream(iter(frames), timeout=120))
        errors = [r.error.error for r in results if r.WhichOneof("outcome") == "error"]
        assert len(results) == 24 and errors == [], errors
    finally:
        assert server.terminate() == 0, server.log()


# --- D1: slow bodies -------------------------------------------------------------------------------
BODY_TIMEOUT_S = 3.0


@pytest.fixture(scope="module")
def small_server(compact_weights):
    """Two slots, a 1 MiB body buffer, short body timeout: slow or stalled uploads must not lock anyone out."""
    server = start_server(
        compact_weights,
        max_batch_size=2,
        max_batch_delay_ms=5,
        max_queue=2,
        http_body_timeout_s=BODY_TIMEOUT_S,
        max_body_buffer_mib=1,
    )
    yield server
    assert server.terminate() == 0, server.log()


BODY_BUFFER_HELD = 'fishdreamer_held_bytes{account="body_buffer"}'


def _slow_upload(server, declared: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.http_port))
    sock.sendall(
        f"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: {declared}\r\n\r\n".encode()
    )
    return sock


def test_slow_uploads_hold_no_slot_and_are_cut_off_with_408(small_server):
    server = small_server
    slow = [_slow_upload(server, 1_000_000) for _ in range(16)]  # 16 × the 2 slots
    try:
        good = ThreadPoolExecutor(1).submit(good_request, server)  # served while 16 uploads trickle in
        for _ in range(3):  # a byte each per 0.1 s (stopping well before the body timeout cuts them off)
            for sock in slow:
                sock.sendall(b"\0")
            time.sleep(0.1)
        answers = [closed_by_server(sock, BODY_TIMEOUT_S + 5.0) for sock in slow]
        good.result(timeout=60)
        assert all(answer is not None and answer.startswith(b"HTTP/1.1 408") for answer in answers), [
            answer[:40] if answer else answer for answer in answers
        ]
        assert b'"body_timeout"' in answers[0] and b"connection: close" in answers[0].lower()
        good_request(server)
    finally:
        for sock in slow:
            sock.close()


def test_stalled_uploads_fill_only_the_body_buffer(small_server):
    server = small_server
    stalled = [_slow_upload(server, 2_000_000) for _ in range(3)]
    try:
        # 3 × 400 KiB sent, then nothing: the third passes the 1 MiB buffer. Each upload is sent once the server
        # holds the previous ones' bytes, so the third alone crosses the limit (interleaved, two could).
        for index, sock in enumerate(stalled):
            sock.sendall(b"\x89PNG" + b"\0" * (400 * 1024 - 4))
            if index < 2:
                wait_until(lambda held=(index + 1) * 400 * 1024: metric(server.url, BODY_BUFFER_HELD) >= held)
        refused = closed_together(stalled, BODY_TIMEOUT_S / 2)  # well before any body timeout
        over = [answer for answer in refused if answer is not None]
        assert len(over) == 1 and over[0].startswith(b"HTTP/1.1 429"), refused
        assert b"request bodies at once" in over[0] and b"retry-after" in over[0].lower()
        good_request(server)  # a small body still fits beside the two held ones
        assert all(closed_by_server(sock, BODY_TIMEOUT_S + 5.0) is not None for sock in stalled)
        good_request(server)
    finally:
        for sock in stalled:
            sock.close()


def _streamed(size: int, chunk: int = 64 * 1024, pause_s: float = 0.01):
    sent = 0
    while sent < size:
        piece = min(chunk, size - sent)
        yield b"\0" * piece
        sent += piece
        time.sleep(pause_s)  # a real upload: the server refuses mid-body, with bytes still on their way


def test_a_body_refused_mid_upload_is_drained_so_the_client_reads_the_429(small_server):
    server = small_server
    stalled = _slow_upload(server, 2_000_000)
    try:
        stalled.sendall(b"\x89PNG" + b"\0" * (700 * 1024 - 4))  # 700 of the 1024 KiB buffer held
        wait_until(lambda: metric(server.url, BODY_BUFFER_HELD) >= 700 * 1024)
        size = 600 * 1024  # fits the body limit and the buffer alone, not beside the stalled one
        response = httpx.post(  # httpx sends its whole body before it reads: a reset would be a ReadError
            server.url + "/complete", content=_streamed(size), headers={**PNG, "content-length": str(size)}, timeout=30
        )
        assert response.status_code == 429, response.text
        assert "request bodies at once" in response.json()["detail"] and response.headers["retry-after"]
    finally:
        stalled.close()
    wait_until(lambda: metric(server.url, BODY_BUFFER_HELD) == 0, timeout=BODY_TIMEOUT_S + 5.0)
    good_request(server)


@pytest.fixture(scope="module")
def buffer_server(compact_weights):
    """An 8 MiB body buffer under the 32 MiB body limit: a body can be refused after megabytes have arrived."""
    server = start_server(compact_weights, max_batch_size=2, max_queue=2, max_body_buffer_mib=8)
    yield server
    assert server.terminate() == 0, server.log()


def test_a_body_larger_than_the_whole_buffer_is_413_and_reaches_the_client(buffer_server):
    size = 12_000_000  # under max_body_bytes (32 MiB), over the 8 MiB the server receives at once
    headers = {**PNG, "content-length": str(size)}

    # paced, so that 4 MB are still to come when it is refused at 8 MiB: not drained, that reads as a reset
    # (httpx.AsyncClient: ReadError), and the 429 it used to get told the client to retry what can never fit
    async def body():
        for _ in range(size // 500_000):
            yield b"\0" * 500_000
            await asyncio.sleep(0.05)

    async def post() -> httpx.Response:
        async with httpx.AsyncClient(timeout=30) as client:
            return await client.post(buffer_server.url + "/complete", content=body(), headers=headers)

    response = asyncio.run(post())
    assert response.status_code == 413, response.text
    assert "max_body_buffer_mib" in response.json()["detail"]
    good_request(buffer_server)


# --- D3: large frames are accounted by their pixels; the deadline holds after the batch -----------
BIG_SIDE = 2048


@pytest.fixture(scope="module")
def big_frame() -> tuple[bytes, bytes]:
    """A 2048×2048 fisheye PNG (4.2 MP) and its complete frame."""
    from tests.service_support import fisheye_frame, png_bytes

    observed, complete = fisheye_frame((BIG_SIDE, BIG_SIDE), seed=1701)
    return png_bytes(observed), png_bytes(complete)


def test_large_frames_are_admitted_by_their_pixels_and_memory_stays_bounded(compact_weights, big_frame):
    # One 2048² frame accounts ~170 MiB (service/core/memory.py); 256 MiB admit one at a time, small frames beside it.
    server = start_server(
        compact_weights,
        max_batch_size=2,
        max_batch_delay_ms=5,
        max_queue=16,
        max_pixels=BIG_SIDE * BIG_SIDE,
        max_body_bytes=24 * 1024 * 1024,
        max_request_memory_mib=256,
    )
    try:
        pid = server.process.pid
        before = rss_mib(pid)
        reset_peak_rss(pid)

        async def attack() -> tuple[list[httpx.Response], int]:
            async with httpx.AsyncClient(timeout=120) as client:
                big = [client.post(server.url + "/complete", content=big_frame[0], headers=PNG) for _ in range(6)]
                responses = await asyncio.gather(*big, good_request_async(server))
            return list(responses[:-1]), responses[-1]

        responses, good_status = asyncio.run(attack())
        growth = rss_mib(pid, "VmHWM") - before
        statuses = [r.status_code for r in responses]
        assert set(statuses) <= {200, 429} and 200 in statuses and 429 in statuses, statuses
        refused = next(r for r in responses if r.status_code == 429)
        assert refused.json()["error"] == "queue_full" and "request memory" in refused.json()["detail"]
        assert "retry-after" in refused.headers
        for response in responses:
            if response.status_code == 200:
                assert_observed_pixels_kept(response.json(), big_frame[0])
        assert good_status == 200
        # Six at once unaccounted would hold ~6 × 170 MiB; accounted, the budget plus what is not charged
        # (the bodies being read, the idle process' own variation) bounds it: +236 MiB measured, the bound half
        # of the unaccounted figure.
        assert growth < 256 + 256, f"server RSS grew {growth:.0f} MiB with a 256 MiB request memory"
    finally:
        assert server.terminate() == 0, server.log()


def test_a_request_memory_too_small_for_one_max_pixels_image_is_refused_at_start(compact_weights):
    from tests.service_support import ServerProcess

    server = ServerProcess(compact_weights, max_request_memory_mib=16)  # 4096² needs ~700 MiB
    try:
        assert server.process.wait(timeout=120) == 1
        assert "could never be served; raise --max-request-memory-mib to at least" in server.log()
    finally:
        server.terminate()


def test_the_deadline_holds_after_the_batch_too(compact_weights):
    # A small frame's batch returns long before the 6 s deadline; its finish stage is held 15 s by the
    # slowfinish fault, so the answer must be 504 at the deadline, never a late 200 once finishing ends.
    server = start_server(
        compact_weights,
        max_batch_size=1,
        max_batch_delay_ms=0,
        request_timeout_s=6.0,
        fault_injection="slowfinish@1:15",
    )
    try:
        started = time.monotonic()
        response = httpx.post(
            server.url + "/complete",
            files={"image": ("f.png", fisheye_png((256, 256), seed=1703), "image/png")},
            timeout=60,
        )
        waited = time.monotonic() - started
        assert response.status_code == 504, response.text[:300]
        assert response.json()["error"] == "deadline_exceeded"
        assert "finished and encoded" in response.json()["detail"]
        assert waited < 15, f"answered after {waited:.1f} s: the request waited for the stalled stage"
        good_request(server)  # the orphaned stage finished in the background; the server goes on
    finally:
        assert server.terminate() == 0, server.log()


# --- D6: a stream whose client never reads its answers ----------------------------------------------
STREAM_WINDOW = 4
BOUND = STREAM_WINDOW + 6  # the window's frames, plus answers that fit the client's 64 KiB window and buffers


def test_a_stream_that_is_not_read_stops_taking_frames(compact_weights):
    server = start_server(compact_weights, max_batch_size=2, max_batch_delay_ms=5, stream_max_in_flight=STREAM_WINDOW)
    try:
        frame_png = fisheye_png((256, 256), seed=1702)  # answers of ~200 kB: a few fill the client's window
        route = 'fishdreamer_requests_total{route="/fishdreamer.v1.FishDreamer/CompleteStream",status="OK"}'
        from tests.service_support import metric

        async def attack() -> tuple[int, float, int]:
            # No BDP probing, a 64 KiB stream window: what the client does not read stays on the server.
            options = [*CLIENT_OPTIONS, ("grpc.http2.bdp_probe", 0), ("grpc.http2.lookahead_bytes", 65536)]
            async with grpc.aio.insecure_channel(server.grpc_address, options=options) as channel:
                call = pb_grpc.FishDreamerStub(channel).CompleteStream(timeout=120)
                written = 0
                for index in range(60):
                    frame = pb.StreamFrame(frame_id=str(index), request=pb.CompleteRequest(image=frame_png))
                    try:
                        await asyncio.wait_for(call.write(frame), 3.0)
                    except asyncio.TimeoutError:
                        break  # the server stopped reading: back-pressure reached the client
                    written += 1
                answered, stable_since = metric(server.url, route), time.monotonic()
                while time.monotonic() - stable_since < 4.0 and answered <= BOUND:  # until it stops growing
                    await asyncio.sleep(0.25)
                    now = metric(server.url, route)
                    if now > answered:
                        answered, stable_since = now, time.monotonic()
                status = await good_request_async(server)
                call.cancel()
            return written, answered, status

        written, answered, status = asyncio.run(attack())
        assert answered <= BOUND, f"{answered:.0f} frames answered, {written} written, none read"
        assert status == 200
        good_request(server)
    finally:
        assert server.terminate() == 0, server.log()


# --- Round two (issue 22): one small request must never freeze the server ----------------------------
class HealthWatch:
    """HTTP /healthz and gRPC Health/Check polled every 0.1 s on a thread while an attack runs; any answer
    slower than ``bound_s`` (or not 200 / SERVING) is recorded."""

    def __init__(self, server, bound_s: float = 1.0, grpc_health: bool = True) -> None:
        import threading

        self.server = server
        self.bound_s = bound_s
        self.grpc_health = grpc_health
        self.slow: list[str] = []
        self.checks = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def _poll(self) -> None:
        with httpx.Client(timeout=self.bound_s) as client, grpc.insecure_channel(self.server.grpc_address) as channel:
            stub = health_pb2_grpc.HealthStub(channel)
            while not self._stop.wait(0.1):
                started = time.monotonic()
                try:
                    ok = client.get(self.server.url + "/healthz").status_code == 200
                    if self.grpc_health:
                        reply = stub.Check(health_pb2.HealthCheckRequest(service=""), timeout=self.bound_s)
                        ok = ok and reply.status == health_pb2.HealthCheckResponse.SERVING
                except (httpx.HTTPError, grpc.RpcError) as exc:
                    ok = False
                    self.slow.append(f"{type(exc).__name__}: {str(exc)[:80]}")
                waited = time.monotonic() - started
                self.checks += 1
                if not ok or waited > self.bound_s * (2 if self.grpc_health else 1):
                    self.slow.append(f"{waited:.2f} s ok={ok}")

    def __enter__(self) -> HealthWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        deadline = time.monotonic() + 10
        while self.checks < 3 and time.monotonic() < deadline:  # an attack refused at once still gets probed
            time.sleep(0.05)
        self._stop.set()
        self._thread.join(timeout=10)

    def assert_responsive(self) -> None:
        assert self.checks >= 3, f"only {self.checks} health checks ran"
        assert not self.slow, f"health slower than {self.bound_s} s or failing: {self.slow[:5]} of {self.checks}"


# --- D1: v2 shape products -------------------------------------------------------------------------
def test_v2_shapes_are_bounded_before_their_product_is_computed(http_server):
    import json

    from fishdreamer_client.grpc_gen import grpc_service_pb2 as v2pb
    from fishdreamer_client.grpc_gen import grpc_service_pb2_grpc as v2pb_grpc

    server = http_server
    # 4000 dimensions of 10^300 (1.2 MB): the product alone took 10.7 s on the event loop before the fix.
    rest = json.dumps({"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [10**300] * 4000, "data": []}]})
    # 50,000 dimensions of 2^62 (450 KB) over gRPC.
    grpc_request = v2pb.ModelInferRequest(model_name="fishdreamer")
    grpc_request.inputs.add(name="IMAGE", datatype="BYTES", shape=[2**62] * 50_000)
    with HealthWatch(server) as watch:
        good = ThreadPoolExecutor(1).submit(good_request, server)
        response = httpx.post(server.url + "/v2/models/fishdreamer/infer", content=rest, timeout=60)
        with (
            grpc.insecure_channel(server.grpc_address, options=CLIENT_OPTIONS) as channel,
            pytest.raises(grpc.RpcError) as refused,
        ):
            v2pb_grpc.GRPCInferenceServiceStub(channel).ModelInfer(grpc_request, timeout=60)
        good.result(timeout=60)
        time.sleep(0.5)
    assert response.status_code == 400, response.text[:300]
    assert "4000 dimensions" in response.json()["error"]
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "50000 dimensions" in refused.value.details()
    watch.assert_responsive()


# --- D7: client faults are 4xx, never 500 ----------------------------------------------------------
@pytest.mark.parametrize(
    ("headers", "document", "expected"),
    [
        ({"Inference-Header-Content-Length": "²".encode("latin-1")}, {"inputs": []}, "Inference-Header-Content-Length"),
        ({}, {"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [10**19] * 8, "data": []}]}, "int64"),
        ({}, {"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": [2**62] * 8, "data": []}]}, "2^40"),
    ],
)
def test_v2_client_faults_are_400_not_500(http_server, headers, document, expected):
    import json

    body = json.dumps(document).encode()
    response = httpx.post(
        http_server.url + "/v2/models/fishdreamer/infer",
        content=body,
        headers={"content-type": "application/json", **headers},
        timeout=30,
    )
    assert response.status_code == 400, response.text[:300]
    assert expected in response.json()["error"]
    assert "Traceback" not in http_server.log()


def test_a_timeout_too_large_for_a_float_is_the_servers_own(http_server):
    import base64
    import json

    image = {"name": "IMAGE", "datatype": "BYTES", "shape": [1], "data": [base64.b64encode(GOOD_IMAGE).decode()]}
    document = {"parameters": {"timeout": 10**400}, "inputs": [image]}  # float() of it overflowed: a 500
    response = httpx.post(http_server.url + "/v2/models/fishdreamer/infer", content=json.dumps(document), timeout=60)
    assert response.status_code == 200, response.text[:300]


def test_a_client_gone_mid_upload_is_499_not_500(http_server):
    route = 'fishdreamer_requests_total{route="POST /complete",status="499"}'
    before = metric(http_server.url, route)
    with socket.create_connection(("127.0.0.1", http_server.http_port)) as sock:
        sock.sendall(b"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 100000\r\n\r\n")
        sock.sendall(b"\x89PNG" + b"\0" * 1000)
        time.sleep(0.3)
    wait_until(lambda: metric(http_server.url, route) > before, timeout=10)
    assert metric(http_server.url, route.replace("499", "500")) == 0
    assert "ClientDisconnect" not in http_server.log()
    good_request(http_server)


# --- D2: progressive-JPEG scan bombs ---------------------------------------------------------------
def _jpeg_segments(data: bytes) -> list[tuple[int, int, int]]:
    """(marker, start, end) of each JPEG segment; a scan runs from its SOS to the next marker that is no RST."""
    segments, at = [], 2
    while at < len(data):
        marker = data[at + 1]
        if marker == 0xD9:
            segments.append((marker, at, at + 2))
            break
        end = at + 2 + int.from_bytes(data[at + 2 : at + 4], "big")
        if marker == 0xDA:
            while data[(end := data.index(b"\xff", end)) + 1] == 0 or 0xD0 <= data[end + 1] <= 0xD7:
                end += 2
        segments.append((marker, at, end))
        at = end
    return segments


def scan_bomb(side: int, scans: int) -> bytes:
    """A flat progressive JPEG whose smallest AC scan (~16 bytes) is repeated: each copy is a pass over every block."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (side, side), (90, 90, 90)).save(buffer, "JPEG", progressive=True, quality=90)
    data = buffer.getvalue()
    segments = _jpeg_segments(data)
    sos = [(start, end) for marker, start, end in segments if marker == 0xDA]
    start, end = min(sos[1:], key=lambda span: span[1] - span[0])
    eoi = segments[-1][1]
    return data[:eoi] + data[start:end] * scans + data[eoi:]


def test_progressive_jpeg_scan_bombs_are_refused_before_decoding(http_server):
    server = http_server
    bomb = scan_bomb(4096, 8000)  # 227 KB; decoded, 3.8 s per pass on this machine, two passes per request
    jpeg = {"content-type": "image/jpeg"}

    async def attack() -> tuple[list[httpx.Response], int]:
        async with httpx.AsyncClient(timeout=120) as client:
            bombs = [client.post(server.url + "/complete", content=bomb, headers=jpeg) for _ in range(2)]
            responses = await asyncio.gather(*bombs)
            return list(responses), await good_request_async(server)

    with HealthWatch(server) as watch:
        started = time.monotonic()
        responses, good_status = asyncio.run(attack())
        waited = time.monotonic() - started
    assert [r.status_code for r in responses] == [400, 400], [r.text[:200] for r in responses]
    assert responses[0].json()["error"] == "invalid_image" and "8010 scans" in responses[0].json()["detail"]
    assert good_status == 200
    assert waited < 30, f"bombs and a good request took {waited:.1f} s"
    watch.assert_responsive()


# --- D4: routes that never read their body -----------------------------------------------------------
@pytest.mark.parametrize(
    "head",
    [
        "GET /healthz HTTP/1.1",  # answered 200 without reading a declared body
        "POST /healthz HTTP/1.1",  # 405
        "POST /no-such-route HTTP/1.1",  # 404
    ],
)
def test_an_unread_body_must_still_arrive_within_the_body_timeout(small_server, head):
    server = small_server
    with socket.create_connection(("127.0.0.1", server.http_port)) as sock:
        sock.sendall(f"{head}\r\nHost: x\r\nContent-Length: 1000000\r\n\r\n".encode())
        answer = b""
        while b"\r\n\r\n" not in answer:
            answer += sock.recv(4096)
        assert answer.split(b" ")[1] in (b"200", b"404", b"405"), answer[:80]
        started = time.monotonic()
        closed = None
        while closed is None and time.monotonic() - started < BODY_TIMEOUT_S + 4:  # a byte every 0.25 s
            try:
                sock.sendall(b"\0")
            except OSError:
                closed = b""
                break
            closed = closed_by_server(sock, 0.25)
        held = time.monotonic() - started
    assert closed is not None, f"the connection was still open {held:.1f} s after its answer"
    assert held < BODY_TIMEOUT_S + 2
    good_request(server)


# --- D3: SIGTERM during a stuck stage -----------------------------------------------------------------
def test_sigterm_exits_within_the_drain_bound_while_a_stage_is_stuck(compact_weights):
    import signal

    # The finish stage of the first frame sleeps 40 s; the caller gets its 504 at 3 s, the thread runs on.
    server = start_server(
        compact_weights,
        max_batch_size=1,
        max_batch_delay_ms=0,
        request_timeout_s=3.0,
        drain_timeout_s=1.0,
        fault_injection="slowfinish@1:40",
    )
    try:
        response = httpx.post(server.url + "/complete", content=GOOD_IMAGE, headers=PNG, timeout=60)
        assert response.status_code == 504, response.text[:200]
        started = time.monotonic()
        server.process.send_signal(signal.SIGTERM)
        code = server.process.wait(timeout=60)
        waited = time.monotonic() - started
    finally:
        server.terminate()
    # drain 1 s + the model's grace max(5, drain) s; before the fix, the 40 s stage held the exit
    assert waited < 1 + 5 + 4, f"exited {waited:.1f} s after SIGTERM"
    assert code == 1, server.log()
    assert "a stage stuck on a pool thread" in server.log()


# --- D5, D6, D9: hostile HTTP/2 against the gRPC port -------------------------------------------------
PROBE_CALLS = 4
GRPC_IDLE_S = 2.0
GRPC_MAX_CONNECTIONS = 40
HEALTH_CHECK = "/grpc.health.v1.Health/Check"


@pytest.fixture(scope="module")
def grpc_guarded_server(compact_weights):
    server = start_server(
        compact_weights,
        max_batch_size=2,
        max_batch_delay_ms=5,
        grpc_max_probe_calls=PROBE_CALLS,
        grpc_connection_idle_s=GRPC_IDLE_S,
        grpc_max_connections=GRPC_MAX_CONNECTIONS,
        http_header_timeout_s=HEADER_TIMEOUT_S,
    )
    yield server
    assert server.terminate() == 0, server.log()


def _raw(server) -> RawH2:
    connection = RawH2("127.0.0.1", server.grpc_port)
    connection.pump(0.2)  # the server's SETTINGS, acked
    return connection


def test_stalled_probe_messages_are_bounded_and_probes_still_answered(grpc_guarded_server):
    import threading

    server = grpc_guarded_server
    pid = server.process.pid
    calls, message = 24, 31 * 1024 * 1024  # each stops 1 KiB before the end of a 31 MiB Health/Check message
    before = rss_mib(pid)
    reset_peak_rss(pid)
    connections = [_raw(server) for _ in range(calls)]
    sent = [0] * calls

    def stall(index: int) -> None:
        connection = connections[index]
        stream = connection.new_stream()
        connection.send(frame(HEADERS, END_HEADERS, stream, grpc_request_headers(HEALTH_CHECK)))
        sent[index] = connection.send_message_prefix(stream, message, seconds=HEADER_TIMEOUT_S + 2)

    try:
        with HealthWatch(server) as watch:
            threads = [threading.Thread(target=stall, args=(index,)) for index in range(calls)]
            for thread in threads:
                thread.start()
            good_request(server)
            for thread in threads:
                thread.join(timeout=60)
        growth = rss_mib(pid, "VmHWM") - before
    finally:
        for connection in connections:
            connection.close()
    # Unbounded, 24 × 31 MiB (744 MiB) were taken in and held (+758 MiB measured); now at most PROBE_CALLS
    # messages are in receipt at once, each for at most the header timeout (+225 MiB measured on a loaded host,
    # where a timed-out message's buffer may outlive its successor's start: the slack is for that). By the same
    # arithmetic (31 MiB a message, ~100 MiB of overhead) it fails no cap and a cap of 7 or more, not one of 5-6.
    assert growth < PROBE_CALLS * 32 + 160, f"server RSS grew {growth:.0f} MiB; {sum(sent) >> 20} MiB were sent"
    watch.assert_responsive()
    assert "the request message did not arrive within" in server.log() or any(c.resets for c in connections)


def test_many_watch_streams_on_one_connection_are_refused_past_the_stream_limit(grpc_guarded_server):
    server = grpc_guarded_server
    pid = server.process.pid
    connection = _raw(server)
    before = rss_mib(pid)
    try:
        with HealthWatch(server) as watch:
            head = grpc_request_headers("/grpc.health.v1.Health/Watch")
            for _ in range(10):
                batch = b""
                for _ in range(500):
                    stream = connection.new_stream()  # an empty HealthCheckRequest, then the stream stays open
                    batch += frame(HEADERS, END_HEADERS, stream, head) + frame(DATA, END_STREAM, stream, bytes(5))
                connection.send(batch)
                connection.pump(0.05)
            seen, stable_since = -1, time.monotonic()
            while time.monotonic() - stable_since < 1.0 and not connection.closed:  # until the refusals stop coming
                connection.pump(0.1)
                if len(connection.resets) != seen:
                    seen, stable_since = len(connection.resets), time.monotonic()
            good_request(server)
        growth = rss_mib(pid) - before
    finally:
        connection.close()
    assert len(connection.resets) > 4000, f"only {len(connection.resets)} of 5000 streams refused"
    assert growth < 32, f"server RSS grew {growth:.0f} MiB under 5000 Watch streams on one connection"
    watch.assert_responsive()
    with grpc.insecure_channel(server.grpc_address) as channel:  # a real Watch is still answered
        updates = health_pb2_grpc.HealthStub(channel).Watch(health_pb2.HealthCheckRequest(service=""), timeout=10)
        assert next(updates).status == health_pb2.HealthCheckResponse.SERVING
        updates.cancel()


def test_a_message_over_the_size_limit_is_refused_and_logs_no_error(grpc_guarded_server):
    """grpc refuses it before our handler runs; the handler then found no message and tried to answer a call
    already ended: an ERROR with a traceback in the log for every oversize message a client sent."""
    server = grpc_guarded_server
    logged = len(server.log_path.read_bytes())
    with grpc.insecure_channel(server.grpc_address, options=[("grpc.max_send_message_length", -1)]) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        for _ in range(3):
            with pytest.raises(grpc.RpcError) as refused:
                stub.Complete(pb.CompleteRequest(image=bytes(33 << 20)), timeout=30)  # the limit is 32 MiB
            assert refused.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED, refused.value.details()
            assert "larger than max" in refused.value.details()
        assert stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=10).variant  # and it goes on serving
        no_message = channel.stream_unary(
            "/fishdreamer.v1.FishDreamer/Complete",
            request_serializer=pb.CompleteRequest.SerializeToString,
            response_deserializer=pb.CompleteResponse.FromString,
        )
        with pytest.raises(grpc.RpcError) as empty:  # a call we end ourselves is still answered with its reason
            no_message(iter(()), timeout=10)
        assert empty.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "no request message" in empty.value.details()
    time.sleep(0.5)
    since = server.log_path.read_bytes()[logged:].decode(errors="replace")
    assert "Traceback" not in since and " ERROR " not in since, since[-3000:]


def test_idle_grpc_connections_are_capped_and_closed(grpc_guarded_server):
    server = grpc_guarded_server
    fds_before = open_fds(server.process.pid)
    connections = [RawH2("127.0.0.1", server.grpc_port) for _ in range(GRPC_MAX_CONNECTIONS + 20)]
    try:
        with HealthWatch(server, grpc_health=False) as watch:
            deadline = time.monotonic() + GRPC_IDLE_S + 6
            while time.monotonic() < deadline and not all(c.closed for c in connections):
                for connection in connections:
                    connection.pump(0.0)
                time.sleep(0.1)
        closed = sum(c.closed for c in connections)
    finally:
        for connection in connections:
            connection.close()
    assert closed == len(connections), f"{len(connections) - closed} idle gRPC connections still open"
    assert open_fds(server.process.pid) <= fds_before + 5
    watch.assert_responsive()
    with grpc.insecure_channel(server.grpc_address) as channel:  # a real client is served again
        reply = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=10)
    assert reply.status == health_pb2.HealthCheckResponse.SERVING


def test_http2_rapid_reset_is_bounded(grpc_guarded_server):
    server = grpc_guarded_server
    pid = server.process.pid
    before = rss_mib(pid)
    head = grpc_request_headers(HEALTH_CHECK)
    reset = struct.pack(">I", CANCEL)
    with HealthWatch(server) as watch:
        for _ in range(2):  # two bursts of 50,000 HEADERS + RST_STREAM on one connection each
            connection = _raw(server)
            for _ in range(50):
                batch = b""
                for _ in range(1000):
                    stream = connection.new_stream()
                    batch += frame(HEADERS, END_HEADERS, stream, head) + frame(RST_STREAM, 0, stream, reset)
                if not connection.send(batch):
                    break
                connection.pump(0.0)
            connection.close()
        good_request(server)
        time.sleep(1.0)
    growth = rss_mib(pid) - before
    # Before grpc.max_concurrent_streams was set: +541 then +196 MiB more, never given back, health timing out.
    assert growth < 48, f"server RSS grew {growth:.0f} MiB under 100,000 rapid resets"
    watch.assert_responsive()


# --- D8: v2 JSON expansion ----------------------------------------------------------------------------
def test_v2_json_with_more_values_than_any_request_is_refused_unparsed(http_server):
    server = http_server
    pid = server.process.pid
    values = 1_100_000  # 6.6 MB of [[1.5],...]: parsed on the event loop, RSS +265 MiB and /healthz waiting 3 s
    document = (
        b'{"inputs":[{"name":"IMAGE","datatype":"BYTES","shape":[1],"data":["aGk="]},'
        b'{"name":"FOV_CIRCLE","datatype":"FP32","shape":['
        + str(values).encode()
        + b',1],"data":['
        + b",".join([b"[1.5]"] * values)
        + b"]}]}"
    )
    before = rss_mib(pid)
    reset_peak_rss(pid)
    with HealthWatch(server) as watch:
        good = ThreadPoolExecutor(1).submit(good_request, server)
        responses = [
            httpx.post(server.url + "/v2/models/fishdreamer/infer", content=document, timeout=60) for _ in range(3)
        ]
        good.result(timeout=60)
    growth = rss_mib(pid, "VmHWM") - before
    assert [r.status_code for r in responses] == [400] * 3, responses[0].text[:300]
    assert "send large tensors as binary data" in responses[0].json()["error"]
    assert growth < 64, f"server RSS grew {growth:.0f} MiB for an 8 MB JSON body"
    watch.assert_responsive()


# --- D9: a stream's read that fails after it was abandoned ---------------------------------------------
def test_an_abandoned_stream_read_that_fails_logs_no_unretrieved_error():
    from service.grpc.server import _until

    class ResetWhileCancelled:
        """A request iterator like grpc's when the stream is reset: cancelled mid-read, it raises instead."""

        def __aiter__(self):
            return self

        async def __anext__(self):
            try:
                await asyncio.sleep(3600)
            except asyncio.CancelledError:
                raise RuntimeError("the stream was reset") from None

    async def main() -> list[str]:
        errors: list[str] = []
        asyncio.get_running_loop().set_exception_handler(lambda _, context: errors.append(context["message"]))
        for _ in range(20):
            consumer = asyncio.ensure_future(_anext_of(_until(ResetWhileCancelled(), asyncio.Event())))
            await asyncio.sleep(0)
            consumer.cancel()  # the stream ends while a frame is being read
            await asyncio.gather(consumer, return_exceptions=True)
        await asyncio.sleep(0.05)
        import gc

        gc.collect()
        await asyncio.sleep(0)
        return errors

    errors = asyncio.run(main())
    assert not [e for e in errors if "never retrieved" in e], errors[:3]


async def _anext_of(iterator):
    return await anext(iterator)


# --- API keys presented twice, or with spaces -----------------------------------------------------------
def test_an_api_key_sent_twice_is_refused_and_surrounding_spaces_are_ignored(keyed_server):
    server = keyed_server
    twice = httpx.post(
        server.url + "/complete",
        content=GOOD_IMAGE,
        headers=httpx.Headers([("content-type", "image/png"), ("x-api-key", API_KEY), ("x-api-key", API_KEY)]),
        timeout=30,
    )
    assert twice.status_code == 401 and "more than once" in twice.json()["detail"]
    mixed = httpx.get(
        server.url + "/v1/model", headers={"x-api-key": "wrong", "authorization": f"Bearer {API_KEY}"}, timeout=30
    )
    assert mixed.status_code == 401  # X-API-Key is the one read when both forms are sent
    with grpc.insecure_channel(server.grpc_address) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        with pytest.raises(grpc.RpcError) as refused:
            stub.GetModelInfo(pb.GetModelInfoRequest(), metadata=(("x-api-key", API_KEY), ("x-api-key", API_KEY)))
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED and "more than once" in refused.value.details()
        spaced = stub.GetModelInfo(pb.GetModelInfoRequest(), metadata=(("x-api-key", f" {API_KEY}  "),), timeout=30)
        assert spaced.variant
    good_request(server, KEY)
