"""The ground plane: road, curbs, sidewalks and verges in hazy depth slices, then lane markings and
an optional crosswalk."""

from __future__ import annotations

import numpy as np

from model.data.synthstreet.classes import ROAD, SIDEWALK, TERRAIN
from model.data.synthstreet.palette import Colour
from model.data.synthstreet.scene import Scene


def paint_ground(scene: Scene) -> None:
    cam, lay, rng = scene.camera, scene.layout, scene.rng
    near = max(0.6, cam.near_ground_depth() * 0.7)
    asphalt = scene.jitter((95, 95, 98), 0.2)
    pavement = scene.jitter((150, 145, 140), 0.15)
    grass = (rng.uniform(70, 110), rng.uniform(110, 150), rng.uniform(40, 70))
    for side in (-1, 1):
        outer = lay.sidewalk_edge(side)
        kind = lay.kinds[0 if side < 0 else 1]
        ground = TERRAIN if kind in ("park", "suburb") else SIDEWALK
        colour = grass if ground == TERRAIN else pavement
        _band(scene, outer, side * 400.0, near, colour, ground)
        _band(scene, lay.road_edge(side), outer, near, pavement, SIDEWALK)
        curb = lay.road_edge(side)
        _band(scene, curb, curb + side * 0.25, near, scene.jitter((175, 172, 168), 0.1), SIDEWALK)
    _band(scene, lay.road_edge(-1), lay.road_edge(1), near, asphalt, ROAD)


def _band(scene: Scene, u0: float, u1: float, near: float, colour: Colour, label: int) -> None:
    """Paint a ground band in depth slices so the haze fades it toward the horizon."""
    edges = [near, 8.0, 20.0, 45.0, 90.0, 180.0, 400.0, scene.far]
    edges = sorted({max(near, e) for e in edges})
    for z0, z1 in zip(edges[::-1][1:], edges[::-1][:-1], strict=True):  # far first
        face = "top"
        shape = scene.camera.ground_band(u0, u1, z0, z1, steps=12)
        scene.canvas.polygon(shape, scene.tint(colour, 0.5 * (z0 + z1), face), label)


def paint_markings(scene: Scene) -> None:
    """Centre line, lane dashes, edge lines and maybe a crosswalk (kept on ``scene.crosswalk``)."""
    cam, lay, rng = scene.camera, scene.layout, scene.rng
    paint = (rng.uniform(200, 235),) * 3
    paint = scene.jitter(paint, 0.08)  # type: ignore[arg-type]
    near = max(0.6, cam.near_ground_depth() * 0.7)
    lw = lay.lane_width
    width = float(rng.uniform(0.10, 0.16))
    # centre line: dashed, solid or double solid
    centre_style = rng.choice(["dashed", "solid", "double"])
    dash, gap = float(rng.uniform(2.5, 4.0)), float(rng.uniform(4.0, 8.0))
    yellow = (rng.uniform(200, 230), rng.uniform(170, 200), rng.uniform(40, 80))
    centre_colour = yellow if rng.random() < 0.3 else paint
    if centre_style == "dashed":
        _dashes(scene, 0.0, width, near, 120.0, dash, gap, centre_colour)
    elif centre_style == "solid":
        _stripe(scene, 0.0, width, near, centre_colour)
    else:
        _stripe(scene, -0.12, width, near, centre_colour)
        _stripe(scene, 0.12, width, near, centre_colour)
    for k in range(1, lay.lanes_right):
        _dashes(scene, k * lw, width, near, 120.0, dash, gap, paint)
    for k in range(1, lay.lanes_left):
        _dashes(scene, -k * lw, width, near, 120.0, dash, gap, paint)
    for side in (-1, 1):
        lanes = lay.lanes_left if side < 0 else lay.lanes_right
        _stripe(scene, side * (lanes * lw - 0.3), width, near, paint)
    if rng.random() < 0.35:
        z0 = float(rng.uniform(7, 30))
        scene.crosswalk = (z0, z0 + float(rng.uniform(3.0, 4.5)))
        u0, u1 = lay.road_edge(-1), lay.road_edge(1)
        stripe = float(rng.uniform(0.4, 0.6))
        shapes = [
            cam.ground_band(u, u + stripe, scene.crosswalk[0], scene.crosswalk[1], steps=2)
            for u in np.arange(u0 + 0.3, u1 - 0.3, 2 * stripe)
        ]
        scene.canvas.polygons(shapes, scene.tint(paint, z0, "top"), None)
    else:
        scene.crosswalk = None


def _stripe(scene: Scene, u: float, width: float, near: float, colour: Colour) -> None:
    shape = scene.camera.ground_band(u - width / 2, u + width / 2, near, 250.0, steps=20)
    scene.canvas.polygon(shape, scene.tint(colour, 30.0, "top"), None)


def _dashes(
    scene: Scene, u: float, width: float, near: float, far: float, dash: float, gap: float, colour: Colour
) -> None:
    start = near - scene.rng.uniform(0, dash + gap)
    shapes = []
    z = start
    while z < far:
        z0, z1 = max(z, near), z + dash
        if z1 > near:
            shapes.append(scene.camera.ground_band(u - width / 2, u + width / 2, z0, z1, steps=2))
        z += dash + gap
    scene.canvas.polygons(shapes, scene.tint(colour, 25.0, "top"), None)
