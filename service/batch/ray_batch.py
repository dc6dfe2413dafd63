"""Fleet batch on Ray Data: the service's own stages in an actor pool, one model per actor.

``read_binary_files`` → ``map_batches(FrameCompleter)`` (decode → prepare → model → finish → encode,
:func:`service.core.pipeline.complete_batch_now`) → the driver, which writes outputs exactly as the
gRPC batch client does. Each frame comes back as a serialized ``fishdreamer.v1.CompleteResponse``
or a ``FrameError``, so both engines share one writer. Ray is an optional dependency, imported here only.
"""

from __future__ import annotations

import logging
import math
import os
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

RAY_MISSING = "the ray engine needs Ray Data: pip install 'fishdreamer-serving[ray]' (or 'ray[data]')"
# A local Ray started by this process serves only it: keep its servers on loopback (Ray binds the
# node's address otherwise). Read by Ray at import, so it is set before the first import.
LOOPBACK_ONLY = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
MAX_BLOCKS = 20_000  # beyond this, scheduling blocks costs more than finer-grained results give


class RayUnavailableError(Exception):
    """Ray is missing or its cluster cannot be reached (one line for the user, no traceback)."""


@dataclass(frozen=True)
class FrameOutcome:
    """One frame as the driver receives it: the response or the error, as protobuf bytes."""

    path: str
    response: bytes  # a serialized CompleteResponse, empty when the frame failed
    error: bytes  # a serialized FrameError, empty when the frame completed


class FrameCompleter:
    """A Ray Data actor: loads the model once, then completes one batch of encoded frames per call."""

    def __init__(
        self,
        model: dict[str, Any],
        max_pixels: int,
        include_confidence: bool,
        fov_circle: tuple[float, float, float] | None,
        include_source: bool = False,
    ) -> None:
        from service.core.pipeline import OutputOptions, checked_fov_circle
        from service.core.serving import load_predictor
        from service.core.settings import ServiceSettings

        self.predictor = load_predictor(ServiceSettings(**model))
        self.max_pixels = max_pixels
        self.outputs = OutputOptions(include_confidence=include_confidence, include_source=include_source)
        self.fov_circle = checked_fov_circle(*fov_circle) if fov_circle else None

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        from service.core.pipeline import CompletionRequest, complete_batch_now
        from service.core.serving import classify
        from service.grpc.server import to_complete_response, to_frame_error

        requests = [
            CompletionRequest(image=bytes(data), fov_circle=self.fov_circle, outputs=self.outputs)
            for data in batch["bytes"]
        ]
        try:
            results = complete_batch_now(self.predictor, requests, self.max_pixels)
        except Exception as exc:  # a bug in a stage fails this batch's frames, never the job
            results = [exc] * len(requests)
        responses, errors = [], []
        for result in results:
            if isinstance(result, Exception):
                responses.append(b"")
                errors.append(to_frame_error(classify(result)).SerializeToString())
            else:
                responses.append(to_complete_response(result).SerializeToString())
                errors.append(b"")
        return {
            "path": batch["path"],
            "response": np.array(responses, dtype=object),
            "error": np.array(errors, dtype=object),
        }


def connect(address: str | None, num_cpus: int | None = None, announce: Callable[[str], None] | None = None) -> None:
    """Join the cluster at ``address`` (checked first: Ray itself retries an unreachable one for minutes),
    or start a local Ray when there is none; a Ray already initialised in this process is used as is."""
    if address is None:
        for name, value in LOOPBACK_ONLY.items():
            os.environ.setdefault(name, value)
    try:
        import ray
        import ray.data  # the [data] extra
    except ImportError:
        raise RayUnavailableError(RAY_MISSING) from None
    if ray.is_initialized():
        return
    if address is None and announce is not None:  # a local Ray takes ~20 s and writes ~/.ray: say so first
        announce("starting a local Ray on this machine (no --ray-address given); it takes a while")
    if address not in (None, "auto"):
        _check_reachable(address)
    try:
        ray.init(
            address=address,
            num_cpus=num_cpus if address is None else None,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise RayUnavailableError(f"cannot connect to Ray at {address or 'a new local instance'}: {exc}") from None


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    target = address.split("://", 1)[-1]
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        raise RayUnavailableError(
            f"--ray-address {address!r} is not HOST:PORT (the head's GCS port, e.g. 6379), ray://HOST:PORT or auto"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise RayUnavailableError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}") from None


def complete_with_ray(
    paths: list[str],
    *,
    model: dict[str, Any],
    max_pixels: int,
    replicas: int,
    batch_size: int,
    cpus_per_replica: float,
    gpus_per_replica: float,
    include_confidence: bool = False,
    include_source: bool = False,
    fov_circle: tuple[float, float, float] | None = None,
) -> Iterator[FrameOutcome]:
    """Complete ``paths`` (local files or URIs Ray Data reads) on the connected Ray; yields as frames finish."""
    import ray.data

    context = ray.data.DataContext.get_current()
    context.enable_progress_bars = False  # the CLI shows its own, per frame written
    context.print_on_execution_start = False
    logging.getLogger("ray.data").setLevel(logging.WARNING)
    # Reads only move bytes (decoding is a stage inside the actor): no CPU reserved, so they never wait
    # for the actors' cores; one reader per actor, since each concurrent task is a Python worker to start.
    # A block per model batch: each batch's outputs come back (and are written, so a rerun resumes
    # after them) as soon as it is done, not when a large block is.
    blocks = min(MAX_BLOCKS, max(1, math.ceil(len(paths) / batch_size)))
    # A missing file fails its frame alone (the caller lists the paths that never come back), not the job.
    try:
        frames = ray.data.read_binary_files(
            paths,
            include_paths=True,
            ignore_missing_paths=True,
            num_cpus=0,
            concurrency=replicas,
            override_num_blocks=blocks,
        )
    except ValueError as exc:
        if "No files found" in str(exc):  # every path is missing: no frame comes back
            return
        raise
    completed = frames.map_batches(
        FrameCompleter,
        fn_constructor_kwargs={
            "model": model,
            "max_pixels": max_pixels,
            "include_confidence": include_confidence,
            "include_source": include_source,
            "fov_circle": fov_circle,
        },
        batch_size=batch_size,
        batch_format="numpy",
        compute=ray.data.ActorPoolStrategy(size=replicas),
        num_cpus=cpus_per_replica,
        num_gpus=gpus_per_replica,
    )
    for row in completed.iter_rows():
        yield FrameOutcome(str(row["path"]), bytes(row["response"]), bytes(row["error"]))
