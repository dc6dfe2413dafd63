"""fishdreamer-client (client/) against real servers over HTTP and gRPC, its error table, and the client alone.

The shared server answers the read-only calls; one guarded server (API key, TLS on both ports, a queue of one
and a first batch that hangs) shows the key, the certificates and the back-off on a full queue.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import fishdreamer_client as fc
import httpx
import numpy as np
import pytest
from fishdreamer_client.errors import SERVICE_ERRORS, error_from_grpc, error_from_http
from PIL import Image

from model.fov import inside_circle_mask
from model.frame import FovCircle as ModelFovCircle
from service.core.errors import ErrorCode, ServiceError
from service.grpc.status import GRPC_STATUS, abort_with
from service.http.handling import HTTP_STATUS, error_response
from tests.service_support import REPO, fisheye_frame, fisheye_png, self_signed, start_server, wait_until

API_KEY = "client-test-key"
TRANSPORTS = ("http", "grpc")


def client_for(server, transport: str, **kw) -> fc.HttpClient | fc.GrpcClient:
    return fc.HttpClient(server.url, **kw) if transport == "http" else fc.GrpcClient(server.grpc_address, **kw)


@pytest.fixture(scope="module")
def guarded(compact_weights, tmp_path_factory):
    cert, key = self_signed(tmp_path_factory.mktemp("client-tls"), "server")
    server = start_server(
        compact_weights,
        api_key=API_KEY,
        http_tls_cert=cert,
        http_tls_key=key,
        grpc_tls_cert=cert,
        grpc_tls_key=key,
        max_batch_size=1,
        max_batch_delay_ms=0,
        max_queue=1,
        fault_injection="hang@1:10",  # the first batch holds the queue's one place for 10 s: time for two refusals
    )
    server.cert = cert
    yield server
    assert server.terminate() == 0, server.log()


# --- a real server, both transports ---------------------------------------------------------------
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_complete_returns_typed_outputs_with_the_observed_pixels_kept(shared_server, transport):
    observed, _ = fisheye_frame((96, 80), seed=41)
    with client_for(shared_server, transport) as client:
        completion = client.complete(observed, include_confidence=True, include_source=True)
    assert isinstance(completion.metrics, fc.FrameMetrics) and isinstance(completion.metrics.timings_ms, fc.Timings)
    assert (completion.width, completion.height) == (96, 80)
    assert completion.metrics.fov_source == "detected" and completion.metrics.batch_size >= 1
    image = completion.completed_image
    assert image.shape == (80, 96, 3) and image.dtype == np.uint8
    circle = ModelFovCircle(**vars(completion.fov_circle))
    inside = inside_circle_mask(circle, 96, 80)
    kept = completion.source_map == 0
    assert inside.mean() > 0.3
    np.testing.assert_array_equal(image[kept], observed[kept])
    # every pixel inside the circle is kept but border-dark ones within a pixel of it (model.fov)
    clear = inside_circle_mask(ModelFovCircle(circle.cx, circle.cy, circle.r - 1), 96, 80)
    assert (kept <= inside).all() and kept[clear].all()
    assert completion.labels.shape == (80, 96) and set(np.unique(completion.labels)) <= {*range(19), 255}
    assert completion.confidence.dtype == np.float32 and 0 <= completion.confidence.min() <= 1
    assert set(np.unique(completion.source_map)) <= {0, 1, 2}
    assert sum(vars(completion.metrics.source_fractions).values()) == pytest.approx(1, abs=1e-6)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_given_fov_circle_and_model_info_and_health(shared_server, transport):
    with client_for(shared_server, transport) as client:
        completion = client.complete(fisheye_png((72, 64), seed=42), fov_circle=(36, 32, 30))
        info = client.model_info()
        health = client.health()
    assert completion.fov_circle == fc.FovCircle(36.0, 32.0, 30.0) and completion.metrics.fov_source == "given"
    assert info.variant == "fishdreamer-compact" and info.num_classes == len(info.classes) == 20  # 19 + void
    assert info.classes[-1].train_id == 255 and len(info.classes[0].color) == 3
    assert health.live and health.ready


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_stream_completes_every_frame_and_reports_a_bad_frame_without_stopping(shared_server, transport):
    frames = [(f"frame-{i}", fisheye_png((64, 64), seed=50 + i)) for i in range(5)] + [("broken", b"not an image")]
    with client_for(shared_server, transport) as client:
        results = {result.frame_id: result for result in client.stream(frames, window=2)}
    assert set(results) == {frame_id for frame_id, _ in frames}
    assert all(results[f"frame-{i}"].ok for i in range(5))
    broken = results["broken"]
    assert not broken.ok and isinstance(broken.error, fc.InvalidRequestError) and broken.error.code == "invalid_image"
    completed = {results[f"frame-{i}"].completion.completed_image.tobytes() for i in range(5)}
    assert len(completed) == 5  # each result is its own frame's


@pytest.mark.timeout(60)  # the failure this guards against was a stream that waited for ever
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_caller_mistake_in_a_stream_raises_at_once_instead_of_hanging(shared_server, transport):
    def failing_camera():
        yield "frame-0", fisheye_png((64, 64), seed=70)
        try:
            raise OSError("usb reset")
        except OSError as cause:
            raise RuntimeError("camera went away") from cause

    with client_for(shared_server, transport) as client:
        with pytest.raises(TypeError, match=r"\(frame_id, image\) pairs, got bytes"):
            list(client.stream([fisheye_png((64, 64), seed=71)]))  # a bare image, not a pair
        with pytest.raises(TypeError, match="must be uint8"):
            list(client.stream([("floats", np.zeros((64, 64, 3)))]))
        with pytest.raises(RuntimeError, match="camera went away") as raised:
            list(client.stream(failing_camera()))
        assert isinstance(raised.value.__cause__, OSError)  # the caller sees why, not the cancelled call
        with pytest.raises(TypeError, match="got a tuple of 3"):
            list(client.stream([("a", fisheye_png((64, 64), seed=71), "extra")]))
        assert all(r.ok for r in client.stream([("after", fisheye_png((64, 64), seed=72))]))  # the client still works


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_repeated_frame_id_gets_every_frame_answered(shared_server, transport):
    """Frame ids are the caller's: a camera that restarts its counter repeats them. Each frame still gets its
    own result (over gRPC the answers were keyed by id: a repeat leaked a window slot and hung the stream)."""
    frames = [("same", fisheye_png((64 + 8 * i, 64), seed=80 + i)) for i in range(6)]  # told apart by width
    with client_for(shared_server, transport) as client:
        results = list(client.stream(frames, window=3))
    assert [r.frame_id for r in results] == ["same"] * 6 and all(r.ok for r in results), results
    assert sorted(r.completion.width for r in results) == [64 + 8 * i for i in range(6)]  # each frame once


def test_the_async_clients_complete_and_stream(shared_server):
    async def run() -> list[str]:
        seen = []
        async with (
            fc.connect_async(shared_server.url) as http,
            fc.connect_async(f"grpc://{shared_server.grpc_address}") as grpc_client,
        ):
            both = await asyncio.gather(http.complete(fisheye_png(seed=60)), grpc_client.complete(fisheye_png(seed=60)))
            assert both[0].completed_image.tobytes() == both[1].completed_image.tobytes()
            async for result in grpc_client.stream(((str(i), fisheye_png(seed=61 + i)) for i in range(3)), window=1):
                assert result.ok, result.error
                seen.append(result.frame_id)
        return seen

    assert sorted(asyncio.run(run())) == ["0", "1", "2"]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_service_errors_arrive_as_exceptions_with_the_service_code(shared_server, transport):
    photo = np.random.default_rng(3).integers(40, 220, (64, 80, 3), dtype=np.uint8)  # no fisheye border
    with client_for(shared_server, transport) as client:
        with pytest.raises(fc.InvalidRequestError) as invalid:
            client.complete(b"\x89PNG\r\n\x1a\nnot really")
        with pytest.raises(fc.InvalidRequestError) as refused:
            client.complete(photo, require_fov=True)
        with pytest.raises(fc.InvalidRequestError) as circle:
            client.complete(fisheye_png(seed=62), fov_circle=(10, 10, -5))
    assert invalid.value.code == "invalid_image" and "image" in invalid.value.message
    assert refused.value.code == "fov_not_found" and "require_fov" in refused.value.message
    assert circle.value.code == "invalid_fov_circle"
    assert invalid.value.status == (400 if transport == "http" else "INVALID_ARGUMENT")


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_an_unreachable_server_is_unavailable_not_a_hang(transport):
    from tests.service_support import free_port

    port = free_port()
    target = f"http://127.0.0.1:{port}" if transport == "http" else f"127.0.0.1:{port}"
    with fc.connect(target, timeout=5, retry=fc.Retry(attempts=2, backoff_s=0.05)) as client:
        with pytest.raises(fc.UnavailableError) as failed:
            client.complete(fisheye_png(seed=63))
        health = client.health(timeout=2)
    assert failed.value.code == "unreachable" and failed.value.retryable
    assert not health.live and not health.ready


# --- the guarded server: key, TLS, a full queue -------------------------------------------------
def test_a_full_queue_is_retried_after_the_servers_retry_after(guarded):
    """While the first batch hangs with the queue's one place taken, both transports meet a full queue."""

    def hold_the_queue() -> None:
        headers = {"content-type": "image/png", "x-api-key": API_KEY}
        httpx.post(guarded.url + "/complete", content=fisheye_png(seed=64), headers=headers, verify=guarded.verify)

    retries: dict[str, list[tuple[str, float, float | None]]] = {transport: [] for transport in TRANSPORTS}
    completions = {}

    def complete(transport: str) -> None:
        def note(error: fc.FishDreamerError, _retry: int, delay: float) -> None:
            retries[transport].append((error.code, delay, error.retry_after_s))

        retry = fc.Retry(attempts=30, backoff_s=0.05)
        access = {"api_key": API_KEY, "tls_ca": guarded.cert, "retry": retry, "on_retry": note}
        with client_for(guarded, transport, **access) as client:
            completions[transport] = client.complete(fisheye_png(seed=65))

    holder = threading.Thread(target=hold_the_queue)
    holder.start()
    try:
        wait_until(lambda: "injected fault: batch 1 hangs" in guarded.log(), 30)
        impatient = fc.HttpClient(guarded.url, api_key=API_KEY, tls_ca=guarded.cert, retry=fc.NO_RETRY)
        with impatient, pytest.raises(fc.UnavailableError) as full:
            impatient.complete(fisheye_png(seed=66))
        callers = [threading.Thread(target=complete, args=(transport,)) for transport in TRANSPORTS]
        for caller in callers:
            caller.start()
        for caller in callers:
            caller.join()
    finally:
        holder.join()
    assert full.value.code == "queue_full" and full.value.status == 429 and full.value.retry_after_s >= 1
    assert {transport: completion.width for transport, completion in completions.items()} == {"http": 96, "grpc": 96}
    for transport, seen in retries.items():
        assert seen and {code for code, _, _ in seen} == {"queue_full"}, (transport, seen)
        assert all(delay >= (after or 0) for _, delay, after in seen), seen  # Retry-After / retry-after-s honoured


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_the_api_key_and_the_servers_certificate(guarded, transport):
    anonymous = client_for(guarded, transport, tls_ca=guarded.cert)
    with anonymous, pytest.raises(fc.AuthenticationError) as refused:
        anonymous.complete(fisheye_png(seed=66))
    assert refused.value.code == "unauthenticated" and not refused.value.retryable
    with client_for(guarded, transport, tls_ca=guarded.cert, api_key=API_KEY) as client:
        assert client.complete(fisheye_png(seed=66)).metrics.fov_source == "detected"


# --- the error table: every code the service emits ------------------------------------------------
def test_the_client_knows_every_error_code_of_the_service():
    assert set(SERVICE_ERRORS) == {code.value for code in ErrorCode}


@pytest.mark.parametrize("code", list(ErrorCode))
def test_every_error_code_maps_to_its_exception_over_http(code):
    """The server's own error_response() (the bytes it sends) read back by the client."""
    retry_after = 3.0 if code in (ErrorCode.QUEUE_FULL, ErrorCode.NOT_READY) else None
    response = error_response(ServiceError(code, f"what went wrong: {code.value}", retry_after), request_id="r1")
    error = error_from_http(response.status_code, httpx.Headers(response.headers), json.loads(response.body))
    assert type(error) is SERVICE_ERRORS[code.value] and error.code == code.value
    assert error.message == f"what went wrong: {code.value}" and error.status == HTTP_STATUS[code]
    assert error.retryable == (retry_after is not None)
    assert error.retry_after_s == (retry_after if HTTP_STATUS[code] in (429, 503) else None)
    assert error.request_id == "r1"


class _CallEnd(Exception):
    pass


class _RecordingContext:
    """Stands in for grpc.aio's ServicerContext (none exists outside a call): keeps what abort_with sets."""

    def set_trailing_metadata(self, metadata) -> None:
        self.trailing = metadata

    async def abort(self, status, details) -> None:
        self.status, self.details = status, details
        raise _CallEnd


@pytest.mark.parametrize("code", list(ErrorCode))
def test_every_error_code_maps_to_its_exception_over_grpc(code):
    """The server's abort_with() (status, details, trailing metadata) read back by the client."""
    retry_after = 3.0 if code in (ErrorCode.QUEUE_FULL, ErrorCode.NOT_READY) else None
    context = _RecordingContext()
    with pytest.raises(_CallEnd):
        asyncio.run(abort_with(context, ServiceError(code, f"what went wrong: {code.value}", retry_after), "r2"))
    error = error_from_grpc(context.status.name, context.details, context.trailing)
    assert type(error) is SERVICE_ERRORS[code.value] and error.code == code.value
    assert error.message.startswith(f"what went wrong: {code.value}") and error.status == GRPC_STATUS[code].name
    assert error.retryable == (retry_after is not None) and error.retry_after_s == retry_after
    assert error.request_id == "r2"


def test_grpc_statuses_without_the_services_code_still_map():
    assert error_from_grpc("UNAVAILABLE", "connection refused").code == "unreachable"
    too_large = error_from_grpc("RESOURCE_EXHAUSTED", "Received message larger than max (5 vs. 4)")
    assert isinstance(too_large, fc.InvalidRequestError) and not too_large.retryable
    assert isinstance(error_from_grpc("DEADLINE_EXCEEDED", "Deadline Exceeded"), fc.DeadlineExceededError)


# --- the client alone -----------------------------------------------------------------------------
ALONE = """
import importlib.util, json, sys
import numpy as np
from PIL import Image
import fishdreamer_client as fc
photo = np.asarray(Image.open(sys.argv[1]).convert("RGB"))
absent = [name for name in ("torch", "service", "model", "fastapi", "onnxruntime") if importlib.util.find_spec(name)]
out = {"absent_found": absent}
for target in sys.argv[2:]:
    with fc.connect(target) as client:
        completion = client.complete(sys.argv[1])
        c = completion.fov_circle
        yy, xx = np.mgrid[0 : photo.shape[0], 0 : photo.shape[1]]
        inside = (xx + 0.5 - c.cx) ** 2 + (yy + 0.5 - c.cy) ** 2 <= (c.r - 1) ** 2  # clear of the rim
        out[target.split(":")[0]] = {
            "kept": bool((completion.completed_image[inside] == photo[inside]).all()),
            "shape": list(completion.completed_image.shape),
            "labels": list(completion.labels.shape),
            "fov_source": completion.metrics.fov_source,
        }
print(json.dumps(out))
"""


def _real_fisheye_photo(path: Path) -> None:
    """scikit-image's astronaut (an evaluation photo), 192 px, outside an inscribed circle black."""
    import skimage.data

    photo = np.asarray(Image.fromarray(skimage.data.astronaut()).resize((192, 192), Image.BILINEAR))
    yy, xx = np.mgrid[0:192, 0:192]
    inside = (xx + 0.5 - 96) ** 2 + (yy + 0.5 - 96) ** 2 <= 86**2
    buffer = io.BytesIO()
    Image.fromarray(np.where(inside[..., None], photo, 0).astype(np.uint8)).save(buffer, format="PNG")
    path.write_bytes(buffer.getvalue())


def test_the_client_wheel_alone_in_a_fresh_venv_completes_a_real_photo(tmp_path, shared_server):
    """Built from client/, installed from requirements/client.lock (pip's cache; no torch) beside nothing else."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    run = {"check": True, "capture_output": True, "text": True, "env": env, "timeout": 300}
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), "client/"],
        cwd=REPO,
        **run,
    )
    (wheel,) = wheels.glob("fishdreamer_client-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], **run)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    subprocess.run([*pip, "--require-hashes", "--no-deps", "--only-binary", ":all:", "-r", "requirements/client.lock"],
                   cwd=REPO, **run)  # fmt: skip
    subprocess.run([*pip, "--no-deps", str(wheel)], **run)
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "check"], **run)
    photo = tmp_path / "astronaut_fisheye.png"
    _real_fisheye_photo(photo)
    done = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-c",
            ALONE,
            str(photo),
            shared_server.url,
            f"grpc://{shared_server.grpc_address}",
        ],
        cwd=tmp_path,  # not the repository: nothing of the server is importable from here
        **run,
    )
    answer = json.loads(done.stdout)
    assert answer["absent_found"] == [], f"the client venv holds {answer['absent_found']}"
    for transport in ("http", "grpc"):
        assert answer[transport] == {
            "kept": True,
            "shape": [192, 192, 3],
            "labels": [192, 192],
            "fov_source": "detected",
        }


# --- a frame over the gRPC message limit ----------------------------------------------------------
def _noise_png(side: int, seed: int) -> bytes:
    """Random RGB noise as PNG: it does not compress, so the file is about side² × 3 bytes."""
    noise = np.random.default_rng(seed).integers(0, 256, (side, side, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(noise).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def test_a_grpc_stream_fails_a_frame_over_the_message_limit_alone(shared_server, tmp_path):
    """A message over the server's max_body_bytes ends the whole call in grpc core; the client refuses that frame
    before sending it (a file from its size alone), so it gets its own error and the other frames complete."""
    from tests.service_support import SHARED_MAX_BODY

    oversize = _noise_png(700, seed=90)
    assert len(oversize) > SHARED_MAX_BODY
    big_file = tmp_path / "big.png"
    with big_file.open("wb") as handle:  # sparse: never read, refused from its size
        handle.truncate(SHARED_MAX_BODY + 1)
    frames = [("big-bytes", oversize)]
    frames += [(f"frame-{i}", fisheye_png((64, 64), seed=91 + i)) for i in range(4)]
    frames.insert(2, ("big-file", big_file))
    with fc.GrpcClient(shared_server.grpc_address, max_message_bytes=SHARED_MAX_BODY) as client:
        results = {result.frame_id: result for result in client.stream(frames, window=2)}
        with pytest.raises(fc.InvalidRequestError) as unary:
            client.complete(oversize)
    assert set(results) == {frame_id for frame_id, _ in frames}
    assert all(results[f"frame-{i}"].ok for i in range(4)), results
    for frame_id in ("big-bytes", "big-file"):
        error = results[frame_id].error
        assert isinstance(error, fc.InvalidRequestError) and not error.retryable, (frame_id, error)
        assert (error.code, error.status, results[frame_id].attempts) == ("message_too_large", "RESOURCE_EXHAUSTED", 1)
        assert f"limit of {SHARED_MAX_BODY} bytes" in error.message
    assert str(big_file) in results["big-file"].error.message
    assert unary.value.code == "message_too_large"
    with pytest.raises(ValueError, match="max_message_bytes"):
        fc.AsyncGrpcClient(shared_server.grpc_address, max_message_bytes=0)


def test_batch_writes_every_frame_but_the_one_over_the_message_limit(shared_server, tmp_path):
    from tests.service_support import SHARED_MAX_BODY

    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a_big.png").write_bytes(_noise_png(700, seed=95))  # first: it used to end the stream for all
    for i in range(3):
        (frames / f"frame_{i}.png").write_bytes(fisheye_png((64, 64), seed=96 + i))
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_") or k == "FISHDREAMER_CACHE"}
    done = subprocess.run(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())", "batch", str(frames),
         "--grpc", shared_server.grpc_address, "--max-message-bytes", str(SHARED_MAX_BODY)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 1, done.stdout + done.stderr  # a frame failed; the others are written
    assert "3/4 frames completed" in done.stdout and "failed a_big.png" in done.stdout, done.stdout
    import csv

    with (frames / "completed" / "metrics.csv").open(newline="") as handle:
        rows = {row["frame"]: row for row in csv.DictReader(handle)}
    assert {name: row["status"] for name, row in rows.items()} == {
        "a_big.png": "failed",
        **{f"frame_{i}.png": "ok" for i in range(3)},
    }
    assert rows["a_big.png"]["error"].startswith("RESOURCE_EXHAUSTED message_too_large: the file "), rows
    assert all((frames / "completed" / f"frame_{i}_completed.png").is_file() for i in range(3))


def test_a_stream_whose_message_is_over_the_limit_logs_no_server_error(shared_server):
    """grpc core ends such a call itself; the handler saw its request stream end and its status send failed,
    which grpc.aio logged as an ERROR with a traceback (in about a third of the calls)."""
    import grpc
    from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
    from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
    from fishdreamer_client.grpc_transport import CHANNEL_OPTIONS

    from tests.service_support import SHARED_MAX_BODY

    oversize = pb.StreamFrame(frame_id="big", request=pb.CompleteRequest(image=os.urandom(SHARED_MAX_BODY + 1024)))
    logged_before = shared_server.log_path.stat().st_size

    async def send_oversize(times: int) -> list[str]:
        codes = []
        async with grpc.aio.insecure_channel(shared_server.grpc_address, options=CHANNEL_OPTIONS) as channel:
            stub = pb_grpc.FishDreamerStub(channel)
            for _ in range(times):
                call = stub.CompleteStream()
                try:
                    await call.write(oversize)
                    await call.done_writing()
                    async for _ in call:
                        pass
                except grpc.aio.AioRpcError as exc:
                    codes.append(exc.code().name)
        return codes

    assert asyncio.run(send_oversize(12)) == ["RESOURCE_EXHAUSTED"] * 12
    with fc.GrpcClient(shared_server.grpc_address) as client:  # the server still serves
        assert client.complete(fisheye_png((64, 64), seed=99)).width == 64
    with shared_server.log_path.open("rb") as log:
        log.seek(logged_before)
        logged = log.read().decode(errors="replace")
    assert "ERROR" not in logged and "Traceback" not in logged, logged


def test_grpc_ended_call_errors_are_logged_as_one_warning_line(caplog):
    import logging

    from grpc._cython.cygrpc import ExecuteBatchError

    from service.grpc.server import ENDED_CALL_LOG_FILTER, GRPC_AIO_LOGGER

    grpc_log = logging.getLogger(GRPC_AIO_LOGGER)
    installed = ENDED_CALL_LOG_FILTER in grpc_log.filters  # by a GrpcFrontEnd in this process
    grpc_log.addFilter(ENDED_CALL_LOG_FILTER)
    try:
        with caplog.at_level(logging.INFO, logger=GRPC_AIO_LOGGER):
            try:
                raise ExecuteBatchError('Failed "execute_batch": (SendStatusFromServerOperation,)')
            except ExecuteBatchError:
                grpc_log.exception("ExecuteBatchError raised in core by servicer method [/x.Y/CompleteStream]")
            try:
                raise RuntimeError("a real bug")
            except RuntimeError:
                grpc_log.exception("Unexpected [RuntimeError] raised by servicer method [/x.Y/Complete]")
    finally:
        if not installed:
            grpc_log.removeFilter(ENDED_CALL_LOG_FILTER)
    ended, bug = caplog.records
    assert ended.levelname == "WARNING" and ended.exc_info is None
    assert ended.getMessage().startswith("/x.Y/CompleteStream: the call had ended in grpc core")
    assert bug.levelname == "ERROR" and bug.exc_info is not None  # anything else is left as grpc logged it
