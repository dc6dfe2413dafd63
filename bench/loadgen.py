"""Shared pieces of the served benchmarks: inputs, weights, the served process, load, checks, memory.

Not a benchmark itself. Everything runs on loopback; the load generator is one asyncio process
(httpx) so both sides of a comparison meet exactly the same client.
"""

from __future__ import annotations

import asyncio
import base64
import io
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from model.weights import EMBEDDED_DEFAULT, TENSORS_FILE  # noqa: E402


# --- inputs --------------------------------------------------------------------------------------
def fisheye_images(count: int, width: int, height: int) -> list[bytes]:
    """Distinct textured discs on black, PNG-encoded (seeded)."""
    images = []
    yy, xx = np.mgrid[0:height, 0:width]
    inside = (xx + 0.5 - width / 2) ** 2 + (yy + 0.5 - height / 2) ** 2 <= (0.48 * min(width, height)) ** 2
    for seed in range(count):
        rng = np.random.default_rng(seed)
        base = rng.integers(40, 215, size=3)
        rgb = np.stack([base[c] + 40 * np.sin(xx / (5 + c + seed)) + 30 * np.cos(yy / (7 + c)) for c in range(3)], -1)
        rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 1, 255).astype(np.uint8) * inside[..., None]
        buffer = io.BytesIO()
        Image.fromarray(rgb.astype(np.uint8)).save(buffer, format="PNG", compress_level=1)
        images.append(buffer.getvalue())
    return images


def camera_frame(seed: int, width: int, height: int) -> np.ndarray:
    """A real-looking fisheye camera frame: a SynthStreet scene through the release's radial distortion,
    observed inside the FoV circle (diameter = the short side, centred), black outside it."""
    from model.data.distortion import FisheyeDistortion
    from model.data.synthstreet import render

    side = min(width, height)
    scene, _ = render(seed, 2 * side, side)
    distortion = FisheyeDistortion(size=side)
    fisheye, _, blind = distortion.apply(scene)
    frame = np.zeros((height, width, 3), dtype=np.uint8)
    top, left = (height - side) // 2, (width - side) // 2
    frame[top : top + side, left : left + side] = np.where(blind[..., None] > 0, 0, fisheye)
    return frame


def camera_frames(count: int, width: int, height: int, fmt: str = "jpeg", quality: int = 90) -> list[bytes]:
    """``count`` distinct camera frames (seeded), encoded as a camera would send them (JPEG q90) or PNG."""
    frames = []
    for seed in range(count):
        buffer = io.BytesIO()
        image = Image.fromarray(camera_frame(1_000_000 + seed, width, height))  # SynthStreet-BF val seeds
        if fmt == "png":
            image.save(buffer, format="PNG", compress_level=1)
        else:
            image.save(buffer, format="JPEG", quality=quality)
        frames.append(buffer.getvalue())
    return frames


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def weights_for_bench(weights: str | None, size: int, scratch: Path) -> tuple[str, str]:
    """(weights directory, description): the given one, the embedded default, or seeded compact weights."""
    if weights:
        return weights, weights
    if (EMBEDDED_DEFAULT / TENSORS_FILE).exists():
        return str(EMBEDDED_DEFAULT), "embedded default"
    import torch

    from model.registry import create_model, get_config
    from model.weights import save_weights

    torch.manual_seed(0)
    config = get_config("fishdreamer-compact", img_size=size)
    path = save_weights(create_model(config), config, scratch / "weights", {"source": "bench, seeded untrained"})
    return str(path), f"seeded untrained fishdreamer-compact @ {size} px"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_http_ready(process: subprocess.Popen, url: str, timeout: float = 300.0) -> None:
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit(f"server exited with {process.returncode} before it was ready ({url})")
        try:
            if httpx.get(url, timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.kill()
    raise SystemExit(f"server not ready after {timeout:.0f} s ({url})")


@dataclass
class Served:
    """A server process on loopback and what a client needs to reach it."""

    process: subprocess.Popen
    url: str  # base URL
    path: str  # the completion route
    grpc_address: str | None = None
    group: bool = False  # the process leads its own process group (it has children of its own)

    def stop(self, timeout: float = 120.0) -> int:
        self._signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._signal(signal.SIGKILL)
            self.process.wait()
        if self.group:
            self._signal(signal.SIGKILL)  # children that outlived their parent
        return self.process.returncode

    def _signal(self, signum: int) -> None:
        try:
            if self.group:
                os.killpg(self.process.pid, signum)
            elif self.process.poll() is None:
                self.process.send_signal(signum)
        except ProcessLookupError:
            pass


def start_fishdreamer(weights: str, *, log_path: Path | None = None, tree: Path = REPO, **settings: object) -> Served:
    """``fishdreamer serve`` with the given settings (FISHDREAMER_* environment variables).

    ``tree``: the source tree whose code the server runs (its working directory comes first on the
    import path), e.g. an older commit's files for a baseline.
    """
    http_port, grpc_port = free_port(), free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("FISHDREAMER_")}
    env.update(
        FISHDREAMER_WEIGHTS=weights,
        FISHDREAMER_DEVICE="cpu",
        FISHDREAMER_HTTP_PORT=str(http_port),
        FISHDREAMER_GRPC_PORT=str(grpc_port),
        FISHDREAMER_LOG_LEVEL="warning",
    )
    env.update({f"FISHDREAMER_{k.upper()}": str(v) for k, v in settings.items()})
    output = log_path.open("wb") if log_path else subprocess.DEVNULL
    process = subprocess.Popen(
        [sys.executable, "-c", "import sys; from service.cli import main; sys.exit(main())", "serve"],
        cwd=tree,
        env=env,
        stdout=output,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{http_port}"
    wait_http_ready(process, url + "/readyz")
    return Served(process, url, "/complete", f"127.0.0.1:{grpc_port}")


# --- checking answers ----------------------------------------------------------------------------
class ImageChecker:
    """Decoded originals, to check that an answer keeps every observed pixel exactly."""

    def __init__(self, images: list[bytes]) -> None:
        self.originals = [np.asarray(Image.open(io.BytesIO(data)).convert("RGB")) for data in images]
        self._masks: dict[tuple[int, float, float, float], np.ndarray] = {}

    def check(self, index: int, body: dict) -> str | None:
        """None when the answer is right, else what is wrong."""
        from model.fov import inside_circle_mask
        from model.frame import FovCircle

        try:
            completed = np.asarray(Image.open(io.BytesIO(base64.b64decode(body["completed_image_png"]))))
            circle = body["fov_circle"]
        except (KeyError, ValueError, OSError) as exc:
            return f"unreadable answer: {exc!r}"
        original = self.originals[index]
        if completed.shape != original.shape:
            return f"completed image is {completed.shape}, the input {original.shape}"
        key = (index, circle["cx"], circle["cy"], circle["r"])
        if key not in self._masks:
            height, width = original.shape[:2]
            self._masks[key] = inside_circle_mask(FovCircle(circle["cx"], circle["cy"], circle["r"]), width, height)
        inside = self._masks[key]
        if inside.sum() < 0.3 * inside.size:
            return "the FoV circle used covers under 30 % of the frame"
        if not np.array_equal(completed[inside], original[inside]):
            return "observed pixels changed"
        return None


# --- closed-loop load ----------------------------------------------------------------------------
@dataclass
class LoadResult:
    sent: int = 0
    latencies_s: list[float] = field(default_factory=list)
    batch_sizes: list[int] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def throughput(self) -> float:
        return len(self.latencies_s) / self.wall_s if self.wall_s else float("nan")

    def summary(self) -> dict[str, float]:
        return {
            "throughput": self.throughput,
            "p50": percentile(self.latencies_s, 50) * 1000,
            "p99": percentile(self.latencies_s, 99) * 1000,
            "mean_batch": float(np.mean(self.batch_sizes)) if self.batch_sizes else float("nan"),
            "ok": len(self.latencies_s),
            "failed": len(self.failures),
        }


Send = Callable[[int], Awaitable[tuple[bool, int, str]]]  # image index → (ok, batch size, problem)


async def closed_loop(send: Send, image_count: int, concurrency: int, requests: int, max_seconds: float) -> LoadResult:
    """``concurrency`` clients, each sending its next request when its last is answered, until
    ``requests`` were sent or ``max_seconds`` passed (whichever first)."""
    result = LoadResult()
    next_index = 0
    stop_at = time.perf_counter() + max_seconds

    async def client() -> None:
        nonlocal next_index
        while next_index < requests and time.perf_counter() < stop_at:
            index = next_index
            next_index += 1
            started = time.perf_counter()
            ok, batch, problem = await send(index % image_count)
            if ok:
                result.latencies_s.append(time.perf_counter() - started)
                result.batch_sizes.append(batch)
            else:
                result.failures.append(problem)

    began = time.perf_counter()
    await asyncio.gather(*(client() for _ in range(concurrency)))
    result.wall_s = time.perf_counter() - began
    result.sent = next_index
    return result


# --- memory --------------------------------------------------------------------------------------
def rss_mib(pid: int, field_name: str = "VmRSS") -> float:
    """VmRSS (current) or VmHWM (peak since start or the last reset) of a process, in MiB."""
    status = Path(f"/proc/{pid}/status").read_text()
    found = re.search(rf"^{field_name}:\s+(\d+) kB", status, re.MULTILINE)
    return int(found.group(1)) / 1024 if found else float("nan")


def reset_peak_rss(pid: int) -> bool:
    """Set the process' peak-RSS mark to its current RSS (Linux ``clear_refs`` 5); False if not allowed."""
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
        return True
    except OSError:
        return False
