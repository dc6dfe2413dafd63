"""``GET /v1/cameras`` and ``GET /v1/cameras/{camera_id}``: the camera health store over HTTP."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from service.core.cameras import MAX_LISTED, CameraHealth, records_as_dicts
from service.core.errors import ErrorCode


class Circle(BaseModel):
    cx: float
    cy: float
    r: float


class CameraHealthRecord(BaseModel):
    camera_id: str
    frames: int = Field(description="Frames seen with this camera_id (since it entered the store).")
    fov_sources: dict[str, int] = Field(description="Frames by how the FoV circle was obtained.")
    fallback_rate: float = Field(description="Running share of recent frames with no FoV border found (0..1).")
    fisheye: bool = Field(description="False once most recent frames had no FoV border.")
    fov_circle: Circle | None = Field(description="The last measured (given or detected) FoV circle, input px.")
    estimated_fov_circle: Circle | None = Field(description="The camera's running estimate of its circle.")
    drift_px: float = Field(description="The last measured circle's distance from the estimate before it (px).")
    max_drift_px: float
    drifted: bool = Field(description="A circle moved past the drift limit; cleared by a reset_camera request.")
    drifted_at: float | None = Field(description="Unix time the camera was marked drifted.")
    mean_confidence_beyond_fov: float | None = Field(description="Running mean over recent frames.")
    latency_ms: float | None = Field(description="Running mean of the frames' total time in the service.")
    first_seen: float
    last_seen: float


class CameraError(BaseModel):
    """The service's error shape (service.http.app.ErrorResponse), for the statuses these routes answer."""

    error: str = Field(description="Stable machine-readable code: not_found, invalid_request.")
    detail: str = Field(description="What went wrong and what to send instead.")


ERRORS = {422: {"model": CameraError, "description": "A query parameter out of range or of the wrong kind."}}


class CameraList(BaseModel):
    tracked: int = Field(description="Cameras in the store.")
    max_cameras: int = Field(description="The store's bound (camera_health_max_cameras).")
    drifted: int
    not_fisheye: int
    drift_limit_px: float
    redetect_every: int
    cameras: list[CameraHealthRecord] = Field(description="The most recently seen first, up to limit.")


def create_router(store: CameraHealth) -> APIRouter:
    router = APIRouter(prefix="/v1/cameras", tags=["camera health"])

    @router.get(
        "", response_model=CameraList, responses=ERRORS, summary="Camera health: the most recently seen cameras"
    )
    async def list_cameras(
        limit: int = Query(100, ge=1, le=MAX_LISTED, description="How many cameras to list."),
        only: Literal["drifted", "not_fisheye"] | None = Query(None, description="Only cameras in this state."),
    ) -> JSONResponse:
        return JSONResponse({**store.summary(), "cameras": records_as_dicts(store.recent(limit, only))})

    @router.get(
        "/{camera_id:path}",  # an id may hold "/" (sent URL-encoded or not)
        response_model=CameraHealthRecord,
        responses={404: {"model": CameraError, "description": "No frame of this camera_id is in the store."}, **ERRORS},
        summary="Camera health: one camera",
    )
    async def camera(camera_id: str) -> JSONResponse:
        record = store.get(camera_id)
        if record is None:
            detail = (
                f"camera_id {camera_id[:128]!r} is not in the camera health store (no frame carried it, or it was the "
                f"least recently seen of more than {store.max_cameras}); send frames with this camera_id"
            )
            return JSONResponse({"error": ErrorCode.NOT_FOUND.value, "detail": detail}, status_code=404)
        return JSONResponse(record.as_dict())

    return router
