"""Prometheus metrics of one serving process, on a registry of its own (no global state)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    GCCollector,
    Histogram,
    PlatformCollector,
    ProcessCollector,
    disable_created_metrics,
    generate_latest,
)

disable_created_metrics()  # the *_created series double the output and no dashboard of ours reads them

LATENCY_BUCKETS_S = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
INFERENCE_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class ServiceMetrics:
    """Requests by route and status, latencies, batch sizes, queue depth and inference time."""

    content_type = CONTENT_TYPE_LATEST

    def __init__(self, max_batch_size: int) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        ProcessCollector(registry=self.registry)  # process_* (RSS, CPU seconds, open fds) from /proc, per pod
        PlatformCollector(registry=self.registry)  # python_info: the interpreter a pod runs
        GCCollector(registry=self.registry)  # python_gc_*: collections and collected objects per generation
        self.requests = Counter(
            "fishdreamer_requests",
            "Requests answered, by route (HTTP path or gRPC method) and status (HTTP code or gRPC code).",
            ["route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "fishdreamer_request_latency_seconds",
            "Time from request received to response ready, by route.",
            ["route"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.batch_size = Histogram(
            "fishdreamer_batch_size",
            "Frames per inference batch.",
            buckets=_batch_buckets(max_batch_size),
            registry=self.registry,
        )
        self.inference_time = Histogram(
            "fishdreamer_inference_seconds",
            "Model time per batch.",
            buckets=INFERENCE_BUCKETS_S,
            registry=self.registry,
        )
        self.queue_wait = Histogram(
            "fishdreamer_queue_wait_seconds",
            "Time a frame waited in the queue before its batch started.",
            buckets=INFERENCE_BUCKETS_S,
            registry=self.registry,
        )
        self.queue_depth = Gauge("fishdreamer_queue_depth", "Frames waiting for inference.", registry=self.registry)
        self.dropped = Counter(
            "fishdreamer_dropped_frames",
            "Frames dropped before inference, by reason (cancelled = caller left, deadline = too late).",
            ["reason"],
            registry=self.registry,
        )
        self.ready = Gauge("fishdreamer_ready", "1 when warmed up and accepting requests.", registry=self.registry)
        self.fov_circles = Counter(
            "fishdreamer_fov_circles",
            "Frames answered, by how their FoV circle was obtained (given, detected, fallback = no border found).",
            ["source"],
            registry=self.registry,
        )
        self.held_bytes = Gauge(
            "fishdreamer_held_bytes",
            "Bytes charged to a memory account now (body_buffer: bodies being received; request_memory: admitted).",
            ["account"],
            registry=self.registry,
        )
        self.held_peak_bytes = Gauge(
            "fishdreamer_held_peak_bytes",
            "The most bytes a memory account has held.",
            ["account"],
            registry=self.registry,
        )
        self.budget_bytes = Gauge(
            "fishdreamer_budget_bytes", "The budget of a memory account.", ["account"], registry=self.registry
        )

    def track_accounts(self, accounts: Iterable[Any]) -> None:
        for account in accounts:
            label = account.name.replace(" ", "_")
            self.held_bytes.labels(account=label).set_function(lambda a=account: float(a.held_bytes))
            self.held_peak_bytes.labels(account=label).set_function(lambda a=account: float(a.peak_bytes))
            self.budget_bytes.labels(account=label).set(account.budget_bytes)

    def track_queue_depth(self, depth: Callable[[], int]) -> None:
        self.queue_depth.set_function(lambda: float(depth()))

    def observe_batch(self, batch_size: int, inference_s: float) -> None:
        self.batch_size.observe(batch_size)
        self.inference_time.observe(inference_s)

    def observe_drop(self, reason: str) -> None:
        self.dropped.labels(reason=reason).inc()

    def observe_request(self, route: str, status: str | int, latency_s: float) -> None:
        self.requests.labels(route=route, status=str(status)).inc()
        self.latency.labels(route=route).observe(latency_s)

    def render(self) -> bytes:
        return generate_latest(self.registry)


def _batch_buckets(max_batch_size: int) -> tuple[float, ...]:
    sizes = sorted({1, 2, 4, 8, 16, 32, 64, 128, 256, max_batch_size})
    return tuple(float(s) for s in sizes if s <= max_batch_size)
