"""A scene's global draws, made first and in this order: lighting (weather), road layout, camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.data.street_canvas import Camera
from model.data.synthstreet.palette import Colour


@dataclass(frozen=True)
class Lighting:
    sky_zenith: Colour
    sky_horizon: Colour
    sun_side: int  # -1 sun from the left, +1 from the right, 0 overcast
    shade: dict[str, float]  # face → brightness factor: "front", "left", "right", "top"
    haze_distance: float  # m; aerial perspective blends toward the horizon colour


@dataclass(frozen=True)
class RoadLayout:
    lane_width: float
    lanes_left: int  # oncoming lanes, u < 0
    lanes_right: int  # lanes in the camera's direction, u > 0
    parking: tuple[bool, bool]  # a parking lane on the (left, right)
    sidewalk: tuple[float, float]  # widths (left, right)
    kinds: tuple[str, str]  # "urban" | "park" | "suburb" for (left, right)

    def road_edge(self, side: int) -> float:
        """Lateral u of the curb on ``side`` (-1 left, +1 right)."""
        lanes = self.lanes_left if side < 0 else self.lanes_right
        parking = self.parking[0 if side < 0 else 1]
        return side * (lanes * self.lane_width + (2.3 if parking else 0.0))

    def sidewalk_edge(self, side: int) -> float:
        return self.road_edge(side) + side * self.sidewalk[0 if side < 0 else 1]


def sample_lighting(rng: np.random.Generator) -> Lighting:
    weather = rng.choice(["sunny", "sunny", "overcast", "hazy", "dusk"])
    if weather == "sunny":
        zenith = (rng.uniform(40, 90), rng.uniform(100, 150), rng.uniform(190, 240))
        horizon = (rng.uniform(170, 215), rng.uniform(195, 225), rng.uniform(225, 250))
    elif weather == "overcast":
        grey = rng.uniform(150, 210)
        zenith = (grey - 15, grey - 10, grey)
        horizon = (grey + 20, grey + 22, grey + 25)
    elif weather == "hazy":
        zenith = (rng.uniform(120, 160), rng.uniform(150, 180), rng.uniform(190, 220))
        horizon = (rng.uniform(200, 230), rng.uniform(205, 230), rng.uniform(210, 235))
    else:
        zenith = (rng.uniform(40, 80), rng.uniform(50, 90), rng.uniform(110, 160))
        horizon = (rng.uniform(220, 250), rng.uniform(140, 180), rng.uniform(90, 130))
    sun_side = 0 if weather in ("overcast", "hazy") else int(rng.choice([-1, 1]))
    if sun_side == 0:
        shade = {"front": 0.9, "left": rng.uniform(0.8, 0.9), "right": rng.uniform(0.8, 0.9), "top": 1.0}
    else:
        lit, dark = rng.uniform(0.95, 1.1), rng.uniform(0.5, 0.7)
        # a face whose normal points toward the sun is lit; "left" faces point to -X
        shade = {
            "front": rng.uniform(0.7, 0.95),
            "left": lit if sun_side < 0 else dark,
            "right": lit if sun_side > 0 else dark,
            "top": 1.05,
        }
    haze = {"sunny": (500, 1500), "overcast": (250, 700), "hazy": (120, 300), "dusk": (300, 900)}[weather]
    return Lighting(zenith, horizon, sun_side, shade, float(rng.uniform(*haze)))


def sample_layout(rng: np.random.Generator) -> RoadLayout:
    kinds = tuple(rng.choice(["urban", "urban", "urban", "park", "suburb"], size=2))
    return RoadLayout(
        lane_width=float(rng.uniform(3.0, 3.7)),
        lanes_left=int(rng.choice([1, 1, 2])),
        lanes_right=int(rng.choice([1, 1, 2])),
        parking=(bool(rng.random() < 0.45), bool(rng.random() < 0.45)),
        sidewalk=(float(rng.uniform(2.0, 5.0)), float(rng.uniform(2.0, 5.0))),
        kinds=(str(kinds[0]), str(kinds[1])),
    )


def sample_camera(rng: np.random.Generator, layout: RoadLayout, width: int, height: int) -> Camera:
    """A camera in one of the right-hand lanes, looking down the road."""
    w, h = width, height
    lane = int(rng.integers(0, layout.lanes_right))
    camera_u = (lane + 0.5) * layout.lane_width + rng.uniform(-0.4, 0.4)
    return Camera(
        width=w,
        height=h,
        focal=float(h * rng.uniform(0.8, 1.15)),
        centre_x=float(w / 2 + rng.uniform(-0.08, 0.08) * h),
        horizon_y=float(h * rng.uniform(0.40, 0.52)),
        camera_height=float(rng.uniform(1.3, 1.8)),
        road_offset=-camera_u,
        curve=float(rng.uniform(-1.0, 1.0) * 0.0015 if rng.random() < 0.6 else 0.0),
    )
