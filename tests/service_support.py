"""Shared pieces of the service tests: small real weights, generated fisheye frames, real servers.

The weights are conftest's ``compact_weights`` (seeded, untrained ``fishdreamer-compact`` at 128 px,
fast on 2 CPU cores); the server is the real ``fishdreamer serve`` process.
"""

from __future__ import annotations

import io
import os
import re
import signal
import socket
import ssl
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parent.parent


def load_predictor(weights: Path):
    """The real Predictor on the CPU with one thread (the test machine has two shared cores)."""
    import torch

    from model.predictor import Predictor

    torch.set_num_threads(1)
    return Predictor.load(weights, runtime="torch", device="cpu")


def fisheye_frame(size: tuple[int, int] = (96, 80), seed: int = 0, radius_frac: float = 0.45):
    """(observed, complete) RGB uint8 arrays: a textured scene, and the same with only a disc kept."""
    width, height = size
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    base = rng.integers(40, 215, size=3)
    texture = np.stack(
        [(base[c] + 30 * np.sin(xx / (3 + c + seed % 5)) + 20 * np.cos(yy / (4 + c))) for c in range(3)], axis=-1
    )
    texture += rng.normal(0, 8, texture.shape)
    complete = np.clip(texture, 1, 255).astype(np.uint8)
    radius = radius_frac * min(width, height)
    inside = (xx + 0.5 - width / 2) ** 2 + (yy + 0.5 - height / 2) ** 2 <= radius**2
    return np.where(inside[..., None], complete, 0).astype(np.uint8), complete


def fisheye_png(size: tuple[int, int] = (96, 80), seed: int = 0, radius_frac: float = 0.45) -> bytes:
    """A textured disc (the observed fisheye circle) on black, as PNG; distinct per seed."""
    return png_bytes(fisheye_frame(size, seed, radius_frac)[0])


def png_bytes(array: np.ndarray, mode: str | None = None) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array, mode=mode).save(buffer, format="PNG")
    return buffer.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    image = Image.open(io.BytesIO(data))
    assert image.format == "PNG"
    return np.asarray(image)


def assert_observed_pixels_kept(body: dict, image_png: bytes) -> np.ndarray:
    """The JSON response's completed image equals the input wherever the input was observed."""
    import base64

    from model.fov import inside_circle_mask
    from model.frame import FovCircle

    original = decode_png(image_png)
    completed = decode_png(base64.b64decode(body["completed_image_png"]))
    assert completed.shape == original.shape == (body["height"], body["width"], 3)
    inside = inside_circle_mask(FovCircle(**body["fov_circle"]), body["width"], body["height"])
    assert inside.sum() > 0.3 * inside.size
    np.testing.assert_array_equal(completed[inside], original[inside])
    return completed


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class ServerProcess:
    """``fishdreamer serve`` as a child process on free loopback ports."""

    def __init__(self, weights: Path, **settings: object) -> None:
        self.http_port = free_port()
        self.grpc_port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_") or k == "FISHDREAMER_CACHE"}
        env.update(
            FISHDREAMER_WEIGHTS=str(weights),
            FISHDREAMER_DEVICE="cpu",
            FISHDREAMER_TORCH_THREADS="1",
            FISHDREAMER_HTTP_PORT=str(self.http_port),
            FISHDREAMER_GRPC_PORT=str(self.grpc_port),
            FISHDREAMER_LOG_LEVEL="info",
        )
        env.update({f"FISHDREAMER_{k.upper()}": str(v) for k, v in settings.items()})
        self.log_path = Path(os.environ.get("TMPDIR", "/tmp")) / f"fishdreamer-serve-{self.http_port}.log"
        self._log = self.log_path.open("wb")
        self.process = subprocess.Popen(
            [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())", "serve"],
            cwd=REPO,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        cert = settings.get("http_tls_cert")
        self.verify: object = ssl.create_default_context(cafile=str(cert)) if cert else True  # HTTPS: trust it
        self.url = f"{'https' if cert else 'http'}://127.0.0.1:{self.http_port}"
        self.grpc_address = f"127.0.0.1:{self.grpc_port}"

    def wait_ready(self, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/readyz", timeout=2, verify=self.verify).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server not ready after {timeout} s:\n{self.log()}")

    def log(self) -> str:
        if not self._log.closed:  # after terminate() the log is still there to read
            self._log.flush()
        return self.log_path.read_text(errors="replace")[-5000:]

    def terminate(self, timeout: float = 60.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()
        return self.process.returncode


def start_server(weights: Path, **settings: object) -> ServerProcess:
    server = ServerProcess(weights, **settings)
    try:
        server.wait_ready()
    except Exception:
        server.terminate()
        raise
    return server


# The one server every read-only service test shares (tests/conftest.py `shared_server`): the HTTP and gRPC
# service suites and both fuzz suites. Tests that need other settings, faults or a restart start their own.
SHARED_MAX_BODY = 1024 * 1024
SHARED_MAX_PIXELS = 1024 * 1024
SHARED_MAX_BATCH_SIZE = 4
SHARED_SERVER_SETTINGS = {
    "max_batch_size": SHARED_MAX_BATCH_SIZE,
    "max_batch_delay_ms": 60,  # long enough for concurrent test requests to share a batch...
    "batch_wait": "delay",  # ...even when one's body comes after another's decode (own servers test the default)
    "max_body_bytes": SHARED_MAX_BODY,
    "max_pixels": SHARED_MAX_PIXELS,
    "request_timeout_s": 20,
}


def self_signed(directory: Path, name: str) -> tuple[Path, Path]:
    """A throwaway EC certificate for 127.0.0.1 / localhost and its key, as PEM files."""
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.datetime.now(datetime.timezone.utc)
    certificate = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            False,
        )
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = directory / f"{name}.crt", directory / f"{name}.key"
    cert_path.write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    return cert_path, key_path


def metric(url: str, sample: str) -> float:
    """One sample's value from /metrics (0.0 when the series is absent)."""
    text = httpx.get(url + "/metrics", timeout=5).text
    found = re.search(rf"^{re.escape(sample)} (\S+)$", text, re.MULTILINE)
    return float(found.group(1)) if found else 0.0


def wait_until(condition, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.01)


def abandoned_request(server: ServerProcess, image: bytes) -> socket.socket:
    """A POST /complete on a raw socket, so the test can hang up before the answer."""
    sock = socket.create_connection(("127.0.0.1", server.http_port), timeout=10)
    head = f"POST /complete HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: {len(image)}\r\n\r\n"
    sock.sendall(head.encode() + image)
    return sock
