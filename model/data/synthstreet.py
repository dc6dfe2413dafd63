"""SynthStreet: procedural perspective driving scenes with pixel-exact Cityscapes trainId labels.

One seed → one scene, bit for bit: every random draw comes from ``np.random.default_rng(seed)`` and
every pixel is painted by OpenCV's integer rasteriser. Sample ``k`` of a run started with ``--seed S``
uses seed ``S + k``, so any sample can be regenerated alone and runs are resumable and parallel.

A scene is a pinhole view down a (possibly curving) road: sky with clouds and a hazy skyline, road
with lanes, lane markings and crosswalks, curbs and sidewalks, then per side an urban street of
facades with windows, a park (terrain, hedges, fences or walls, trees) or a suburb of low houses;
street lamps, sign posts, traffic lights, trees, people, cyclists, parked and moving cars, trucks and
buses at metric positions; building shadows, face shading, aerial haze, texture noise, colour grading,
blur and sensor noise. Painting is far to near, and each polygon is painted into the image and the
label map by the same call.

Fixed splits of SynthStreet-BF (``fishdreamer synthstreet-bf``): train = seeds ``TRAIN_SEED + k``,
val = seeds ``VAL_SEED + k`` (500 samples); the streams cannot overlap below a million samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from model.data.street_canvas import Camera, Canvas, smooth_noise
from model.labels import CLASS_NAMES

TRAIN_SEED = 0
VAL_SEED = 1_000_000
VAL_COUNT = 500
DEFAULT_WIDTH = 1024
DEFAULT_HEIGHT = 512

_ID = {name: index for index, name in enumerate(CLASS_NAMES)}
ROAD, SIDEWALK, BUILDING, WALL, FENCE = (_ID[n] for n in ("road", "sidewalk", "building", "wall", "fence"))
POLE, LIGHT, SIGN, VEGETATION, TERRAIN = (
    _ID[n] for n in ("pole", "traffic light", "traffic sign", "vegetation", "terrain")
)
SKY, PERSON, RIDER, CAR, TRUCK, BUS = (_ID[n] for n in ("sky", "person", "rider", "car", "truck", "bus"))
BICYCLE = _ID["bicycle"]

Colour = tuple[float, float, float]

# Per-class texture amplitudes (grey levels): fine grain, mid-scale blotches, large-scale variation.
_TEXTURE = {
    ROAD: (7.0, 5.0, 9.0),
    SIDEWALK: (6.0, 6.0, 7.0),
    BUILDING: (4.0, 6.0, 9.0),
    WALL: (6.0, 7.0, 6.0),
    FENCE: (5.0, 3.0, 3.0),
    POLE: (2.0, 2.0, 2.0),
    LIGHT: (2.0, 1.0, 1.0),
    SIGN: (2.0, 1.0, 1.0),
    VEGETATION: (14.0, 18.0, 10.0),
    TERRAIN: (10.0, 12.0, 10.0),
    SKY: (0.8, 1.0, 5.0),
    PERSON: (3.0, 3.0, 2.0),
    RIDER: (3.0, 3.0, 2.0),
    CAR: (2.0, 2.0, 3.0),
    TRUCK: (3.0, 3.0, 3.0),
    BUS: (3.0, 3.0, 3.0),
    BICYCLE: (2.0, 1.0, 1.0),
}


def _texture_luts() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    luts = np.zeros((3, 256), dtype=np.float32)
    for label, amps in _TEXTURE.items():
        luts[:, label] = amps
    return luts[0], luts[1], luts[2]


_FINE_LUT, _MID_LUT, _LARGE_LUT = _texture_luts()

_CAR_PAINTS: tuple[Colour, ...] = (
    (235, 235, 235), (25, 25, 28), (160, 162, 168), (110, 112, 118), (150, 25, 25), (30, 55, 120),
    (20, 70, 45), (200, 180, 140), (90, 20, 30), (60, 90, 140), (210, 120, 30), (245, 245, 240),
)  # fmt: skip
_FACADES: tuple[Colour, ...] = (
    (190, 175, 150), (160, 140, 120), (140, 130, 125), (200, 195, 185), (120, 95, 80), (175, 160, 140),
    (110, 110, 115), (215, 205, 180), (150, 110, 90), (185, 190, 195), (95, 85, 80), (170, 150, 110),
)  # fmt: skip
_CLOTHES: tuple[Colour, ...] = (
    (30, 30, 35), (60, 60, 70), (20, 40, 90), (140, 30, 30), (200, 200, 200), (90, 70, 50),
    (40, 90, 60), (170, 140, 100), (120, 120, 130), (200, 160, 40), (80, 30, 90), (230, 230, 220),
)  # fmt: skip
_SKIN: tuple[Colour, ...] = ((235, 200, 170), (210, 165, 130), (170, 120, 90), (120, 80, 55), (90, 60, 45))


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


def render(seed: int, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """One scene: RGB uint8 [height, width, 3] and trainIds uint8 [height, width] (no void)."""
    return _Scene(np.random.default_rng(seed), width, height).render()


class _Scene:
    def __init__(self, rng: np.random.Generator, width: int, height: int) -> None:
        self.rng = rng
        self.width, self.height = width, height
        self.lighting = self._sample_lighting()
        self.layout = self._sample_layout()
        self.camera = self._sample_camera()
        self.canvas = Canvas(width, height, fill_label=SKY)
        self.shadow = np.zeros((height, width), dtype=np.uint8)
        self.objects: list[tuple[float, Callable[[], None]]] = []  # (depth, painter) for far-to-near
        self.far = 2000.0

    # --- sampling -------------------------------------------------------------------------------
    def _sample_lighting(self) -> Lighting:
        rng = self.rng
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

    def _sample_layout(self) -> RoadLayout:
        rng = self.rng
        kinds = tuple(rng.choice(["urban", "urban", "urban", "park", "suburb"], size=2))
        return RoadLayout(
            lane_width=float(rng.uniform(3.0, 3.7)),
            lanes_left=int(rng.choice([1, 1, 2])),
            lanes_right=int(rng.choice([1, 1, 2])),
            parking=(bool(rng.random() < 0.45), bool(rng.random() < 0.45)),
            sidewalk=(float(rng.uniform(2.0, 5.0)), float(rng.uniform(2.0, 5.0))),
            kinds=(str(kinds[0]), str(kinds[1])),
        )

    def _sample_camera(self) -> Camera:
        rng, w, h = self.rng, self.width, self.height
        lane = int(rng.integers(0, self.layout.lanes_right))
        camera_u = (lane + 0.5) * self.layout.lane_width + rng.uniform(-0.4, 0.4)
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

    # --- colour helpers -------------------------------------------------------------------------
    def tint(self, colour: Colour, depth: float, face: str = "front") -> Colour:
        """Face shading, then aerial haze toward the horizon colour with depth."""
        shade = self.lighting.shade.get(face, 1.0)
        mix = 1.0 - math.exp(-max(depth, 0.0) / self.lighting.haze_distance)
        haze = self.lighting.sky_horizon
        return tuple(c * shade * (1 - mix) + hz * mix for c, hz in zip(colour, haze, strict=True))  # type: ignore[return-value]

    def jitter(self, colour: Colour, amount: float) -> Colour:
        brightness = self.rng.uniform(1 - amount, 1 + amount)
        return tuple(float(np.clip(c * brightness + self.rng.uniform(-8, 8), 0, 255)) for c in colour)  # type: ignore[return-value]

    def pick(self, palette: tuple[Colour, ...]) -> Colour:
        return palette[int(self.rng.integers(0, len(palette)))]

    def side_face(self, side: int) -> str:
        """Which way a roadside facade on ``side`` faces: toward the road."""
        return "right" if side < 0 else "left"

    # --- rendering ------------------------------------------------------------------------------
    def render(self) -> tuple[np.ndarray, np.ndarray]:
        self._sky()
        self._skyline()
        self._ground()
        self._markings()
        for side in (-1, 1):
            self._roadside(side)
        self._traffic()
        self._people()
        self._apply_shadow()
        for _, paint in sorted(self.objects, key=lambda item: -item[0]):
            paint()
        return self._finish(), self.canvas.label

    def _sky(self) -> None:
        w = self.width
        h = min(self.height, math.ceil(self.camera.horizon_y) + 2)  # the ground covers every row below
        horizon = self.camera.horizon_y
        t = np.clip(1.0 - np.arange(h, dtype=np.float32) / max(horizon, 1.0), 0.0, 1.0) ** 0.6
        zen = np.array(self.lighting.sky_zenith, dtype=np.float32)
        hor = np.array(self.lighting.sky_horizon, dtype=np.float32)
        rows = hor[None, :] * (1 - t[:, None]) + zen[None, :] * t[:, None]
        sky = np.broadcast_to(rows[:, None, :], (h, w, 3))
        if self.rng.random() < 0.75:
            clouds = smooth_noise(self.rng, h, w, int(self.rng.integers(30, 90)))
            clouds += 0.5 * smooth_noise(self.rng, h, w, 12)
            cover = float(self.rng.uniform(-0.3, 1.2))
            alpha = np.clip((clouds - cover) * 0.8, 0.0, 0.85)[..., None]
            white = np.array([245, 245, 248], dtype=np.float32) * self.rng.uniform(0.8, 1.0)
            sky = sky * (1 - alpha) + white * alpha
        self.canvas.image[:h] = np.clip(sky, 0, 255).astype(np.uint8)

    def _skyline(self) -> None:
        cam, rng = self.camera, self.rng
        depth = float(rng.uniform(250, 450))
        base = cam.ground_y(depth) + 3
        ppm = cam.pixels_per_metre(depth)
        x = -10.0
        while x < self.width + 10:
            seg = float(rng.uniform(15, 90))
            kind = rng.random()
            if kind < 0.5:
                top = base - ppm * rng.uniform(8, 60)
                shape = np.array([[x, base], [x, top], [x + seg, top], [x + seg, base]])
                colour = self.tint(self.jitter(self.pick(_FACADES), 0.15), depth)
                self.canvas.polygon(shape, colour, BUILDING)
            elif kind < 0.85:
                xs = np.linspace(x, x + seg, 8)
                tops = base - ppm * rng.uniform(6, 18, size=8)
                shape = np.concatenate([[[x, base]], np.stack([xs, tops], 1), [[x + seg, base]]])
                green = (rng.uniform(40, 80), rng.uniform(70, 110), rng.uniform(30, 60))
                self.canvas.polygon(shape, self.tint(green, depth), VEGETATION)
            x += seg

    def _ground(self) -> None:
        cam, lay, rng = self.camera, self.layout, self.rng
        near = max(0.6, cam.near_ground_depth() * 0.7)
        asphalt = self.jitter((95, 95, 98), 0.2)
        pavement = self.jitter((150, 145, 140), 0.15)
        grass = (rng.uniform(70, 110), rng.uniform(110, 150), rng.uniform(40, 70))
        for side in (-1, 1):
            outer = lay.sidewalk_edge(side)
            kind = lay.kinds[0 if side < 0 else 1]
            ground = TERRAIN if kind in ("park", "suburb") else SIDEWALK
            colour = grass if ground == TERRAIN else pavement
            self._band(outer, side * 400.0, near, colour, ground)
            self._band(lay.road_edge(side), outer, near, pavement, SIDEWALK)
            curb = lay.road_edge(side)
            self._band(curb, curb + side * 0.25, near, self.jitter((175, 172, 168), 0.1), SIDEWALK)
        self._band(lay.road_edge(-1), lay.road_edge(1), near, asphalt, ROAD)

    def _band(self, u0: float, u1: float, near: float, colour: Colour, label: int) -> None:
        """Paint a ground band in depth slices so the haze fades it toward the horizon."""
        edges = [near, 8.0, 20.0, 45.0, 90.0, 180.0, 400.0, self.far]
        edges = sorted({max(near, e) for e in edges})
        for z0, z1 in zip(edges[::-1][1:], edges[::-1][:-1], strict=True):  # far first
            face = "top"
            shape = self.camera.ground_band(u0, u1, z0, z1, steps=12)
            self.canvas.polygon(shape, self.tint(colour, 0.5 * (z0 + z1), face), label)

    def _markings(self) -> None:
        cam, lay, rng = self.camera, self.layout, self.rng
        paint = (rng.uniform(200, 235),) * 3
        paint = self.jitter(paint, 0.08)  # type: ignore[arg-type]
        near = max(0.6, cam.near_ground_depth() * 0.7)
        lw = lay.lane_width
        width = float(rng.uniform(0.10, 0.16))
        # centre line: dashed, double solid or none
        centre_style = rng.choice(["dashed", "solid", "double"])
        dash, gap = float(rng.uniform(2.5, 4.0)), float(rng.uniform(4.0, 8.0))
        yellow = (rng.uniform(200, 230), rng.uniform(170, 200), rng.uniform(40, 80))
        centre_colour = yellow if rng.random() < 0.3 else paint
        if centre_style == "dashed":
            self._dashes(0.0, width, near, 120.0, dash, gap, centre_colour)
        elif centre_style == "solid":
            self._stripe(0.0, width, near, centre_colour)
        else:
            self._stripe(-0.12, width, near, centre_colour)
            self._stripe(0.12, width, near, centre_colour)
        for k in range(1, lay.lanes_right):
            self._dashes(k * lw, width, near, 120.0, dash, gap, paint)
        for k in range(1, lay.lanes_left):
            self._dashes(-k * lw, width, near, 120.0, dash, gap, paint)
        for side in (-1, 1):
            lanes = lay.lanes_left if side < 0 else lay.lanes_right
            self._stripe(side * (lanes * lw - 0.3), width, near, paint)
        if rng.random() < 0.35:
            z0 = float(rng.uniform(7, 30))
            self.crosswalk = (z0, z0 + float(rng.uniform(3.0, 4.5)))
            u0, u1 = lay.road_edge(-1), lay.road_edge(1)
            stripe = float(rng.uniform(0.4, 0.6))
            shapes = [
                cam.ground_band(u, u + stripe, self.crosswalk[0], self.crosswalk[1], steps=2)
                for u in np.arange(u0 + 0.3, u1 - 0.3, 2 * stripe)
            ]
            self.canvas.polygons(shapes, self.tint(paint, z0, "top"), None)
        else:
            self.crosswalk = None

    def _stripe(self, u: float, width: float, near: float, colour: Colour) -> None:
        shape = self.camera.ground_band(u - width / 2, u + width / 2, near, 250.0, steps=20)
        self.canvas.polygon(shape, self.tint(colour, 30.0, "top"), None)

    def _dashes(self, u: float, width: float, near: float, far: float, dash: float, gap: float, colour) -> None:
        start = near - self.rng.uniform(0, dash + gap)
        shapes = []
        z = start
        while z < far:
            z0, z1 = max(z, near), z + dash
            if z1 > near:
                shapes.append(self.camera.ground_band(u - width / 2, u + width / 2, z0, z1, steps=2))
            z += dash + gap
        self.canvas.polygons(shapes, self.tint(colour, 25.0, "top"), None)

    def _apply_shadow(self) -> None:
        if self.shadow.any():
            factor = 0.55 if self.lighting.sun_side else 0.8
            dark = self.shadow.astype(bool)
            self.canvas.image[dark] = (self.canvas.image[dark] * factor).astype(np.uint8)

    def _shadow_polygon(self, points: np.ndarray) -> None:
        fixed = np.round(np.clip(points, -16000, 16000) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(self.shadow, [fixed], 1, cv2.LINE_8, 4)

    def add(self, depth: float, painter: Callable[[], None]) -> None:
        self.objects.append((depth, painter))

    # --- roadside -------------------------------------------------------------------------------
    def _roadside(self, side: int) -> None:
        lay, rng = self.layout, self.rng
        kind = lay.kinds[0 if side < 0 else 1]
        curb, outer = lay.road_edge(side), lay.sidewalk_edge(side)
        if kind == "urban":
            self._street_of_buildings(side, outer, low=False)
        elif kind == "suburb":
            self._yard_edge(side, outer)
            self._street_of_buildings(side, outer + side * rng.uniform(4.0, 10.0), low=True)
        else:
            self._yard_edge(side, outer)
            self._park_trees(side, outer)
        if rng.random() < 0.85:
            spacing = float(rng.uniform(22, 40))
            for z in np.arange(rng.uniform(3, spacing), 130, spacing):
                self._street_lamp(side, curb + side * 0.5, float(z))
        if rng.random() < 0.55:
            spacing = float(rng.uniform(7, 14))
            u = curb + side * rng.uniform(0.9, 1.4)
            for z in np.arange(rng.uniform(2, spacing), 110, spacing):
                if rng.random() < 0.9:
                    self._tree(u, float(z), scale=float(rng.uniform(0.7, 1.2)))
        for _ in range(int(rng.integers(0, 4))):
            self._sign_post(side, curb + side * rng.uniform(0.3, 0.8), float(rng.uniform(4, 70)))
        if rng.random() < 0.35:
            self._traffic_light(side, curb + side * 0.4, float(rng.uniform(8, 45)))
        if lay.parking[0 if side < 0 else 1]:
            self._parked_cars(side)

    def _street_of_buildings(self, side: int, facade_u: float, low: bool) -> None:
        rng = self.rng
        z = float(rng.uniform(-4.0, 6.0))
        while z < 220:
            length = float(rng.uniform(6, 18) if low else rng.uniform(10, 45))
            if rng.random() < (0.35 if low else 0.15):
                z += float(rng.uniform(3, 12))  # a gap: side street, driveway
                continue
            setback = float(rng.uniform(0, 3.0) if low or rng.random() < 0.3 else 0.0)
            height = float(rng.uniform(4.5, 9.0) if low else rng.uniform(8, 35))
            z0 = max(z, 0.6)
            z1 = z + length
            self._building(side, facade_u + side * setback, z0, z1, height, gap_before=True)
            z = z1

    def _building(self, side: int, u: float, z0: float, z1: float, height: float, gap_before: bool) -> None:
        cam, rng = self.camera, self.rng
        base = self.jitter(self.pick(_FACADES), 0.15)
        depth = float(rng.uniform(10, 20))
        floor_h = float(rng.uniform(2.9, 3.6))
        window_w = float(rng.uniform(1.0, 1.8))
        spacing = window_w + float(rng.uniform(0.8, 2.5))
        window_h = float(rng.uniform(1.2, 1.9))
        glass = (rng.uniform(40, 80), rng.uniform(50, 90), rng.uniform(60, 110))
        face = self.side_face(side)
        if self.lighting.sun_side == -side:  # sun behind this side's buildings: the road side is in shadow
            pass
        elif self.lighting.sun_side == side:
            reach = height * rng.uniform(0.3, 0.9)
            self._shadow_polygon(cam.ground_band(u - side * reach, u, max(z0, 0.6), z1, steps=6))

        def paint() -> None:
            canvas = self.canvas
            if gap_before and z0 > 0.6:
                end_wall = cam.front_quad(
                    min(u, u + side * depth), max(u, u + side * depth), z0, 0.0, height, anchor_u=u
                )
                canvas.polygon(end_wall, self.tint(base, z0, "front"), BUILDING)
            facade = cam.side_quad(u, z0, z1, 0.0, height)
            canvas.polygon(facade, self.tint(base, 0.5 * (z0 + z1), face), BUILDING)
            top = cam.side_quad(u, z0, z1, height - 0.6, height)
            canvas.polygon(top, self.tint(self.jitter(base, 0.1), 0.5 * (z0 + z1), face), None)
            # windows in rows of floors; skipped where they would be under ~1.5 px
            shapes_by_group: list[list[np.ndarray]] = [[], [], []]
            floors = int((height - 1.0) // floor_h)
            zs = np.arange(z0 + 0.8, z1 - window_w - 0.3, spacing)
            for floor in range(floors):
                y0 = floor * floor_h + (floor_h - window_h) * 0.55
                if floor == 0:
                    y0, y1 = 0.4, floor_h * 0.8
                else:
                    y1 = y0 + window_h
                for zw in zs:
                    if cam.pixels_per_metre(zw) * window_w * 0.2 < 0.4:
                        break
                    pts = cam.plane_point(
                        u, z0, z1, np.array([zw, zw, zw + window_w, zw + window_w]), np.array([y0, y1, y1, y0])
                    )
                    shapes_by_group[int(rng.integers(0, 3))].append(pts)
            for group, shapes in enumerate(shapes_by_group):
                brightness = (0.8, 1.0, 1.5)[group]
                colour = tuple(c * brightness for c in glass)
                canvas.polygons(shapes, self.tint(colour, 0.5 * (z0 + z1), face), None)  # type: ignore[arg-type]

        self.add(max(z0, 0.6) + 1000.0, paint)  # buildings paint before anything on the street

    def _yard_edge(self, side: int, u: float) -> None:
        """A wall, fence or hedge along the back of the sidewalk, in segments."""
        rng = self.rng
        z = float(rng.uniform(-2, 5))
        while z < 150:
            length = float(rng.uniform(8, 40))
            kind = rng.choice(["wall", "fence", "hedge", "none"], p=[0.25, 0.3, 0.25, 0.2])
            z0, z1 = max(z, 0.6), z + length
            if kind == "wall":
                self._wall(side, u + side * 0.1, z0, z1, float(rng.uniform(0.8, 2.2)))
            elif kind == "fence":
                self._fence(side, u + side * 0.1, z0, z1, float(rng.uniform(1.0, 2.0)))
            elif kind == "hedge":
                self._hedge(side, u + side * 0.5, z0, z1, float(rng.uniform(0.8, 1.6)))
            z = z1 + float(rng.uniform(0, 6))

    def _wall(self, side: int, u: float, z0: float, z1: float, height: float) -> None:
        cam = self.camera
        colour = self.jitter((150, 140, 130) if self.rng.random() < 0.5 else (110, 105, 100), 0.2)
        face = self.side_face(side)

        def paint() -> None:
            self.canvas.polygon(cam.side_quad(u, z0, z1, 0, height), self.tint(colour, z0 + 5, face), WALL)
            self.canvas.polygon(cam.front_quad(u, u + side * 0.3, z0, 0, height, anchor_u=u),
                                self.tint(colour, z0, "front"), WALL)  # fmt: skip
            cap = cam.side_quad(u, z0, z1, height - 0.12, height)
            self.canvas.polygon(cap, self.tint(self.jitter(colour, 0.2), z0 + 5, face), None)

        self.add(z0 + 0.3, paint)

    def _fence(self, side: int, u: float, z0: float, z1: float, height: float) -> None:
        cam, rng = self.camera, self.rng
        colour = self.jitter((90, 95, 90) if rng.random() < 0.6 else (160, 130, 95), 0.2)
        face = self.side_face(side)
        post_gap = float(rng.uniform(2.0, 3.0))

        def paint() -> None:
            canvas = self.canvas
            panel = cam.side_quad(u, z0, z1, 0.0, height)
            # the mesh between posts: blended into the image, labelled fence as annotators do
            mesh = np.zeros(canvas.label.shape, dtype=np.uint8)
            fixed = np.round(np.clip(panel, -16000, 16000) * 16).astype(np.int32).reshape(-1, 1, 2)
            cv2.fillPoly(mesh, [fixed], 1, cv2.LINE_8, 4)
            region = mesh.astype(bool)
            if region.any():
                tone = np.array(self.tint(colour, z0 + 5, face), dtype=np.float32)
                canvas.image[region] = (canvas.image[region] * 0.5 + tone * 0.5).astype(np.uint8)
                canvas.label[region] = FENCE
            rails = [cam.side_quad(u, z0, z1, y, y + 0.06) for y in (0.15, height - 0.08)]
            canvas.polygons(rails, self.tint(colour, z0 + 5, face), FENCE)
            for zp in np.arange(z0, z1, post_gap):
                post = cam.side_quad(u, float(zp), float(zp) + 0.08, 0.0, height + 0.05)
                canvas.polygon(post, self.tint(colour, float(zp), "front"), FENCE)

        self.add(z0 + 0.3, paint)

    def _hedge(self, side: int, u: float, z0: float, z1: float, height: float) -> None:
        cam = self.camera
        green = (self.rng.uniform(40, 70), self.rng.uniform(80, 110), self.rng.uniform(30, 55))
        face = self.side_face(side)

        def paint() -> None:
            self.canvas.polygon(cam.side_quad(u, z0, z1, 0, height), self.tint(green, z0 + 5, face), VEGETATION)
            top = cam.side_quad(u + side * 0.8, z0, z1, height - 0.01, height)
            self.canvas.polygon(np.concatenate([cam.side_quad(u, z0, z1, height, height)[[1, 2]], top[[2, 1]]]),
                                self.tint(green, z0 + 5, "top"), VEGETATION)  # fmt: skip
            self.canvas.polygon(cam.front_quad(u, u + side * 0.8, z0, 0, height, anchor_u=u),
                                self.tint(green, z0, "front"), VEGETATION)  # fmt: skip

        self.add(z0 + 0.4, paint)

    def _park_trees(self, side: int, outer: float) -> None:
        rng = self.rng
        for _ in range(int(rng.integers(6, 22))):
            u = outer + side * float(rng.uniform(1.5, 30))
            z = float(rng.uniform(3, 160))
            self._tree(u, z, scale=float(rng.uniform(0.8, 1.6)))
        if rng.random() < 0.5:
            self._building(side, outer + side * rng.uniform(25, 60), 5.0, float(rng.uniform(60, 200)),
                           float(rng.uniform(10, 40)), gap_before=True)  # fmt: skip

    # --- street furniture -----------------------------------------------------------------------
    def _tree(self, u: float, z: float, scale: float) -> None:
        cam, rng = self.camera, self.rng
        trunk_h = float(rng.uniform(1.8, 3.5) * scale)
        crown = float(rng.uniform(1.5, 3.2) * scale)
        trunk_w = float(rng.uniform(0.2, 0.4) * scale)
        bark = self.jitter((80, 65, 50), 0.2)
        greens = [
            (rng.uniform(35, 80), rng.uniform(70, 120), rng.uniform(25, 60)) for _ in range(3)
        ]  # fmt: skip
        blobs = [
            (rng.uniform(-0.8, 0.8) * crown, trunk_h + crown * rng.uniform(0.5, 1.3), crown * rng.uniform(0.55, 0.9))
            for _ in range(int(rng.integers(4, 9)))
        ]  # fmt: skip
        if self.lighting.sun_side:
            lean = -self.lighting.sun_side * (trunk_h + crown) * 0.6
            centre = cam.project(cam.road_x(u + lean * 0.6, z), 0.0, z)
            ppm = cam.pixels_per_metre(z)
            ax, ay = crown * ppm, crown * ppm * cam.camera_height / max(z, 1.0) * 0.8
            ellipse = cv2.ellipse2Poly((int(centre[0]), int(centre[1])), (max(int(ax), 1), max(int(ay), 1)),
                                       0, 0, 360, 20).astype(np.float64)  # fmt: skip
            self._shadow_polygon(ellipse)

        def paint() -> None:
            canvas = self.canvas
            shape = np.array([[-trunk_w / 2, 0], [-trunk_w / 2, trunk_h + crown], [trunk_w / 2, trunk_h + crown],
                              [trunk_w / 2, 0]])  # fmt: skip
            canvas.polygon(cam.billboard(u, z, shape), self.tint(bark, z), VEGETATION)
            ppm = cam.pixels_per_metre(z)
            for k, (bx, by, br) in enumerate(blobs):
                centre = cam.billboard(u, z, np.array([[bx, by]]))[0]
                colour = self.tint(greens[k % 3], z, "front" if k % 2 else "top")
                canvas.ellipse((centre[0], centre[1]), (br * ppm, br * ppm * 0.85), colour, VEGETATION)

        self.add(z, paint)

    def _street_lamp(self, side: int, u: float, z: float) -> None:
        cam, rng = self.camera, self.rng
        height = float(rng.uniform(6, 9))
        arm = float(rng.uniform(1.0, 2.2))
        width = float(rng.uniform(0.12, 0.22))
        metal = self.jitter((105, 108, 112), 0.2)

        def paint() -> None:
            canvas = self.canvas
            pole = np.array([[-width / 2, 0], [-width / 2, height], [width / 2, height], [width / 2, 0]])
            canvas.polygon(cam.billboard(u, z, pole), self.tint(metal, z), POLE)
            reach = -side * arm
            arm_shape = np.array([[0, height - 0.1], [reach, height + 0.1], [reach, height], [0, height - 0.22]])
            canvas.polygon(cam.billboard(u, z, arm_shape), self.tint(metal, z), POLE)
            head = np.array([[reach - 0.35, height + 0.05], [reach + 0.35, height + 0.05],
                             [reach + 0.25, height - 0.15], [reach - 0.25, height - 0.15]])  # fmt: skip
            canvas.polygon(cam.billboard(u, z, head), self.tint((200, 200, 190), z), POLE)

        self.add(z, paint)

    def _sign_post(self, side: int, u: float, z: float) -> None:
        cam, rng = self.camera, self.rng
        height = float(rng.uniform(2.0, 3.0))
        kind = rng.choice(["round", "triangle", "square", "rect"])
        size = float(rng.uniform(0.55, 0.8))
        metal = self.jitter((130, 132, 135), 0.15)
        palettes = {
            "round": ((200, 30, 30), (240, 240, 240)),
            "triangle": ((210, 30, 30), (240, 240, 235)),
            "square": ((30, 70, 170), (235, 235, 235)),
            "rect": ((20, 110, 60), (235, 235, 235)),
        }
        rim, inner = palettes[str(kind)]

        def paint() -> None:
            canvas = self.canvas
            pole = np.array([[-0.04, 0], [-0.04, height], [0.04, height], [0.04, 0]])
            canvas.polygon(cam.billboard(u, z, pole), self.tint(metal, z), POLE)
            cy = height + size / 2
            if kind == "round":
                centre = cam.billboard(u, z, np.array([[0.0, cy]]))[0]
                r = size / 2 * cam.pixels_per_metre(z)
                canvas.ellipse((centre[0], centre[1]), (r, r), self.tint(rim, z), SIGN)
                canvas.ellipse((centre[0], centre[1]), (r * 0.72, r * 0.72), self.tint(inner, z), None)
            elif kind == "triangle":
                tri = np.array([[-size / 2, cy - size / 2.4], [0, cy + size / 2], [size / 2, cy - size / 2.4]])
                canvas.polygon(cam.billboard(u, z, tri), self.tint(rim, z), SIGN)
                canvas.polygon(cam.billboard(u, z, (tri - [0, cy]) * 0.6 + [0, cy - 0.03]), self.tint(inner, z), None)
            else:
                w = size * (1.6 if kind == "rect" else 1.0)
                rect = np.array([[-w / 2, cy - size / 2], [-w / 2, cy + size / 2], [w / 2, cy + size / 2],
                                 [w / 2, cy - size / 2]])  # fmt: skip
                canvas.polygon(cam.billboard(u, z, rect), self.tint(rim, z), SIGN)
                canvas.polygon(cam.billboard(u, z, (rect - [0, cy]) * [0.8, 0.3] + [0, cy]), self.tint(inner, z), None)

        self.add(z, paint)

    def _traffic_light(self, side: int, u: float, z: float) -> None:
        cam, rng = self.camera, self.rng
        height = float(rng.uniform(2.6, 3.6))
        overhead = rng.random() < 0.4
        reach = -side * float(rng.uniform(3.0, 6.0)) if overhead else 0.0
        metal = self.jitter((70, 72, 75), 0.2)
        housing = self.jitter((35, 35, 38), 0.2)
        lit = int(rng.integers(0, 3))
        lamps = ((230, 40, 30), (240, 180, 30), (40, 220, 90))

        def paint() -> None:
            canvas = self.canvas
            top = height + (2.5 if overhead else 0.0)
            pole = np.array([[-0.07, 0], [-0.07, top], [0.07, top], [0.07, 0]])
            canvas.polygon(cam.billboard(u, z, pole), self.tint(metal, z), POLE)
            box_x = 0.0
            box_top = height + 0.9
            if overhead:
                mast = np.array([[0, top], [reach, top], [reach, top - 0.12], [0, top - 0.12]])
                canvas.polygon(cam.billboard(u, z, mast), self.tint(metal, z), POLE)
                box_x, box_top = reach, top - 0.12
            box = np.array([[box_x - 0.17, box_top - 0.9], [box_x - 0.17, box_top], [box_x + 0.17, box_top],
                            [box_x + 0.17, box_top - 0.9]])  # fmt: skip
            canvas.polygon(cam.billboard(u, z, box), self.tint(housing, z), LIGHT)
            ppm = cam.pixels_per_metre(z)
            for k in range(3):
                centre = cam.billboard(u, z, np.array([[box_x, box_top - 0.15 - 0.3 * k]]))[0]
                colour = lamps[k] if k == lit else tuple(c * 0.25 for c in lamps[k])
                canvas.ellipse((centre[0], centre[1]), (0.1 * ppm, 0.1 * ppm), colour, None)  # type: ignore[arg-type]

        self.add(z, paint)

    # --- vehicles -------------------------------------------------------------------------------
    def _parked_cars(self, side: int) -> None:
        rng = self.rng
        curb = self.layout.road_edge(side)
        z = float(rng.uniform(2.0, 10.0))
        while z < 90:
            if rng.random() < 0.6:
                length = float(rng.uniform(3.9, 4.9))
                u = curb - side * rng.uniform(1.05, 1.3)
                self._car(u, z, length, facing_camera=bool(rng.random() < 0.3))
                z += length + float(rng.uniform(0.6, 2.5))
            else:
                z += float(rng.uniform(3, 10))

    def _traffic(self) -> None:
        lay, rng = self.layout, self.rng
        lw = lay.lane_width
        lanes = [((k + 0.5) * lw, False) for k in range(lay.lanes_right)]
        lanes += [(-(k + 0.5) * lw, True) for k in range(lay.lanes_left)]
        for u_lane, oncoming in lanes:
            z = float(rng.uniform(5, 25))
            while z < 140:
                if rng.random() < 0.45:
                    u = u_lane + float(rng.uniform(-0.3, 0.3))
                    kind = rng.choice(["car", "car", "car", "car", "truck", "bus"])
                    if kind == "car":
                        length = float(rng.uniform(3.9, 4.9))
                        self._car(u, z, length, facing_camera=oncoming)
                    elif kind == "truck":
                        length = float(rng.uniform(7, 10))
                        self._truck(u, z, length, facing_camera=oncoming)
                    else:
                        length = float(rng.uniform(11, 13))
                        self._bus(u, z, length, facing_camera=oncoming)
                    z += length + float(rng.uniform(4, 25))
                else:
                    z += float(rng.uniform(8, 30))
        if rng.random() < 0.3:
            for _ in range(int(rng.integers(1, 3))):
                u = lay.road_edge(1) - float(rng.uniform(0.5, 1.0))
                self._cyclist(u, float(rng.uniform(6, 40)))

    def _box_faces(
        self, u0: float, u1: float, y0: float, y1: float, z0: float, z1: float
    ) -> list[tuple[str, np.ndarray]]:
        """The faces of an axis-aligned box the camera can see, in painting order."""
        cam = self.camera
        faces: list[tuple[str, np.ndarray]] = []
        if float(cam.road_x(u0, z0)) > 0:
            faces.append(("left", cam.side_quad(u0, z0, z1, y0, y1)))
        if float(cam.road_x(u1, z0)) < 0:
            faces.append(("right", cam.side_quad(u1, z0, z1, y0, y1)))
        if y1 < cam.camera_height:
            zs = np.array([z0, z1, z1, z0])
            us = np.array([u0, u0, u1, u1])
            faces.append(("top", cam.project(cam.road_x(us, zs), np.full(4, y1), zs)))
        faces.append(("front", cam.front_quad(u0, u1, z0, y0, y1, anchor_u=0.5 * (u0 + u1))))
        return faces

    def _vehicle_shadow(self, u0: float, u1: float, z0: float, z1: float) -> None:
        self._shadow_polygon(self.camera.ground_band(u0 - 0.1, u1 + 0.1, max(z0 - 0.2, 0.6), z1, steps=4))

    def _wheels(self, u0: float, u1: float, z0: float, z1: float, radius: float, label: int) -> None:
        """Tyres: discs on the visible side face, and the tyre bottoms seen under the front face."""
        cam, canvas = self.camera, self.canvas
        rubber = self.tint((25, 25, 27), z0)
        angles = np.linspace(0, 2 * np.pi, 14, endpoint=False)
        for u in (u0, u1):
            visible = float(cam.road_x(u, z0)) > 0 if u == u0 else float(cam.road_x(u, z0)) < 0
            if not visible:
                continue
            for zc in (z0 + radius * 2.4, z1 - radius * 2.4):
                zs = zc + radius * np.cos(angles)
                ys = radius + radius * np.sin(angles)
                canvas.polygon(cam.plane_point(u, z0, z1, zs, ys), rubber, label)
        for u in (u0 + 0.05, u1 - 0.3):
            tyre = cam.front_quad(u, u + 0.25, z0 + radius * 2.4 - radius, 0.0, radius, anchor_u=0.5 * (u0 + u1))
            canvas.polygon(tyre, rubber, label)

    def _car(self, u: float, z: float, length: float, facing_camera: bool) -> None:
        rng = self.rng
        width = float(rng.uniform(1.7, 1.95))
        body_h = float(rng.uniform(0.85, 1.05))
        roof_h = float(rng.uniform(1.35, 1.6)) if rng.random() < 0.8 else float(rng.uniform(1.7, 1.95))
        paint_colour = self.jitter(self.pick(_CAR_PAINTS), 0.1)
        glass = self.jitter((45, 55, 65), 0.2)
        u0, u1 = u - width / 2, u + width / 2
        z0, z1 = z, z + length
        cabin_z0 = z0 + length * (0.28 if facing_camera else 0.22)
        cabin_z1 = z1 - length * (0.22 if facing_camera else 0.28)
        self._vehicle_shadow(u0, u1, z0, z1)

        def paint() -> None:
            canvas, cam = self.canvas, self.camera
            self._wheels(u0, u1, z0, z1, 0.32, CAR)
            for face, quad in self._box_faces(u0, u1, 0.28, body_h, z0, z1):
                canvas.polygon(quad, self.tint(paint_colour, z0, face), CAR)
            for face, quad in self._box_faces(u0 + 0.12, u1 - 0.12, body_h, roof_h, cabin_z0, cabin_z1):
                canvas.polygon(quad, self.tint(paint_colour if face == "top" else glass, z0, face), CAR)
            # the sloped windshield / rear window joining the bonnet to the cabin
            slope = cam.front_quad(u0 + 0.15, u1 - 0.15, (z0 + cabin_z0) / 2, body_h, (body_h + roof_h) / 2,
                                   anchor_u=u)  # fmt: skip
            canvas.polygon(slope, self.tint(glass, z0, "front"), CAR)
            lamp = (250, 245, 220) if facing_camera else (200, 25, 25)
            for lx in (u0 + 0.1, u1 - 0.35):
                quad = cam.front_quad(lx, lx + 0.25, z0, body_h - 0.3, body_h - 0.14, anchor_u=u)
                canvas.polygon(quad, self.tint(lamp, z0), None)
            plate = cam.front_quad(u - 0.26, u + 0.26, z0, 0.4, 0.52, anchor_u=u)
            canvas.polygon(plate, self.tint((225, 225, 220), z0), None)

        self.add(z0, paint)

    def _truck(self, u: float, z: float, length: float, facing_camera: bool) -> None:
        rng = self.rng
        width = 2.5
        box_h = float(rng.uniform(3.2, 3.9))
        cab_len = 2.3
        cargo = self.jitter(self.pick(((230, 230, 230), (200, 60, 40), (60, 80, 140), (180, 180, 170))), 0.1)
        cab = self.jitter(self.pick(_CAR_PAINTS), 0.1)
        glass = self.jitter((40, 50, 60), 0.2)
        u0, u1 = u - width / 2, u + width / 2
        z0, z1 = z, z + length
        self._vehicle_shadow(u0, u1, z0, z1)
        if facing_camera:
            cab_span, cargo_span = (z0, z0 + cab_len), (z0 + cab_len + 0.3, z1)
        else:
            cargo_span, cab_span = (z0, z1 - cab_len - 0.3), (z1 - cab_len, z1)

        def paint() -> None:
            canvas, cam = self.canvas, self.camera
            self._wheels(u0, u1, z0, z1, 0.5, TRUCK)
            parts = [(cargo_span, 1.0, box_h, cargo), (cab_span, 0.7, 3.0, cab)]
            if facing_camera:
                parts = parts[::-1]
            for (pz0, pz1), y0, y1, colour in sorted(parts, key=lambda p: -p[0][0]):
                for face, quad in self._box_faces(u0, u1, y0, y1, pz0, pz1):
                    canvas.polygon(quad, self.tint(colour, pz0, face), TRUCK)
            if facing_camera:
                wind = cam.front_quad(u0 + 0.2, u1 - 0.2, z0, 1.9, 2.8, anchor_u=u)
                canvas.polygon(wind, self.tint(glass, z0), None)
            else:
                seam = cam.front_quad(u - 0.02, u + 0.02, z0, 1.1, box_h - 0.1, anchor_u=u)
                canvas.polygon(seam, self.tint((60, 60, 60), z0), None)
            bumper = cam.front_quad(u0, u1, z0, 0.45, 0.7, anchor_u=u)
            canvas.polygon(bumper, self.tint((40, 40, 40), z0), TRUCK)

        self.add(z0, paint)

    def _bus(self, u: float, z: float, length: float, facing_camera: bool) -> None:
        rng = self.rng
        width, height = 2.55, float(rng.uniform(3.0, 3.3))
        body = self.jitter(self.pick(((230, 200, 40), (200, 40, 40), (240, 240, 240), (40, 110, 170))), 0.1)
        glass = self.jitter((35, 45, 55), 0.2)
        u0, u1 = u - width / 2, u + width / 2
        z0, z1 = z, z + length
        self._vehicle_shadow(u0, u1, z0, z1)

        def paint() -> None:
            canvas, cam = self.canvas, self.camera
            self._wheels(u0, u1, z0, z1, 0.5, BUS)
            for face, quad in self._box_faces(u0, u1, 0.3, height, z0, z1):
                canvas.polygon(quad, self.tint(body, z0, face), BUS)
                if face in ("left", "right"):
                    side_u = u0 if face == "left" else u1
                    band = cam.side_quad(side_u, z0 + 0.4, z1 - 0.6, 1.3, height - 0.35)
                    canvas.polygon(band, self.tint(glass, z0, face), None)
            window = cam.front_quad(u0 + 0.15, u1 - 0.15, z0, 1.3 if facing_camera else 1.8, height - 0.3, anchor_u=u)
            canvas.polygon(window, self.tint(glass, z0), None)

        self.add(z0, paint)

    # --- people ---------------------------------------------------------------------------------
    def _people(self) -> None:
        lay, rng = self.layout, self.rng
        for _ in range(int(rng.integers(0, 12))):
            side = int(rng.choice([-1, 1]))
            curb, outer = lay.road_edge(side), lay.sidewalk_edge(side)
            u = float(rng.uniform(min(curb, outer) + 0.4, max(curb, outer) - 0.4))
            self._person(u, float(rng.uniform(3, 70)))
        if self.crosswalk is not None and rng.random() < 0.7:
            z0, z1 = self.crosswalk
            for _ in range(int(rng.integers(1, 5))):
                u = float(rng.uniform(lay.road_edge(-1), lay.road_edge(1)))
                self._person(u, float(rng.uniform(z0, z1)))

    def _figure(self, height: float, stride: float) -> list[tuple[str, np.ndarray]]:
        """A standing person as polygons in metres about the feet: (part, shape)."""
        s = height / 1.75
        leg_top, hip_w = 0.9 * s, 0.17 * s
        legs = [
            np.array([[-hip_w, leg_top], [0, leg_top], [-0.05 * s + stride, 0], [-0.15 * s + stride, 0]]),
            np.array([[0, leg_top], [hip_w, leg_top], [0.15 * s - stride, 0], [0.05 * s - stride, 0]]),
        ]
        torso = np.array([[-0.22 * s, leg_top - 0.05], [-0.2 * s, 1.45 * s], [0.2 * s, 1.45 * s],
                          [0.22 * s, leg_top - 0.05]])  # fmt: skip
        arms = [
            np.array([[-0.3 * s, 0.85 * s], [-0.24 * s, 1.42 * s], [-0.16 * s, 1.42 * s], [-0.22 * s, 0.85 * s]]),
            np.array([[0.22 * s, 0.85 * s], [0.16 * s, 1.42 * s], [0.24 * s, 1.42 * s], [0.3 * s, 0.85 * s]]),
        ]
        neck = np.array([[-0.05 * s, 1.44 * s], [-0.05 * s, 1.55 * s], [0.05 * s, 1.55 * s], [0.05 * s, 1.44 * s]])
        return [("leg", legs[0]), ("leg", legs[1]), ("torso", torso), ("arm", arms[0]), ("arm", arms[1]),
                ("skin", neck)]  # fmt: skip

    def _person(self, u: float, z: float) -> None:
        cam, rng = self.camera, self.rng
        height = float(rng.uniform(1.55, 1.95))
        stride = float(rng.uniform(-0.12, 0.12))
        colours = {
            "leg": self.jitter(self.pick(_CLOTHES), 0.15),
            "torso": self.jitter(self.pick(_CLOTHES), 0.15),
            "skin": self.pick(_SKIN),
        }
        colours["arm"] = colours["torso"] if rng.random() < 0.6 else colours["skin"]
        hair = self.jitter(self.pick(((30, 25, 20), (90, 60, 30), (160, 130, 80), (120, 120, 120))), 0.1)
        if self.lighting.sun_side:
            self._shadow_polygon(cam.ground_band(u - 0.25, u + 0.25, z, z + 0.6, steps=2))

        def paint() -> None:
            canvas = self.canvas
            for part, shape in self._figure(height, stride):
                canvas.polygon(cam.billboard(u, z, shape), self.tint(colours[part], z), PERSON)
            s = height / 1.75
            ppm = cam.pixels_per_metre(z)
            head = cam.billboard(u, z, np.array([[0.0, 1.65 * s]]))[0]
            canvas.ellipse((head[0], head[1]), (0.1 * s * ppm, 0.125 * s * ppm), self.tint(colours["skin"], z), PERSON)
            top = cam.billboard(u, z, np.array([[0.0, 1.7 * s]]))[0]
            canvas.ellipse((top[0], top[1]), (0.105 * s * ppm, 0.07 * s * ppm), self.tint(hair, z), PERSON)

        self.add(z, paint)

    def _cyclist(self, u: float, z: float) -> None:
        """A cyclist seen from behind: a seated rider over an edge-on bicycle."""
        cam = self.camera
        shirt = self.jitter(self.pick(_CLOTHES), 0.15)
        pants = self.jitter(self.pick(_CLOTHES), 0.15)
        skin = self.pick(_SKIN)
        frame = self.jitter(self.pick(((30, 30, 30), (150, 20, 20), (30, 60, 150), (200, 200, 200))), 0.1)

        def paint() -> None:
            canvas = self.canvas
            wheel = np.array([[-0.025, 0.0], [-0.025, 0.7], [0.025, 0.7], [0.025, 0.0]])
            canvas.polygon(cam.billboard(u, z + 1.0, wheel), self.tint((25, 25, 25), z), BICYCLE)
            bar = np.array([[-0.3, 1.0], [-0.3, 1.04], [0.3, 1.04], [0.3, 1.0]])
            canvas.polygon(cam.billboard(u, z + 1.0, bar), self.tint(frame, z), BICYCLE)
            canvas.polygon(cam.billboard(u, z, wheel), self.tint((25, 25, 25), z), BICYCLE)
            post = np.array([[-0.03, 0.35], [-0.03, 0.85], [0.03, 0.85], [0.03, 0.35]])
            canvas.polygon(cam.billboard(u, z, post), self.tint(frame, z), BICYCLE)
            legs = [np.array([[-0.16, 0.95], [-0.02, 0.95], [-0.08, 0.25], [-0.16, 0.25]]),
                    np.array([[0.02, 0.95], [0.16, 0.95], [0.16, 0.45], [0.08, 0.45]])]  # fmt: skip
            for leg in legs:
                canvas.polygon(cam.billboard(u, z + 0.2, leg), self.tint(pants, z), RIDER)
            torso = np.array([[-0.2, 0.9], [-0.18, 1.5], [0.18, 1.5], [0.2, 0.9]])
            canvas.polygon(cam.billboard(u, z + 0.2, torso), self.tint(shirt, z), RIDER)
            ppm = cam.pixels_per_metre(z + 0.2)
            head = cam.billboard(u, z + 0.2, np.array([[0.0, 1.63]]))[0]
            canvas.ellipse((head[0], head[1]), (0.1 * ppm, 0.12 * ppm), self.tint(skin, z), RIDER)

        self.add(z, paint)

    # --- photometry -----------------------------------------------------------------------------
    def _finish(self) -> np.ndarray:
        """Texture by class, colour grade, vignette, lens blur and sensor noise (cheap whole-frame ops)."""
        rng = self.rng
        h, w = self.height, self.width
        label = self.canvas.label
        fine = _unit_noise(rng, h, w)
        mid = smooth_noise(rng, h, w, 5)
        large = smooth_noise(rng, h, w, 48)
        texture = fine * np.take(_FINE_LUT, label) + mid * np.take(_MID_LUT, label)
        texture += large * np.take(_LARGE_LUT, label)
        image = cv2.add(self.canvas.image.astype(np.float32), cv2.merge((texture, texture, texture)))
        gains = np.array([rng.uniform(0.92, 1.08), 1.0, rng.uniform(0.92, 1.08)], dtype=np.float32)
        exposure = float(rng.uniform(0.75, 1.2))
        contrast = float(rng.uniform(0.85, 1.15))
        mean = float(image.mean())
        scale = contrast * exposure * gains
        offset = mean * (1.0 - contrast) * exposure * gains
        grade = np.concatenate([np.diag(scale), offset[:, None]], axis=1).astype(np.float32)
        image = cv2.transform(image, grade)
        ys = (np.arange(h, dtype=np.float32) - h / 2) / (h / 2)
        xs = (np.arange(w, dtype=np.float32) - w / 2) / (w / 2)
        strength = float(rng.uniform(0.0, 0.25))
        vignette = 1.0 - strength * 0.5 * (xs[None, :] ** 2 + ys[:, None] ** 2)
        image = cv2.multiply(image, cv2.merge((vignette, vignette, vignette)))
        image = cv2.GaussianBlur(image, (0, 0), float(rng.uniform(0.4, 1.0)))
        sensor = _unit_noise(rng, h, w) * float(rng.uniform(0.5, 3.0)) + 0.5
        image = cv2.add(image, cv2.merge((sensor, sensor, sensor)))
        return np.clip(image, 0, 255).astype(np.uint8)


def _unit_noise(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Zero-mean, unit-variance uniform noise: 8× cheaper than Gaussian, looks the same as grain."""
    noise = rng.random((height, width), dtype=np.float32)
    noise -= 0.5
    noise *= math.sqrt(12.0)
    return noise
