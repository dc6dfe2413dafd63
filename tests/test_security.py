"""Security of a real ``fishdreamer serve``: API key (HTTP) and metadata token (gRPC), gRPC TLS,
limits enforced before decoding, and weights loading that never unpickles code.

The container's non-root user is pinned by ``tests/test_container.py::test_image_runs_as_an_unprivileged_user``.
"""

from __future__ import annotations

import ast
import os
import re
import select
import socket
import ssl
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import grpc
import httpx
import pytest
import torch
from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb
from fishdreamer_client.grpc_gen import fishdreamer_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service.grpc.server import CLIENT_OPTIONS
from tests.service_support import (
    REPO,
    assert_observed_pixels_kept,
    fisheye_png,
    free_port,
    self_signed,
    start_server,
)

API_KEY = "test-key-0123456789abcdef"
PNG = {"content-type": "image/png"}
MAX_BODY = 1024 * 1024
MAX_PIXELS = 512 * 512


@pytest.fixture(scope="module")
def certificates(tmp_path_factory) -> dict[str, Path]:
    directory = tmp_path_factory.mktemp("tls")
    cert, key = self_signed(directory, "server")
    stranger, _ = self_signed(directory, "stranger")
    return {"cert": cert, "key": key, "stranger": stranger}


@pytest.fixture(scope="module")
def guarded(compact_weights, certificates):
    """A server with an API key and gRPC over TLS."""
    server = start_server(
        compact_weights,
        max_batch_size=2,
        max_batch_delay_ms=5,
        api_key=API_KEY,
        grpc_tls_cert=certificates["cert"],
        grpc_tls_key=certificates["key"],
    )
    yield server
    assert server.terminate() == 0, server.log()


@pytest.fixture(scope="module")
def tls_channel(guarded, certificates):
    credentials = grpc.ssl_channel_credentials(root_certificates=certificates["cert"].read_bytes())
    with grpc.secure_channel(guarded.grpc_address, credentials, options=CLIENT_OPTIONS) as channel:
        yield channel


# --- API key, HTTP --------------------------------------------------------------------------------
def test_http_without_or_with_a_wrong_key_is_401(guarded):
    image = fisheye_png((64, 56), seed=800)
    missing = httpx.post(guarded.url + "/complete", content=image, headers=PNG, timeout=30)
    assert missing.status_code == 401
    assert missing.json()["error"] == "unauthenticated" and "X-API-Key" in missing.json()["detail"]
    assert missing.headers["www-authenticate"].startswith("Bearer")
    wrong = httpx.post(guarded.url + "/complete", content=image, headers={**PNG, "x-api-key": API_KEY[:-1]}, timeout=30)
    assert wrong.status_code == 401 and "not valid" in wrong.json()["detail"]
    for path in ("/v1/model", "/metrics", "/no-such-route"):  # protected unless listed open
        assert httpx.get(guarded.url + path, timeout=10).status_code == 401, path


@pytest.mark.parametrize("header", ["x-api-key", "authorization"])
def test_http_with_the_key_is_served(guarded, header):
    image = fisheye_png((64, 56), seed=801)
    value = API_KEY if header == "x-api-key" else f"Bearer {API_KEY}"
    response = httpx.post(guarded.url + "/complete", content=image, headers={**PNG, header: value}, timeout=60)
    assert response.status_code == 200, response.text
    assert_observed_pixels_kept(response.json(), image)


def test_probes_and_docs_stay_open_and_refusals_are_counted(guarded):
    for path in ("/healthz", "/readyz", "/openapi.json", "/docs"):
        assert httpx.get(guarded.url + path, timeout=10).status_code == 200, path
    exposition = httpx.get(guarded.url + "/metrics", headers={"x-api-key": API_KEY}, timeout=10).text
    assert re.search(r'fishdreamer_requests_total\{route="POST unmatched",status="401"\} [1-9]', exposition)


def test_http_key_is_checked_before_the_body_is_read(guarded):
    # Headers announcing 50 MB, then nothing: the 401 must come without waiting for the body.
    with socket.create_connection(("127.0.0.1", guarded.http_port), timeout=10) as sock:
        sock.sendall(
            b"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 50000000\r\n\r\n"
        )
        assert sock.recv(4096).startswith(b"HTTP/1.1 401")


# --- metadata token and TLS, gRPC -----------------------------------------------------------------
def test_grpc_without_or_with_a_wrong_token_is_unauthenticated(tls_channel):
    stub = pb_grpc.FishDreamerStub(tls_channel)
    request = pb.CompleteRequest(image=fisheye_png((64, 56), seed=802))
    for metadata in ((), (("authorization", "Bearer nope"),), (("x-api-key", API_KEY + "x"),)):
        with pytest.raises(grpc.RpcError) as raised:
            stub.Complete(request, metadata=metadata, timeout=30)
        assert raised.value.code() is grpc.StatusCode.UNAUTHENTICATED, metadata
        assert "authorization: Bearer" in raised.value.details()
    with pytest.raises(grpc.RpcError) as raised:
        stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=30)
    assert raised.value.code() is grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.RpcError) as raised:
        list(stub.CompleteStream(iter([pb.StreamFrame(frame_id="a", request=request)]), timeout=30))
    assert raised.value.code() is grpc.StatusCode.UNAUTHENTICATED


@pytest.mark.parametrize(
    "metadata", [("authorization", f"Bearer {API_KEY}"), ("x-api-key", API_KEY)], ids=["bearer", "x-api-key"]
)
def test_grpc_with_the_token_over_tls_is_served(tls_channel, metadata):
    stub = pb_grpc.FishDreamerStub(tls_channel)
    image = fisheye_png((64, 56), seed=803)
    response = stub.Complete(pb.CompleteRequest(image=image), metadata=(metadata,), timeout=60)
    assert (response.width, response.height) == (64, 56)
    frames = iter([pb.StreamFrame(frame_id="f", request=pb.CompleteRequest(image=image))])
    (result,) = list(stub.CompleteStream(frames, metadata=(metadata,), timeout=60))
    assert result.frame_id == "f" and result.WhichOneof("outcome") == "result"


def test_grpc_health_stays_open_for_probes(tls_channel):
    health = health_pb2_grpc.HealthStub(tls_channel).Check(health_pb2.HealthCheckRequest(service=""), timeout=10)
    assert health.status == health_pb2.HealthCheckResponse.SERVING


def test_grpc_tls_refuses_plaintext_and_unknown_certificates(guarded, certificates):
    request = pb.CompleteRequest(image=fisheye_png((64, 56), seed=804))
    metadata = (("x-api-key", API_KEY),)
    with grpc.insecure_channel(guarded.grpc_address) as plaintext, pytest.raises(grpc.RpcError) as raised:
        pb_grpc.FishDreamerStub(plaintext).Complete(request, metadata=metadata, timeout=10)
    assert raised.value.code() is grpc.StatusCode.UNAVAILABLE
    stranger = grpc.ssl_channel_credentials(root_certificates=certificates["stranger"].read_bytes())
    with grpc.secure_channel(guarded.grpc_address, stranger) as channel, pytest.raises(grpc.RpcError) as raised:
        pb_grpc.FishDreamerStub(channel).Complete(request, metadata=metadata, timeout=10)
    assert raised.value.code() is grpc.StatusCode.UNAVAILABLE


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_") or k == "FISHDREAMER_CACHE"}
    environment.update(env or {})
    return subprocess.run(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())", *args],
        cwd=REPO,
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_cli_clients_present_the_key_and_trust_the_certificate(guarded, certificates, tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for seed in (806, 807):
        (frames / f"f{seed}.png").write_bytes(fisheye_png((64, 56), seed=seed))
    image, tls = frames / "f806.png", ["--tls-ca", str(certificates["cert"])]
    refused = _cli("complete", str(image), "--grpc", guarded.grpc_address, *tls, "--out-dir", str(tmp_path / "no"))
    assert refused.returncode == 2 and "UNAUTHENTICATED" in refused.stderr, refused.stderr
    by_grpc = _cli(
        "complete",
        str(image),
        "--grpc",
        guarded.grpc_address,
        *tls,
        "--api-key",
        API_KEY,
        "--out-dir",
        str(tmp_path / "grpc"),
    )
    assert by_grpc.returncode == 0, by_grpc.stderr
    assert (tmp_path / "grpc" / "f806_completed.png").is_file()
    by_http = _cli(
        "complete",
        str(image),
        "--url",
        guarded.url,
        "--out-dir",
        str(tmp_path / "http"),
        env={"FISHDREAMER_API_KEY": API_KEY},
    )  # the key from the environment
    assert by_http.returncode == 0, by_http.stderr
    streamed = _cli(
        "batch",
        str(frames),
        "--grpc",
        guarded.grpc_address,
        *tls,
        "--api-key",
        API_KEY,
        "--out",
        str(tmp_path / "batch"),
    )
    assert streamed.returncode == 0 and "2/2 frames completed" in streamed.stdout, streamed.stderr[-2000:]


def _serve_exit(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_") or k == "FISHDREAMER_CACHE"}
    return subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from service.cli import main; sys.exit(main())",
            "serve",
            "--http-port",
            str(free_port()),
            "--grpc-port",
            str(free_port()),
            "--device",
            "cpu",
            *args,
        ],
        cwd=REPO,
        env=environment,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_https_serves_with_the_certificate_and_refuses_plaintext(compact_weights, certificates, tmp_path):
    server = start_server(
        compact_weights,
        max_batch_size=2,
        max_batch_delay_ms=5,
        http_tls_cert=certificates["cert"],
        http_tls_key=certificates["key"],
    )
    try:
        assert server.url.startswith("https://")
        image = fisheye_png((64, 56), seed=812)
        served = httpx.post(server.url + "/complete", content=image, headers=PNG, timeout=60, verify=server.verify)
        assert served.status_code == 200, served.text
        assert_observed_pixels_kept(served.json(), image)
        with pytest.raises(httpx.ConnectError):  # a certificate nobody vouched for is refused by the client
            httpx.get(
                server.url + "/readyz",
                timeout=10,
                verify=ssl.create_default_context(cafile=str(certificates["stranger"])),
            )
        with pytest.raises(httpx.HTTPError):  # plaintext HTTP gets no answer from a TLS socket
            httpx.get(server.url.replace("https://", "http://") + "/readyz", timeout=10)
        # The CLI client trusts the server certificate with --tls-ca, as it does for gRPC.
        frame = tmp_path / "https.png"
        frame.write_bytes(image)
        result = _cli(
            "complete",
            str(frame),
            "--url",
            server.url,
            "--tls-ca",
            str(certificates["cert"]),
            "--out-dir",
            str(tmp_path / "out"),
        )
        assert result.returncode == 0, result.stderr
        assert (tmp_path / "out" / "https_completed.png").is_file()
    finally:
        assert server.terminate() == 0, server.log()


def test_a_tls_ca_that_is_not_pem_is_a_one_line_error(tmp_path):
    frame, bogus = tmp_path / "frame.png", tmp_path / "ca.pem"
    frame.write_bytes(fisheye_png((64, 56), seed=813))
    bogus.write_text("not a certificate\n")
    result = _cli("complete", str(frame), "--grpc", f"127.0.0.1:{free_port()}", "--tls-ca", str(bogus))
    assert result.returncode == 2, result.stderr
    assert "is not a PEM certificate" in result.stderr and "Traceback" not in result.stderr, result.stderr


@pytest.mark.parametrize("transport", ["http", "grpc"])
def test_a_key_that_does_not_fit_the_certificate_is_refused_at_start(
    compact_weights, certificates, tmp_path, transport
):
    wrong_key = tmp_path / "other.key"
    self_signed(tmp_path, "other")  # writes other.crt and other.key: a valid key, not the certificate's
    result = _serve_exit(
        [
            "--weights",
            str(compact_weights),
            f"--{transport}-tls-cert",
            str(certificates["cert"]),
            f"--{transport}-tls-key",
            str(wrong_key),
        ]
    )
    assert result.returncode == 2, result.stderr
    assert f"cannot use --{transport}-tls-cert" in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_half_a_tls_configuration_is_refused_at_start(compact_weights, certificates, tmp_path):
    result = _serve_exit(["--weights", str(compact_weights), "--grpc-tls-cert", str(certificates["cert"])])
    assert result.returncode == 2 and "both grpc_tls_cert and grpc_tls_key" in result.stderr, result.stderr
    result = _serve_exit(
        [
            "--weights",
            str(compact_weights),
            "--grpc-tls-cert",
            str(tmp_path / "missing.crt"),
            "--grpc-tls-key",
            str(certificates["key"]),
        ]
    )
    assert result.returncode == 2 and "grpc_tls_cert" in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1  # one actionable line, no traceback


# --- limits before decoding (auth off: the default) -----------------------------------------------
@pytest.fixture(scope="module")
def limited(compact_weights):
    server = start_server(
        compact_weights, max_batch_size=2, max_batch_delay_ms=5, max_body_bytes=MAX_BODY, max_pixels=MAX_PIXELS
    )
    yield server
    assert server.terminate() == 0, server.log()


def test_auth_is_off_by_default(limited):
    response = httpx.post(limited.url + "/complete", content=fisheye_png((64, 56), seed=805), headers=PNG, timeout=60)
    assert response.status_code == 200, response.text
    with grpc.insecure_channel(limited.grpc_address, options=CLIENT_OPTIONS) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        assert stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=30).input_size == 128


def test_a_declared_oversized_body_is_refused_without_reading_it(limited):
    with socket.create_connection(("127.0.0.1", limited.http_port), timeout=10) as sock:
        sock.sendall(
            b"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 1000000000\r\n\r\n"
        )
        answer = _read_response(sock)
    assert answer.startswith(b"HTTP/1.1 413") and b"body_too_large" in answer


def _read_response(sock: socket.socket) -> bytes:
    """Head and body of one HTTP/1.1 response with a Content-Length."""
    data = b""
    while b"\r\n\r\n" not in data:
        data += sock.recv(4096)
    head, _, body = data.partition(b"\r\n\r\n")
    length = int(re.search(rb"content-length: (\d+)", head, re.IGNORECASE).group(1))
    while len(body) < length:
        body += sock.recv(4096)
    return head + b"\r\n\r\n" + body


def test_an_endless_chunked_body_is_cut_off(limited):
    chunk = b"\0" * 65536
    sent = 0
    with socket.create_connection(("127.0.0.1", limited.http_port), timeout=10) as sock:
        sock.sendall(
            b"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nTransfer-Encoding: chunked\r\n\r\n"
        )
        answer = b""
        while sent < 200 * MAX_BODY:  # far more than the server may read
            readable, _, _ = select.select([sock], [], [], 0)
            if readable:
                answer = _read_response(sock)
                break
            try:
                sock.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
            except OSError:  # the server stopped reading and closed: fetch its answer
                answer = _read_response(sock)
                break
            sent += len(chunk)
    assert answer.startswith(b"HTTP/1.1 413") and b"body_too_large" in answer, answer[:300]
    assert sent < 20 * MAX_BODY, f"the server read {sent} bytes before refusing"


def _grey_png_stream(width: int, height: int) -> bytes:
    """A valid all-black 8-bit greyscale PNG of any size, built row by row (never the whole image)."""
    compressor = zlib.compressobj(9)
    row = b"\0" * (width + 1)  # filter byte + pixels
    idat = b"".join(compressor.compress(row) for _ in range(height)) + compressor.flush()

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _rss_kib(pid: int, field: str) -> int:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(rf"^{field}:\s+(\d+) kB", status, re.MULTILINE).group(1))


def test_a_pixel_bomb_is_refused_from_its_header(limited):
    bomb = _grey_png_stream(12_000, 12_000)  # 144 MP, under Pillow's own guard: only our limit stops it
    assert len(bomb) < MAX_BODY
    pid = limited.process.pid
    Path(f"/proc/{pid}/clear_refs").write_text("5")  # reset the peak-RSS mark to the current RSS
    baseline = _rss_kib(pid, "VmHWM")
    response = httpx.post(limited.url + "/complete", content=bomb, headers=PNG, timeout=60)
    assert response.status_code == 413 and response.json()["error"] == "image_too_large", response.text
    assert re.search(r"12000×12000 px .* the limit is", response.json()["detail"]), response.json()
    grown_mib = (_rss_kib(pid, "VmHWM") - baseline) / 1024
    # Decoding would need 144 MiB (grey) + 432 MiB (RGB); refusing from the header needs next to nothing.
    assert grown_mib < 64, f"peak RSS grew by {grown_mib:.0f} MiB while refusing the bomb"


# --- weights loading never unpickles code ---------------------------------------------------------
class _RunsCode:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (os.system, (f"touch {self.marker}",))


def test_serving_a_weights_directory_holding_a_pickle_runs_no_code(compact_weights, tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil-weights"
    evil.mkdir()
    (evil / "config.json").write_text((compact_weights / "config.json").read_text())
    torch.save({"payload": _RunsCode(marker)}, evil / "model.safetensors")  # a pickle in the tensors' place
    result = _serve_exit(["--weights", str(evil), "--warmup-batches", "0"])
    assert result.returncode != 0
    assert "not safetensors" in result.stderr, result.stderr[-2000:]
    assert not marker.exists(), "loading the weights executed code"


def test_importing_a_checkpoint_that_runs_code_is_refused_by_the_cli(tmp_path):
    marker = tmp_path / "pwned"
    checkpoint = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "payload": _RunsCode(marker)}, checkpoint)
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from service.cli import main; sys.exit(main())",
            "import-official",
            str(checkpoint),
            str(tmp_path / "out"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "execute code" in result.stderr, result.stderr
    assert not marker.exists()


def _unsafe_loads(path: Path, root: Path = REPO) -> list[str]:
    """Calls in a source file that could unpickle arbitrary objects."""
    findings = []
    where = path.relative_to(root)
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, ast.Call):
            continue
        name = ast.unparse(node.func)
        keywords = {k.arg: ast.unparse(k.value) for k in node.keywords}
        if (
            name == "torch.load"
            and keywords.get("weights_only") != "True"
            and (
                keywords.get("pickle_module") != "_RestrictedPickleModule"  # model/official.py's allow-list
            )
        ):
            findings.append(f"{where}:{node.lineno} torch.load without weights_only=True")
        if name in ("pickle.load", "pickle.loads", "pickle.Unpickler") and path.name != "official.py":
            findings.append(f"{where}:{node.lineno} {name}")
        if name.endswith("np.load") and keywords.get("allow_pickle") == "True":
            findings.append(f"{where}:{node.lineno} np.load(allow_pickle=True)")
    return findings


def test_no_code_path_unpickles_arbitrary_objects():
    sources = sorted((REPO / "model").rglob("*.py")) + sorted((REPO / "service").rglob("*.py"))
    findings = [finding for path in sources if "grpc_gen" not in path.parts for finding in _unsafe_loads(path)]
    assert not findings, findings


def test_the_scan_would_notice_an_unsafe_load(tmp_path):
    # The scan above proves something only if it can fail.
    sample = tmp_path / "loader.py"
    sample.write_text(
        "import pickle, torch\nstate = torch.load('x.pt')\nsafe = torch.load('y.pt', weights_only=True)\n"
        "obj = pickle.loads(b'')\n"
    )
    assert _unsafe_loads(sample, tmp_path) == [
        "loader.py:2 torch.load without weights_only=True",
        "loader.py:4 pickle.loads",
    ]
