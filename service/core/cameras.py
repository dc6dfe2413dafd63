"""Camera health: what the service learns about each camera over time, kept per ``camera_id``.

Frames that carry a ``camera_id`` update that camera's record: how its FoV circle was obtained
(given / detected / fallback), how far the circle moved from the camera's running estimate (px),
mean model confidence beyond the FoV, and latency. Records live in a bounded LRU store
(``camera_health_max_cameras``): a camera not seen for longest is forgotten first, so memory is
bounded whatever the id churn (about :data:`RECORD_BYTES` per camera, tests/test_cameras.py).

A detected circle is cached per camera (model.fov_cache), so a knocked lens would never be seen;
every ``camera_redetect_every`` frames the cache entry is dropped first and the circle detected
afresh. A circle more than ``camera_drift_px`` from the estimate marks the camera *drifted* until
a ``reset_camera`` request acknowledges the new mounting.

Prometheus gets aggregates only, never a per-camera label: a fleet's thousands of camera ids as
label values would be thousands of series per metric in every scrape and in the TSDB (the
cardinality that takes a Prometheus down); per-camera detail is at ``GET /v1/cameras/{id}``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Iterable
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

ESTIMATE_WEIGHT = 0.1  # a new circle's share of the running estimate (≈ the last 10 observations)
RATE_WEIGHT = 0.1  # a frame's share of the running fallback rate and means
FALLBACK_RATE_LIMIT = 0.5  # a camera falling back on more than half its recent frames is "not fisheye"
RECORD_BYTES = 1024  # the stated upper bound of one record in memory, id included (tested at the size limit)
DRIFT_BUCKETS_PX = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0)
CONFIDENCE_BUCKETS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
SOURCES = ("given", "detected", "fallback")
MAX_LISTED = 1000  # cameras one listing returns at most (HTTP and gRPC)


class CameraRecord:
    """One camera's health; slots keep it small (the store holds up to ``max_cameras`` of them)."""

    __slots__ = (
        "camera_id",
        "confidence_beyond_fov",
        "detected",
        "drift_px",
        "drifted",
        "drifted_at",
        "estimate",
        "fallback",
        "fallback_rate",
        "first_seen",
        "frames",
        "given",
        "last_circle",
        "last_seen",
        "latency_ms",
        "max_drift_px",
    )

    def __init__(self, camera_id: str, now: float) -> None:
        self.camera_id = camera_id
        self.frames = self.given = self.detected = self.fallback = 0
        self.estimate: tuple[float, float, float] | None = None  # running (cx, cy, r)
        self.last_circle: tuple[float, float, float] | None = None
        self.drift_px = self.max_drift_px = 0.0
        self.drifted = False
        self.drifted_at: float | None = None
        self.fallback_rate = 0.0
        self.confidence_beyond_fov: float | None = None  # running mean
        self.latency_ms: float | None = None  # running mean
        self.first_seen = self.last_seen = now

    @property
    def fisheye(self) -> bool:
        """False once most recent frames had no FoV border (the camera stopped being a fisheye)."""
        return self.fallback_rate <= FALLBACK_RATE_LIMIT

    def as_dict(self) -> dict[str, Any]:
        circle = self.last_circle
        estimate = self.estimate
        return {
            "camera_id": self.camera_id,
            "frames": self.frames,
            "fov_sources": {"given": self.given, "detected": self.detected, "fallback": self.fallback},
            "fallback_rate": round(self.fallback_rate, 4),
            "fisheye": self.fisheye,
            "fov_circle": None if circle is None else dict(zip(("cx", "cy", "r"), circle, strict=True)),
            "estimated_fov_circle": None
            if estimate is None
            else {k: round(v, 2) for k, v in zip(("cx", "cy", "r"), estimate, strict=True)},
            "drift_px": round(self.drift_px, 2),
            "max_drift_px": round(self.max_drift_px, 2),
            "drifted": self.drifted,
            "drifted_at": self.drifted_at,
            "mean_confidence_beyond_fov": _rounded(self.confidence_beyond_fov),
            "latency_ms": _rounded(self.latency_ms),
            "first_seen": self.first_seen,
            "last_seen": self.last_seen,
        }


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 4)


def _running(mean: float | None, value: float, weight: float) -> float:
    return value if mean is None else mean + weight * (value - mean)


def circle_drift_px(circle: tuple[float, float, float], estimate: tuple[float, float, float]) -> float:
    """How far a circle is from the estimate: its centre's move or its radius' change, whichever is larger."""
    return max(math.hypot(circle[0] - estimate[0], circle[1] - estimate[1]), abs(circle[2] - estimate[2]))


class CameraMetrics:
    """The fleet's camera health in Prometheus, aggregated over cameras (no per-camera label: see the module)."""

    def __init__(self, registry: CollectorRegistry, store: CameraHealth) -> None:
        self.frames = Counter(
            "fishdreamer_camera_frames",
            "Frames that carried a camera_id, by how their FoV circle was obtained (given, detected, fallback).",
            ["fov_source"],
            registry=registry,
        )
        self.drift = Histogram(
            "fishdreamer_camera_drift_pixels",
            "A measured FoV circle's distance from its camera's running estimate (px; given or detected circles).",
            buckets=DRIFT_BUCKETS_PX,
            registry=registry,
        )
        self.drift_events = Counter(
            "fishdreamer_camera_drift_events",
            "Cameras whose FoV circle moved past camera_drift_px (counted once per camera until reset_camera).",
            registry=registry,
        )
        self.confidence = Histogram(
            "fishdreamer_camera_confidence_beyond_fov",
            "Mean model confidence beyond the FoV, per frame of a camera.",
            buckets=CONFIDENCE_BUCKETS,
            registry=registry,
        )
        Gauge("fishdreamer_cameras_tracked", "Cameras in the health store.", registry=registry).set_function(
            lambda: float(len(store))
        )
        Gauge(
            "fishdreamer_cameras_drifted",
            "Cameras in the store whose FoV circle drifted past camera_drift_px (until reset_camera).",
            registry=registry,
        ).set_function(lambda: float(store.drifted_count))
        Gauge(
            "fishdreamer_cameras_falling_back",
            "Cameras in the store whose recent frames mostly had no FoV border (fallback rate over 0.5).",
            registry=registry,
        ).set_function(lambda: float(store.falling_back_count))
        for source in SOURCES:  # every series exists from the start, so rate() has a baseline
            self.frames.labels(fov_source=source)


class CameraHealth:
    """The bounded LRU store of :class:`CameraRecord` (thread-safe: stage threads and the loop share it)."""

    def __init__(
        self,
        max_cameras: int,
        *,
        drift_px: float = 8.0,
        redetect_every: int = 100,
        registry: CollectorRegistry | None = None,
    ) -> None:
        if max_cameras < 1:
            raise ValueError(f"camera_health_max_cameras must be at least 1, got {max_cameras}")
        self.max_cameras = max_cameras
        self.drift_limit_px = drift_px
        self.redetect_every = redetect_every
        self._records: OrderedDict[str, CameraRecord] = OrderedDict()
        self._lock = threading.Lock()
        self.drifted_count = 0
        self.falling_back_count = 0
        self.metrics = CameraMetrics(registry, self) if registry is not None else None

    def __len__(self) -> int:
        return len(self._records)

    def get(self, camera_id: str) -> CameraRecord | None:
        return self._records.get(camera_id)

    def recent(self, limit: int, only: str | None = None) -> list[CameraRecord]:
        """Up to ``limit`` records, the most recently seen first; ``only`` = "drifted" or "not_fisheye"."""
        chosen = []
        with self._lock:
            for record in reversed(self._records.values()):
                if (only == "drifted" and not record.drifted) or (only == "not_fisheye" and record.fisheye):
                    continue
                chosen.append(record)
                if len(chosen) >= limit:
                    break
        return chosen

    def redetect_due(self, camera_id: str) -> bool:
        """True on every ``redetect_every``-th frame of a known camera: its cached circle is checked afresh."""
        record = self._records.get(camera_id)
        return bool(self.redetect_every) and record is not None and record.frames % self.redetect_every == 0

    def reset(self, camera_id: str) -> None:
        """The caller says the lens was moved: a new estimate starts and the drift mark is cleared."""
        with self._lock:
            record = self._records.get(camera_id)
            if record is not None:
                if record.drifted:
                    self.drifted_count -= 1
                record.estimate = None
                record.drifted, record.drifted_at, record.drift_px, record.max_drift_px = False, None, 0.0, 0.0

    def observe(
        self,
        camera_id: str,
        fov_source: str,
        circle: tuple[float, float, float] | None,
        confidence_beyond_fov: float | None,
        latency_ms: float | None,
    ) -> CameraRecord:
        """One frame of ``camera_id`` (``circle``: the FoV circle it was served with; ignored on fallback)."""
        now = time.time()
        with self._lock:
            record = self._touch(camera_id, now)
            was_fisheye = record.fisheye
            record.frames += 1
            record.last_seen = now
            setattr(record, fov_source, getattr(record, fov_source) + 1)
            is_fallback = fov_source == "fallback"
            record.fallback_rate = _running(
                record.fallback_rate if record.frames > 1 else None, float(is_fallback), RATE_WEIGHT
            )
            drift = None
            if circle is not None and not is_fallback:  # the inscribed circle of a fallback measures nothing
                drift = self._follow_circle(record, circle, now)
            if confidence_beyond_fov is not None:
                mean = record.confidence_beyond_fov
                record.confidence_beyond_fov = _running(mean, confidence_beyond_fov, RATE_WEIGHT)
            if latency_ms is not None:
                record.latency_ms = _running(record.latency_ms, latency_ms, RATE_WEIGHT)
            if was_fisheye != record.fisheye:
                self.falling_back_count += 1 if was_fisheye else -1
        if self.metrics is not None:
            self.metrics.frames.labels(fov_source=fov_source).inc()
            if drift is not None:
                self.metrics.drift.observe(drift)
            if confidence_beyond_fov is not None:
                self.metrics.confidence.observe(confidence_beyond_fov)
        return record

    def _follow_circle(self, record: CameraRecord, circle: tuple[float, float, float], now: float) -> float | None:
        record.last_circle = circle
        estimate = record.estimate
        if estimate is None:
            record.estimate = circle
            return None
        drift = circle_drift_px(circle, estimate)
        record.drift_px = drift
        record.max_drift_px = max(record.max_drift_px, drift)
        record.estimate = tuple(e + ESTIMATE_WEIGHT * (c - e) for c, e in zip(circle, estimate, strict=True))
        if drift > self.drift_limit_px and not record.drifted:
            record.drifted, record.drifted_at = True, now
            self.drifted_count += 1
            if self.metrics is not None:
                self.metrics.drift_events.inc()
        return drift

    def _touch(self, camera_id: str, now: float) -> CameraRecord:
        record = self._records.get(camera_id)
        if record is not None:
            self._records.move_to_end(camera_id)
            return record
        record = self._records[camera_id] = CameraRecord(camera_id, now)
        while len(self._records) > self.max_cameras:
            _, evicted = self._records.popitem(last=False)
            self.drifted_count -= evicted.drifted
            self.falling_back_count -= not evicted.fisheye
        return record

    def summary(self) -> dict[str, Any]:
        return {
            "tracked": len(self),
            "max_cameras": self.max_cameras,
            "drifted": self.drifted_count,
            "not_fisheye": self.falling_back_count,
            "drift_limit_px": self.drift_limit_px,
            "redetect_every": self.redetect_every,
        }


def records_as_dicts(records: Iterable[CameraRecord]) -> list[dict[str, Any]]:
    return [record.as_dict() for record in records]


def before_frame(store: CameraHealth, predictor: Any, camera_id: str | None, given: bool, reset: bool) -> None:
    """A frame of ``camera_id`` is about to run: acknowledge a reset, or have its cached circle re-detected."""
    if camera_id is None:
        return
    if reset:
        store.reset(camera_id)
    elif not given and store.redetect_due(camera_id):
        fov_cache = getattr(predictor, "fov_cache", None)
        if fov_cache is not None:
            fov_cache.reset(camera_id)  # this frame detects afresh: a moved circle shows as drift


def after_frame(store: CameraHealth, camera_id: str | None, result: Any) -> None:
    """A frame of ``camera_id`` was served (``result``: a CompletionResult; None = refused for having no FoV)."""
    if camera_id is None:
        return
    if result is None:
        store.observe(camera_id, "fallback", None, None, None)
        return
    metrics = result.metrics
    circle = result.fov_circle
    store.observe(
        camera_id,
        metrics.fov_source,
        (float(circle.cx), float(circle.cy), float(circle.r)),
        metrics.mean_confidence.beyond_fov,
        metrics.timings_ms.total,
    )
