"""Every knob of the service in one object: environment variables ``FISHDREAMER_*`` and CLI flags.

A flag given to ``fishdreamer serve`` wins over the environment, which wins over the default.
"""

from __future__ import annotations

import argparse
import math
from typing import Any, Literal, get_args, get_origin

from pydantic import Field, FilePath, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from model.runtime.cpu_features import available_cpus

ENV_PREFIX = "FISHDREAMER_"
AUTO_BATCH_SIZE_CPU = 2
AUTO_BATCH_SIZE_CUDA = 8
MAX_AUTO_STAGE_THREADS = 4  # beyond 4 stage threads the batch (2 on a CPU) is the limit, not the threads


class ServiceSettings(BaseSettings):
    """Settings of one serving process (one model instance, one batching core, HTTP + gRPC)."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore", protected_namespaces=())

    # Model
    weights: str | None = Field(
        None, description="Weights directory (model.safetensors + config.json); unset = embedded default."
    )
    runtime: Literal["torch", "onnxruntime", "openvino", "auto"] = Field(
        "auto",
        description="Inference runtime; auto = the fastest of those installed, measured at start-up (and remembered "
        "in FISHDREAMER_CACHE for this machine and weights).",
    )
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="Device; auto = cuda when available.")
    precision: Literal["fp32", "bf16", "fp16", "auto"] = Field(
        "fp32",
        description="Inference precision; auto (with runtime auto) also tries bf16 where the CPU has hardware bf16.",
    )
    blend: Literal["weights", "blend", "model", "fill"] = Field(
        "weights",
        description="How the completed image mixes the model and the classical fill (model/blend.py): weights = "
        "as the weights' blend.json says (its calibrated table), model = the model alone in its canvas, fill = "
        "the classical fill alone; the fill always covers the frame beyond the model's canvas.",
    )
    torch_threads: int = Field(
        0,
        ge=0,
        description="CPU threads for inference (torch / ONNX Runtime / OpenVINO); 0 = half the cores available "
        "(at least 1): the other half runs decode/encode beside the model.",
    )

    # Batching core
    max_batch_size: int = Field(
        0,
        ge=0,
        le=256,
        description="A batch closes when it holds this many frames; 0 = auto (8 on CUDA, 2 on CPU, where "
        "larger batches cost more per frame).",
    )
    max_batch_delay_ms: float = Field(
        5.0, ge=0, le=10_000, description="...or when its first frame has waited this long (ms)."
    )
    batch_wait: Literal["arriving", "delay"] = Field(
        "arriving",
        description="arriving = a batch waits (at most max_batch_delay_ms) only while other frames are being "
        "decoded to join it, and closes at once when none is; delay = it always waits the delay out for a "
        "fuller batch (Triton's dynamic batcher).",
    )
    max_queue: int = Field(
        64,
        ge=1,
        description="Requests the server holds at once (decoding, queued, in the model or encoding); beyond "
        "this, requests are rejected at once, before their body is decoded.",
    )
    request_timeout_s: float = Field(
        30.0, gt=0, description="Deadline of a request without its own (gRPC deadline wins when shorter)."
    )
    stall_timeout_s: float = Field(
        60.0,
        gt=0,
        description="A batch still running after this long marks the server not ready (readiness 503, gRPC "
        "health NOT_SERVING, new requests 503) until it finishes: a stuck device stops taking traffic.",
    )
    warmup_batches: int = Field(1, ge=0, description="Full-size batches run at start before readiness.")
    pipeline_threads: int = Field(
        0,
        ge=0,
        description="Threads for decode / prepare / finish / encode (off the event loop); 0 = the cores "
        "available, at least 2 and at most 4.",
    )
    spare_threads: int = Field(
        1,
        ge=0,
        description="Threads a request borrows for its independent parts (the classical fill, the label PNGs) "
        "while fewer requests are in flight than stage threads: lower latency at low load; 0 = off.",
    )
    stream_max_in_flight: int = Field(
        32, ge=1, description="Frames one CompleteStream may have in flight on the server."
    )

    # Limits, enforced before expensive work
    max_body_bytes: int = Field(32 * 1024 * 1024, ge=1024, description="Largest request body / gRPC message (bytes).")
    max_pixels: int = Field(
        4096 * 4096, ge=64, description="Largest image (width × height), checked before full decode."
    )
    max_request_memory_mib: int = Field(
        1536,
        ge=16,
        description="Memory the admitted requests may account for together (MiB): each is charged its encoded "
        "bytes plus its working set by the pixels its header declares, so large frames are admitted fewer at a "
        "time; beyond, 429 / RESOURCE_EXHAUSTED. Must fit one max_pixels image (checked at start).",
    )
    max_body_buffer_mib: int = Field(
        256,
        ge=1,
        description="HTTP request bodies being received before admission, all connections together (MiB, by "
        "bytes actually received); a body that would pass it gets 429, one larger than all of it 413. A slow upload "
        "holds no inference slot.",
    )
    http_body_timeout_s: float = Field(
        60.0,
        gt=0,
        description="An HTTP request body must have arrived this long after its head; else 408 and the "
        "connection is closed.",
    )

    # Transports
    http_host: str = Field("127.0.0.1", description="HTTP bind address.")
    http_port: int = Field(8000, ge=0, le=65535, description="HTTP port; 0 disables HTTP.")
    grpc_host: str = Field("127.0.0.1", description="gRPC bind address.")
    grpc_port: int = Field(50051, ge=0, le=65535, description="gRPC port; 0 disables gRPC.")
    drain_timeout_s: float = Field(
        30.0, ge=0, description="On SIGTERM/SIGINT, how long in-flight requests may take to finish."
    )

    # Connection guards (slow, idle and flooding clients)
    http_limit_concurrency: int = Field(
        512,
        ge=1,
        description="HTTP connections held at once; beyond, a new connection is answered 503 and closed at accept.",
    )
    http_header_timeout_s: float = Field(
        10.0,
        gt=0,
        description="An HTTP request head (request line + headers) must arrive within this long of the connection "
        "opening, or of its first byte on a kept-alive connection; else 408 and close (idle sockets: close).",
    )
    http_keep_alive_timeout_s: float = Field(
        30.0, gt=0, description="An idle kept-alive HTTP connection is closed after this long."
    )
    grpc_max_concurrent_calls: int = Field(
        32,
        ge=1,
        description="FishDreamer gRPC calls (Complete, CompleteStream, GetModelInfo) open at once; beyond, "
        "RESOURCE_EXHAUSTED before the request message is received (health and reflection are not counted), "
        "so calls in flight hold at most this × max_body_bytes.",
    )
    grpc_max_probe_calls: int = Field(
        16,
        ge=1,
        description="gRPC health and reflection calls open at once (no key needed); one more ends the oldest "
        "(CANCELLED), so a probe is always served. A unary probe's message must arrive within "
        "http_header_timeout_s. Calls in receipt hold at most (this + grpc_max_concurrent_calls) × max_body_bytes.",
    )
    grpc_max_connections: int = Field(
        512, ge=1, description="gRPC (HTTP/2) connections held at once; beyond, a new one is closed at accept."
    )
    grpc_connection_idle_s: float = Field(
        120.0,
        gt=0,
        description="A gRPC connection with no call open this long is closed (GOAWAY; clients reconnect).",
    )

    require_fov: bool = Field(
        False,
        description="Refuse frames whose FoV border cannot be found (a plain photo: fov_source 'fallback') with "
        "fov_not_found (HTTP 422, gRPC FAILED_PRECONDITION) instead of assuming the inscribed circle and painting "
        "over the rest; a request's require_fov overrides it.",
    )

    camera_health_max_cameras: int = Field(
        10_000,
        ge=1,
        le=1_000_000,
        description="Cameras (camera_id) whose health is kept (GET /v1/cameras); the least recently seen is "
        "forgotten first. Under 1 KiB each.",
    )
    camera_drift_px: float = Field(
        8.0, gt=0, description="A camera's FoV circle this far (px) from its running estimate marks it drifted."
    )
    camera_redetect_every: int = Field(
        100,
        ge=0,
        description="Detect a camera's cached FoV circle afresh every this many of its frames (a knocked lens shows "
        "as drift); 0 = never.",
    )

    # Security (all off by default)
    api_key: SecretStr | None = Field(
        None,
        description="Require this key: HTTP 'X-API-Key' or 'Authorization: Bearer', gRPC metadata 'authorization: "
        "Bearer' or 'x-api-key'. Probes, docs and health stay open. Prefer the environment over the flag.",
    )
    http_tls_cert: FilePath | None = Field(None, description="PEM certificate chain: HTTPS (with the key).")
    http_tls_key: FilePath | None = Field(None, description="PEM private key of --http-tls-cert.")
    grpc_tls_cert: FilePath | None = Field(None, description="PEM certificate chain: gRPC over TLS (with the key).")
    grpc_tls_key: FilePath | None = Field(None, description="PEM private key of --grpc-tls-cert.")

    # Operations
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="Log level.")
    log_format: Literal["text", "json"] = Field("text", description="Log line format.")
    malloc_trim_threshold_mib: int = Field(
        128,
        ge=0,
        le=4096,
        description="glibc: freed memory each allocator arena keeps for the next frames instead of returning it to "
        "the OS (1280x960 frames: ~4,300 → ~100 page faults, 10-15 → 1-2 ms system CPU per frame); 0 = glibc's "
        "defaults.",
    )

    @model_validator(mode="after")
    def _one_transport(self) -> ServiceSettings:
        if self.http_port == 0 and self.grpc_port == 0:
            raise ValueError("http_port and grpc_port are both 0: enable at least one transport")
        if (self.grpc_tls_cert is None) != (self.grpc_tls_key is None):
            raise ValueError("gRPC TLS needs both grpc_tls_cert and grpc_tls_key (PEM files), or neither")
        if (self.http_tls_cert is None) != (self.http_tls_key is None):
            raise ValueError("HTTPS needs both http_tls_cert and http_tls_key (PEM files), or neither")
        return self

    @field_validator("api_key")
    @classmethod
    def _no_empty_key(cls, key: SecretStr | None) -> SecretStr | None:
        return key if key is not None and key.get_secret_value() else None  # an empty variable means "off"

    def fitted_to_batch(self, batch_s: float) -> tuple[ServiceSettings, list[str]]:
        """These settings with timeouts that a full batch of ``batch_s`` seconds fits, and what was changed.

        A model that takes tens of seconds per batch on a CPU (the release's ``fishdreamer-s``: 38.7 s
        of model time per 512×512 frame, docs/model.md "Release checkpoint") would time out every request at
        the default 30 s and mark the server stalled at every batch of 2. A default request timeout is
        raised to 3 batches (one ahead, its own, the stages), a default stall timeout to 5; a timeout
        the operator set is kept, with a warning when one batch does not fit in it.
        """
        update: dict[str, float] = {}
        notes: list[str] = []
        for name, batches in (("request_timeout_s", 3), ("stall_timeout_s", 5)):
            value, wanted = getattr(self, name), float(math.ceil(batches * batch_s))
            if name not in self.model_fields_set and wanted > value:
                update[name] = wanted
                notes.append(f"{name} {value:g} -> {wanted:g} s ({batches} warm-up batches of {batch_s:.1f} s)")
            elif name in self.model_fields_set and value < 1.5 * batch_s:
                notes.append(
                    f"{name} {value:g} s is shorter than 1.5 warm-up batches ({batch_s:.1f} s each): raise "
                    f"{flag_name(name)} or every batch will exceed it"
                )
        return (self.model_copy(update=update) if update else self), notes

    @property
    def max_batch_delay_s(self) -> float:
        return self.max_batch_delay_ms / 1000.0

    @property
    def inference_threads(self) -> int:
        """``torch_threads``, or half the cores this process may use (affinity mask, cgroup CPU quota).

        Measured on 2 shared cores (compact model, 256 px, batch 1): torch at 2 threads took 1.1-2.8 s
        per frame against 0.22-0.27 s at 1 thread, OpenVINO 0.17-0.25 s against 0.14-0.19 s: a runtime's
        parallel regions wait for their slowest thread, and with the stage threads (or another process)
        on the same cores one of them is always descheduled.
        """
        return self.torch_threads or max(1, available_cpus() // 2)

    @property
    def stage_threads(self) -> int:
        """``pipeline_threads``, or as many as the cores available (2-4): more only queue for the same cores."""
        return self.pipeline_threads or min(MAX_AUTO_STAGE_THREADS, max(2, available_cpus()))

    def batch_size_for(self, device: str) -> int:
        """The batch size in effect on ``device`` (the resolved one: "cpu" or "cuda")."""
        if self.max_batch_size:
            return self.max_batch_size
        # bench/bench_model.py and bench_service.py: on CPU, frames/s peak at batch 2 and fall beyond.
        return AUTO_BATCH_SIZE_CUDA if device.startswith("cuda") else AUTO_BATCH_SIZE_CPU


def flag_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def add_settings_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per setting; defaults stay unset so the environment still applies."""
    group = parser.add_argument_group("service settings (also FISHDREAMER_<NAME> environment variables)")
    for name, field in ServiceSettings.model_fields.items():
        annotation = field.annotation
        env = ENV_PREFIX + name.upper()
        help_text = f"{field.description} [env {env}, default {field.default!r}]"
        kwargs: dict[str, Any] = {"dest": name, "default": argparse.SUPPRESS, "help": help_text}
        choices = _literal_choices(annotation)
        if choices:
            kwargs["choices"] = choices
        elif annotation is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif annotation in (int, float):
            kwargs["type"] = annotation
        group.add_argument(flag_name(name), **kwargs)


def settings_from_args(args: argparse.Namespace) -> ServiceSettings:
    """Settings from the environment, overridden by the flags actually given."""
    given = {name: getattr(args, name) for name in ServiceSettings.model_fields if hasattr(args, name)}
    return ServiceSettings(**given)


def _literal_choices(annotation: Any) -> list[str] | None:
    if get_origin(annotation) is Literal:
        return list(get_args(annotation))
    return None
