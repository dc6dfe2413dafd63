"""``fishdreamer complete IMAGE`` (in-process, HTTP or gRPC) and ``fishdreamer batch DIR --grpc ADDR``."""

from __future__ import annotations

import argparse
import asyncio
import base64
import csv
import json
import os
import random
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.cli import CommandError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp", ".tif", ".tiff")
OUTPUT_SUFFIXES = {
    "completed_image_png": "_completed.png",
    "label_png": "_label.png",
    "label_color_png": "_label_color.png",
    "confidence_png": "_confidence.png",
}
RETRYABLE = ("UNAVAILABLE", "RESOURCE_EXHAUSTED")


def register(subparsers: argparse._SubParsersAction) -> None:
    complete = subparsers.add_parser(
        "complete",
        help="complete one image; outputs are written beside it",
        description="Complete IMAGE in-process (default), or through a running server with --grpc/--url. "
        "Writes IMAGE_completed.png, IMAGE_label.png, IMAGE_label_color.png and IMAGE_metrics.json.",
    )
    complete.add_argument("image", type=Path, help="the fisheye image")
    where = complete.add_mutually_exclusive_group()
    where.add_argument("--grpc", metavar="ADDR", help="a server's gRPC address, e.g. 127.0.0.1:50051")
    where.add_argument("--url", help="a server's HTTP URL, e.g. http://127.0.0.1:8000")
    _add_frame_options(complete)
    complete.add_argument("--out-dir", type=Path, help="write outputs here instead of beside the image")
    complete.add_argument("--weights", help="in-process only: weights directory (default: embedded)")
    complete.add_argument("--runtime", choices=("torch", "onnxruntime"), help="in-process only")
    complete.add_argument("--device", choices=("auto", "cpu", "cuda"), help="in-process only")
    complete.add_argument("--precision", choices=("fp32", "bf16", "fp16"), help="in-process only")
    complete.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for a server (default 60)")
    _add_access_options(complete)
    complete.set_defaults(handler=run_complete)

    batch = subparsers.add_parser(
        "batch",
        help="stream a folder of images through a server's CompleteStream",
        description="Send every image of DIR over one gRPC CompleteStream with a bounded number of frames in "
        "flight, retrying UNAVAILABLE / RESOURCE_EXHAUSTED with backoff. Writes per-frame outputs and "
        "metrics.csv into --out.",
    )
    batch.add_argument("directory", type=Path, metavar="DIR")
    batch.add_argument("--grpc", metavar="ADDR", required=True, help="the server's gRPC address")
    batch.add_argument("--out", type=Path, help="output folder (default DIR/completed)")
    batch.add_argument("--max-in-flight", type=int, default=8, help="frames sent but not answered (default 8)")
    batch.add_argument("--retries", type=int, default=6, help="retries per frame before giving up (default 6)")
    batch.add_argument("--backoff", type=float, default=0.25, help="first retry delay in seconds (doubles)")
    _add_frame_options(batch)
    _add_access_options(batch)
    batch.set_defaults(handler=run_batch)


def _add_access_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--api-key", default=os.environ.get("FISHDREAMER_API_KEY") or None,
                        help="the server's API key (default: $FISHDREAMER_API_KEY; none = no auth)")
    parser.add_argument("--tls-ca", type=Path, metavar="PEM",
                        help="TLS (gRPC, or HTTPS with an https:// --url): the server certificate or its CA to trust")


@dataclass(frozen=True)
class Access:
    """How a client reaches a server that may want a key and TLS."""

    api_key: str | None = None
    tls_ca: Path | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Access:
        tls_ca = getattr(args, "tls_ca", None)
        if tls_ca is not None and not tls_ca.is_file():
            raise CommandError(f"--tls-ca {tls_ca} is not a file; pass the server's PEM certificate")
        if tls_ca is not None:
            import ssl

            try:
                ssl.create_default_context(cafile=str(tls_ca))
            except ssl.SSLError as exc:
                raise CommandError(f"--tls-ca {tls_ca} is not a PEM certificate ({exc.reason}); pass the "
                                   "server's certificate or its CA in PEM form") from None
        return cls(getattr(args, "api_key", None), tls_ca)

    def http_headers(self) -> dict[str, str]:
        return {"x-api-key": self.api_key} if self.api_key else {}

    def http_verify(self) -> Any:
        """What httpx trusts for https:// URLs: the given certificate, else the system's CAs."""
        if self.tls_ca is None:
            return True
        import ssl

        return ssl.create_default_context(cafile=str(self.tls_ca))

    def grpc_metadata(self) -> tuple[tuple[str, str], ...]:
        return (("authorization", f"Bearer {self.api_key}"),) if self.api_key else ()

    def channel(self, address: str, aio: bool = False) -> Any:
        import grpc

        from service.grpc_server import CLIENT_OPTIONS

        module = grpc.aio if aio else grpc
        if self.tls_ca is None:
            return module.insecure_channel(address, options=CLIENT_OPTIONS)
        credentials = grpc.ssl_channel_credentials(root_certificates=self.tls_ca.read_bytes())
        return module.secure_channel(address, credentials, options=CLIENT_OPTIONS)


def _add_frame_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cx", type=float, help="FoV circle centre x (px); with --cy and --r")
    parser.add_argument("--cy", type=float, help="FoV circle centre y (px)")
    parser.add_argument("--r", type=float, help="FoV circle radius (px)")
    parser.add_argument("--include-confidence", action="store_true", help="also write the confidence map")


def _fov_from_args(args: argparse.Namespace) -> tuple[float, float, float] | None:
    given = [v for v in (args.cx, args.cy, args.r) if v is not None]
    if not given:
        return None
    if len(given) != 3:
        raise CommandError("give the FoV circle as all of --cx, --cy and --r, or none of them")
    return (args.cx, args.cy, args.r)


def write_outputs(image_path: Path, out_dir: Path, files: dict[str, bytes], metrics: dict[str, Any]) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for key, suffix in OUTPUT_SUFFIXES.items():
        if files.get(key):
            target = out_dir / f"{image_path.stem}{suffix}"
            target.write_bytes(files[key])
            written.append(target)
    target = out_dir / f"{image_path.stem}_metrics.json"
    target.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    written.append(target)
    return written


# --- complete ------------------------------------------------------------------------------------
def run_complete(args: argparse.Namespace) -> int:
    if not args.image.is_file():
        raise CommandError(f"{args.image} is not a file")
    image = args.image.read_bytes()
    fov = _fov_from_args(args)
    access = Access.from_args(args)
    if args.grpc:
        files, metrics = _complete_grpc(args.grpc, image, fov, args.include_confidence, args.timeout, access)
    elif args.url:
        files, metrics = _complete_http(args.url, image, fov, args.include_confidence, args.timeout, access)
    else:
        files, metrics = _complete_in_process(args, image, fov)
    written = write_outputs(args.image, args.out_dir or args.image.parent, files, metrics)
    timings = metrics.get("metrics", {}).get("timings_ms", {})
    print(f"{args.image}: {metrics.get('width')}×{metrics.get('height')} px, {timings.get('total', 0):.0f} ms")
    for path in written:
        print(f"  wrote {path}")
    return 0


def _complete_in_process(
    args: argparse.Namespace, image: bytes, fov: tuple[float, float, float] | None
) -> tuple[dict[str, bytes], dict[str, Any]]:
    from service.core import load_predictor
    from service.pipeline import CompletionRequest, OutputOptions, checked_fov_circle, complete_now
    from service.settings import ServiceSettings

    overrides = {k: getattr(args, k) for k in ("weights", "runtime", "device", "precision") if getattr(args, k)}
    settings = ServiceSettings(**overrides)
    predictor = load_predictor(settings)
    request = CompletionRequest(
        image=image,
        fov_circle=checked_fov_circle(*fov) if fov else None,
        outputs=OutputOptions(include_confidence=args.include_confidence),
    )
    result = complete_now(predictor, request, settings.max_pixels)
    files = {k: getattr(result.outputs, k) for k in OUTPUT_SUFFIXES}
    summary = {
        "request_id": result.request_id,
        "width": result.width,
        "height": result.height,
        "fov_circle": {"cx": result.fov_circle.cx, "cy": result.fov_circle.cy, "r": result.fov_circle.r},
        "metrics": result.metrics.model_dump(mode="json"),
    }
    return {k: v for k, v in files.items() if v}, summary


def _complete_http(
    url: str, image: bytes, fov: tuple[float, float, float] | None, include_confidence: bool, timeout: float,
    access: Access = Access(),
) -> tuple[dict[str, bytes], dict[str, Any]]:
    import httpx

    endpoint = url.rstrip("/")
    if not endpoint.endswith("/complete"):
        endpoint += "/complete"
    params: dict[str, Any] = {"include_confidence": str(include_confidence).lower()}
    if fov:
        params.update(cx=fov[0], cy=fov[1], r=fov[2])
    try:
        response = httpx.post(endpoint, files={"image": ("image", image)}, params=params, timeout=timeout,
                              headers=access.http_headers(), verify=access.http_verify())
    except httpx.HTTPError as exc:
        raise CommandError(f"cannot reach {endpoint}: {exc}") from None
    if response.status_code != 200:
        try:
            body = response.json()
            message = f"{body['error']}: {body['detail']}"
        except (ValueError, KeyError, TypeError):
            message = response.text[:200]
        raise CommandError(f"server answered {response.status_code}: {message}")
    body = response.json()
    files = {k: base64.b64decode(body[k]) for k in OUTPUT_SUFFIXES if body.get(k)}
    summary = {k: v for k, v in body.items() if k not in OUTPUT_SUFFIXES}
    return files, summary


def grpc_request(image: bytes, fov: tuple[float, float, float] | None, include_confidence: bool) -> Any:
    from service.grpc_gen import fishdreamer_pb2 as pb

    request = pb.CompleteRequest(image=image, include_confidence=include_confidence)
    if fov:
        request.fov_circle.CopyFrom(pb.FovCircle(cx=fov[0], cy=fov[1], r=fov[2]))
    return request


def response_summary(response: Any) -> tuple[dict[str, bytes], dict[str, Any]]:
    """A CompleteResponse → (PNG files by name, the JSON-like metrics)."""
    from google.protobuf.json_format import MessageToDict

    files = {k: getattr(response, k) for k in OUTPUT_SUFFIXES if getattr(response, k)}
    summary = MessageToDict(response, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)
    for key in OUTPUT_SUFFIXES:
        summary.pop(key, None)
    return files, summary


def _complete_grpc(
    address: str, image: bytes, fov: tuple[float, float, float] | None, include_confidence: bool, timeout: float,
    access: Access = Access(),
) -> tuple[dict[str, bytes], dict[str, Any]]:
    import grpc

    from service.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

    with access.channel(address) as channel:
        stub = pb_grpc.FishDreamerStub(channel)
        try:
            response = stub.Complete(grpc_request(image, fov, include_confidence), timeout=timeout,
                                     metadata=access.grpc_metadata())
        except grpc.RpcError as exc:
            raise CommandError(f"{address} answered {exc.code().name}: {exc.details()}") from None
    return response_summary(response)


# --- batch ---------------------------------------------------------------------------------------
@dataclass
class FrameJob:
    path: Path
    frame_id: str
    attempts: int = 0
    sent_at: float = 0.0
    outcome: dict[str, Any] = field(default_factory=dict)


CSV_COLUMNS = (
    "frame", "status", "error", "attempts", "width", "height", "batch_size", "client_ms", "total_ms",
    "queue_wait_ms", "inference_ms", "blind_fraction", "mean_confidence_in_fov", "mean_confidence_beyond_fov",
)


def run_batch(args: argparse.Namespace) -> int:
    directory: Path = args.directory
    if not directory.is_dir():
        raise CommandError(f"{directory} is not a directory")
    images = sorted(p for p in directory.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise CommandError(f"{directory} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    if args.max_in_flight < 1:
        raise CommandError("--max-in-flight must be at least 1")
    out_dir: Path = args.out or directory / "completed"
    runner = BatchRunner(args.grpc, images, out_dir, args.max_in_flight, args.retries, args.backoff,
                         _fov_from_args(args), args.include_confidence, Access.from_args(args))
    jobs = asyncio.run(runner.run())
    failed = [j for j in jobs if j.outcome.get("status") != "ok"]
    print(f"{len(jobs) - len(failed)}/{len(jobs)} frames completed; outputs and metrics.csv in {out_dir}")
    for job in failed[:10]:
        print(f"  failed {job.path.name}: {job.outcome.get('error')}")
    return 1 if failed else 0


class BatchRunner:
    """One CompleteStream (reopened after stream failures) with at most ``max_in_flight`` frames out."""

    def __init__(
        self,
        address: str,
        images: list[Path],
        out_dir: Path,
        max_in_flight: int,
        retries: int,
        backoff_s: float,
        fov: tuple[float, float, float] | None,
        include_confidence: bool,
        access: Access = Access(),
    ) -> None:
        self.address = address
        self.access = access
        self.jobs = [FrameJob(path, f"{index:06d}:{path.name}") for index, path in enumerate(images)]
        self.out_dir = out_dir
        self.max_in_flight = max_in_flight
        self.retries = retries
        self.backoff_s = backoff_s
        self.fov = fov
        self.include_confidence = include_confidence
        self._jitter = random.Random(0)  # fixed seed: reproducible retry schedule

    def _delay(self, attempts: int) -> float:
        return min(10.0, self.backoff_s * 2 ** max(0, attempts - 1)) * (0.75 + 0.5 * self._jitter.random())

    async def run(self) -> list[FrameJob]:
        import grpc
        from tqdm import tqdm

        from service.grpc_gen import fishdreamer_pb2_grpc as pb_grpc

        self.pending: deque[FrameJob] = deque(self.jobs)
        self.outstanding = len(self.jobs)
        self.wake = asyncio.Event()
        self.progress = tqdm(total=len(self.jobs), unit="frame", desc="completing")
        async with self.access.channel(self.address, aio=True) as channel:
            stub = pb_grpc.FishDreamerStub(channel)
            stream_failures = 0
            while self.outstanding > 0:
                in_flight: dict[str, FrameJob] = {}
                try:
                    await self._one_stream(stub, in_flight)
                    stream_failures = 0
                except grpc.aio.AioRpcError as exc:
                    if exc.code().name not in RETRYABLE:
                        raise CommandError(f"{self.address} answered {exc.code().name}: {exc.details()}") from None
                    stream_failures += 1
                    for job in in_flight.values():  # unanswered frames go round again
                        self._retry_or_fail(job, exc.code().name, exc.details() or "")
                    if stream_failures > self.retries:
                        raise CommandError(
                            f"{self.address} kept failing ({exc.code().name}: {exc.details()}); gave up"
                        ) from None
                    await asyncio.sleep(self._delay(stream_failures))
        self.progress.close()
        self._write_csv()
        return self.jobs

    async def _one_stream(self, stub: Any, in_flight: dict[str, FrameJob]) -> None:
        from service.grpc_gen import fishdreamer_pb2 as pb

        call = stub.CompleteStream(metadata=self.access.grpc_metadata())
        window = asyncio.Semaphore(self.max_in_flight)

        async def send() -> None:
            while self.outstanding > 0:
                if not self.pending:
                    self.wake.clear()
                    await self.wake.wait()
                    continue
                await window.acquire()
                if not self.pending:
                    window.release()
                    continue
                job = self.pending.popleft()
                job.attempts += 1
                job.sent_at = time.perf_counter()
                in_flight[job.frame_id] = job
                request = grpc_request(await asyncio.to_thread(job.path.read_bytes), self.fov, self.include_confidence)
                await call.write(pb.StreamFrame(frame_id=job.frame_id, request=request))
            await call.done_writing()

        sender = asyncio.create_task(send())
        try:
            async for result in call:
                job = in_flight.pop(result.frame_id, None)
                if job is None:
                    continue
                window.release()
                if result.WhichOneof("outcome") == "result":
                    job.outcome = await asyncio.to_thread(self._write_frame, job, result.result)
                    self._done()
                elif result.error.code_name in RETRYABLE:
                    self._retry_or_fail(job, result.error.code_name, result.error.detail, result.error.retry_after_s)
                else:
                    self._fail(job, f"{result.error.code_name} {result.error.error}: {result.error.detail}")
                self.wake.set()
            await sender
        finally:
            sender.cancel()

    def _retry_or_fail(self, job: FrameJob, code: str, detail: str, retry_after_s: float = 0.0) -> None:
        if job.attempts > self.retries:
            self._fail(job, f"{code}: {detail} (after {job.attempts} attempts)")
            return
        delay = max(retry_after_s, self._delay(job.attempts))

        def requeue() -> None:
            self.pending.append(job)
            self.wake.set()

        asyncio.get_running_loop().call_later(delay, requeue)

    def _fail(self, job: FrameJob, error: str) -> None:
        job.outcome = {"frame": job.path.name, "status": "failed", "error": error, "attempts": job.attempts}
        self._done()

    def _done(self) -> None:
        self.outstanding -= 1
        self.progress.update(1)
        self.wake.set()

    def _write_frame(self, job: FrameJob, response: Any) -> dict[str, Any]:
        """Write one frame's outputs (on a worker thread) and return its metrics.csv row."""
        files, summary = response_summary(response)
        write_outputs(job.path, self.out_dir, files, summary)
        metrics = response.metrics
        return {
            "frame": job.path.name,
            "status": "ok",
            "error": "",
            "attempts": job.attempts,
            "width": response.width,
            "height": response.height,
            "batch_size": metrics.batch_size,
            "client_ms": round((time.perf_counter() - job.sent_at) * 1000, 2),
            "total_ms": metrics.timings_ms.total,
            "queue_wait_ms": metrics.timings_ms.queue_wait,
            "inference_ms": metrics.timings_ms.inference,
            "blind_fraction": round(metrics.blind_fraction, 6),
            "mean_confidence_in_fov": round(metrics.mean_confidence_in_fov, 6),
            "mean_confidence_beyond_fov": round(metrics.mean_confidence_beyond_fov, 6),
        }

    def _write_csv(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with (self.out_dir / "metrics.csv").open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS, extrasaction="ignore")
            writer.writeheader()
            for job in self.jobs:
                writer.writerow(job.outcome or {"frame": job.path.name, "status": "not_sent"})
