"""What to ask of one completion; the same options over HTTP (query parameters) and gRPC (request fields)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fishdreamer_client.results import FovCircle


@dataclass(frozen=True)
class CompleteOptions:
    fov_circle: FovCircle | tuple[float, float, float] | None = None  # None: detected from the dark border
    include_confidence: bool = False
    include_source: bool = False  # the source map: 0 observed, 1 model, 2 classical fill
    include_completed: bool = True
    require_fov: bool | None = None  # refuse a frame with no fisheye border; None: the server's setting
    camera_id: str | None = None  # frames of one camera reuse one detected FoV circle
    reset_camera: bool = False
    image_format: str = "png"  # png, jpeg, webp; gRPC also raw
    image_quality: int | None = None
    label_format: str = "png"  # png, palette, gray, color, none

    def circle(self) -> FovCircle | None:
        if self.fov_circle is None or isinstance(self.fov_circle, FovCircle):
            return self.fov_circle
        return FovCircle(*map(float, self.fov_circle))

    def http_params(self) -> dict[str, str]:
        params: dict[str, Any] = {
            "include_confidence": self.include_confidence,
            "include_source": self.include_source,
            "include_completed": self.include_completed,
            "image_format": self.image_format,
            "label_format": self.label_format,
        }
        if circle := self.circle():
            params.update(cx=circle.cx, cy=circle.cy, r=circle.r)
        if self.require_fov is not None:
            params["require_fov"] = self.require_fov
        if self.camera_id is not None:
            params.update(camera_id=self.camera_id, reset_camera=self.reset_camera)
        if self.image_quality is not None:
            params["image_quality"] = self.image_quality
        return {k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in params.items()}

    def grpc_request(self, image: bytes, request_id: str = "") -> Any:
        from fishdreamer_client.grpc_gen import fishdreamer_pb2 as pb

        request = pb.CompleteRequest(
            image=image,
            include_confidence=self.include_confidence,
            include_source=self.include_source,
            omit_completed=not self.include_completed,
            request_id=request_id,
            label_format="" if self.label_format == "png" else self.label_format,
            image_format="" if self.image_format == "png" else self.image_format,
            image_quality=self.image_quality or 0,
            camera_id=self.camera_id or "",
            reset_camera=self.reset_camera,
        )
        if self.require_fov is not None:
            request.require_fov = self.require_fov
        if circle := self.circle():
            request.fov_circle.CopyFrom(pb.FovCircle(cx=circle.cx, cy=circle.cy, r=circle.r))
        return request
