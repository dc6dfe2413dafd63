"""``fishdreamer.v1.FishDreamer/GetCameraHealth``: the camera health store as protobuf."""

from __future__ import annotations

from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb

from service.core.cameras import MAX_LISTED, CameraHealth, CameraRecord
from service.core.errors import ErrorCode, ServiceError

DEFAULT_LISTED = 100
FILTERS = ("", "drifted", "not_fisheye")


def to_camera_health(record: CameraRecord) -> pb.CameraHealth:
    message = pb.CameraHealth(
        camera_id=record.camera_id,
        frames=record.frames,
        fov_given=record.given,
        fov_detected=record.detected,
        fov_fallback=record.fallback,
        fallback_rate=record.fallback_rate,
        fisheye=record.fisheye,
        drift_px=record.drift_px,
        max_drift_px=record.max_drift_px,
        drifted=record.drifted,
        first_seen=record.first_seen,
        last_seen=record.last_seen,
    )
    for field, circle in (("fov_circle", record.last_circle), ("estimated_fov_circle", record.estimate)):
        if circle is not None:
            getattr(message, field).CopyFrom(pb.FovCircle(cx=circle[0], cy=circle[1], r=circle[2]))
    for field in ("drifted_at", "latency_ms"):
        if getattr(record, field) is not None:
            setattr(message, field, getattr(record, field))
    if record.confidence_beyond_fov is not None:
        message.mean_confidence_beyond_fov = record.confidence_beyond_fov
    return message


def camera_health_list(store: CameraHealth, request: pb.GetCameraHealthRequest) -> pb.CameraHealthList:
    """One camera or the most recently seen; ``ServiceError`` (NOT_FOUND, INVALID_REQUEST) with what to send."""
    if request.camera_id:
        record = store.get(request.camera_id)
        if record is None:
            raise ServiceError(
                ErrorCode.NOT_FOUND,
                f"camera_id {request.camera_id!r} is not in the camera health store (no frame carried it, or it "
                f"was the least recently seen of more than {store.max_cameras})",
            )
        records = [record]
    else:
        if request.only not in FILTERS:
            raise ServiceError(ErrorCode.INVALID_REQUEST, f"only={request.only!r}; use '', 'drifted' or 'not_fisheye'")
        if not 0 <= request.limit <= MAX_LISTED:
            raise ServiceError(ErrorCode.INVALID_REQUEST, f"limit={request.limit}; use 0 ({DEFAULT_LISTED}) to 1000")
        records = store.recent(request.limit or DEFAULT_LISTED, request.only or None)
    summary = store.summary()
    return pb.CameraHealthList(
        tracked=summary["tracked"],
        max_cameras=summary["max_cameras"],
        drifted=summary["drifted"],
        not_fisheye=summary["not_fisheye"],
        cameras=[to_camera_health(record) for record in records],
    )
