"""What lines one side of the road beyond the sidewalk: an urban street of facades, a suburb of low
houses behind yard edges, or a park; then that side's lamps, street trees, signs, traffic light and
parked cars."""

from __future__ import annotations

import cv2
import numpy as np

from model.data.synthstreet.classes import BUILDING, FENCE, VEGETATION, WALL
from model.data.synthstreet.furniture import add_sign_post, add_street_lamp, add_traffic_light, add_tree
from model.data.synthstreet.palette import FACADES
from model.data.synthstreet.scene import Scene
from model.data.synthstreet.vehicles import add_parked_cars


def add_roadside(scene: Scene, side: int) -> None:
    """Everything on ``side`` (-1 left, +1 right) of the road, queued on the scene."""
    lay, rng = scene.layout, scene.rng
    kind = lay.kinds[0 if side < 0 else 1]
    curb, outer = lay.road_edge(side), lay.sidewalk_edge(side)
    if kind == "urban":
        _street_of_buildings(scene, side, outer, low=False)
    elif kind == "suburb":
        _yard_edge(scene, side, outer)
        _street_of_buildings(scene, side, outer + side * rng.uniform(4.0, 10.0), low=True)
    else:
        _yard_edge(scene, side, outer)
        _park_trees(scene, side, outer)
    if rng.random() < 0.85:
        spacing = float(rng.uniform(22, 40))
        for z in np.arange(rng.uniform(3, spacing), 130, spacing):
            add_street_lamp(scene, side, curb + side * 0.5, float(z))
    if rng.random() < 0.55:
        spacing = float(rng.uniform(7, 14))
        u = curb + side * rng.uniform(0.9, 1.4)
        for z in np.arange(rng.uniform(2, spacing), 110, spacing):
            if rng.random() < 0.9:
                add_tree(scene, u, float(z), scale=float(rng.uniform(0.7, 1.2)))
    for _ in range(int(rng.integers(0, 4))):
        add_sign_post(scene, side, curb + side * rng.uniform(0.3, 0.8), float(rng.uniform(4, 70)))
    if rng.random() < 0.35:
        add_traffic_light(scene, side, curb + side * 0.4, float(rng.uniform(8, 45)))
    if lay.parking[0 if side < 0 else 1]:
        add_parked_cars(scene, side)


def _street_of_buildings(scene: Scene, side: int, facade_u: float, low: bool) -> None:
    rng = scene.rng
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
        _building(scene, side, facade_u + side * setback, z0, z1, height, gap_before=True)
        z = z1


def _building(scene: Scene, side: int, u: float, z0: float, z1: float, height: float, gap_before: bool) -> None:
    cam, rng = scene.camera, scene.rng
    base = scene.jitter(scene.pick(FACADES), 0.15)
    depth = float(rng.uniform(10, 20))
    floor_h = float(rng.uniform(2.9, 3.6))
    window_w = float(rng.uniform(1.0, 1.8))
    spacing = window_w + float(rng.uniform(0.8, 2.5))
    window_h = float(rng.uniform(1.2, 1.9))
    glass = (rng.uniform(40, 80), rng.uniform(50, 90), rng.uniform(60, 110))
    face = scene.side_face(side)
    # a sun beyond this side's buildings throws their shadow toward the road; one facing them, out of view
    if scene.lighting.sun_side == side:
        reach = height * rng.uniform(0.3, 0.9)
        scene.shadow_polygon(cam.ground_band(u - side * reach, u, max(z0, 0.6), z1, steps=6))

    def paint() -> None:
        canvas = scene.canvas
        if gap_before and z0 > 0.6:
            end_wall = cam.front_quad(min(u, u + side * depth), max(u, u + side * depth), z0, 0.0, height, anchor_u=u)
            canvas.polygon(end_wall, scene.tint(base, z0, "front"), BUILDING)
        facade = cam.side_quad(u, z0, z1, 0.0, height)
        canvas.polygon(facade, scene.tint(base, 0.5 * (z0 + z1), face), BUILDING)
        top = cam.side_quad(u, z0, z1, height - 0.6, height)
        canvas.polygon(top, scene.tint(scene.jitter(base, 0.1), 0.5 * (z0 + z1), face), None)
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
            canvas.polygons(shapes, scene.tint(colour, 0.5 * (z0 + z1), face), None)  # type: ignore[arg-type]

    scene.add(max(z0, 0.6) + 1000.0, paint)  # buildings paint before anything on the street


def _yard_edge(scene: Scene, side: int, u: float) -> None:
    """A wall, fence or hedge along the back of the sidewalk, in segments."""
    rng = scene.rng
    z = float(rng.uniform(-2, 5))
    while z < 150:
        length = float(rng.uniform(8, 40))
        kind = rng.choice(["wall", "fence", "hedge", "none"], p=[0.25, 0.3, 0.25, 0.2])
        z0, z1 = max(z, 0.6), z + length
        if kind == "wall":
            _wall(scene, side, u + side * 0.1, z0, z1, float(rng.uniform(0.8, 2.2)))
        elif kind == "fence":
            _fence(scene, side, u + side * 0.1, z0, z1, float(rng.uniform(1.0, 2.0)))
        elif kind == "hedge":
            _hedge(scene, side, u + side * 0.5, z0, z1, float(rng.uniform(0.8, 1.6)))
        z = z1 + float(rng.uniform(0, 6))


def _wall(scene: Scene, side: int, u: float, z0: float, z1: float, height: float) -> None:
    cam = scene.camera
    colour = scene.jitter((150, 140, 130) if scene.rng.random() < 0.5 else (110, 105, 100), 0.2)
    face = scene.side_face(side)

    def paint() -> None:
        scene.canvas.polygon(cam.side_quad(u, z0, z1, 0, height), scene.tint(colour, z0 + 5, face), WALL)
        scene.canvas.polygon(cam.front_quad(u, u + side * 0.3, z0, 0, height, anchor_u=u),
                             scene.tint(colour, z0, "front"), WALL)  # fmt: skip
        cap = cam.side_quad(u, z0, z1, height - 0.12, height)
        scene.canvas.polygon(cap, scene.tint(scene.jitter(colour, 0.2), z0 + 5, face), None)

    scene.add(z0 + 0.3, paint)


def _fence(scene: Scene, side: int, u: float, z0: float, z1: float, height: float) -> None:
    cam, rng = scene.camera, scene.rng
    colour = scene.jitter((90, 95, 90) if rng.random() < 0.6 else (160, 130, 95), 0.2)
    face = scene.side_face(side)
    post_gap = float(rng.uniform(2.0, 3.0))

    def paint() -> None:
        canvas = scene.canvas
        panel = cam.side_quad(u, z0, z1, 0.0, height)
        # the mesh between posts: blended into the image, labelled fence as annotators do
        mesh = np.zeros(canvas.label.shape, dtype=np.uint8)
        fixed = np.round(np.clip(panel, -16000, 16000) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(mesh, [fixed], 1, cv2.LINE_8, 4)
        region = mesh.astype(bool)
        if region.any():
            tone = np.array(scene.tint(colour, z0 + 5, face), dtype=np.float32)
            canvas.image[region] = (canvas.image[region] * 0.5 + tone * 0.5).astype(np.uint8)
            canvas.label[region] = FENCE
        rails = [cam.side_quad(u, z0, z1, y, y + 0.06) for y in (0.15, height - 0.08)]
        canvas.polygons(rails, scene.tint(colour, z0 + 5, face), FENCE)
        for zp in np.arange(z0, z1, post_gap):
            post = cam.side_quad(u, float(zp), float(zp) + 0.08, 0.0, height + 0.05)
            canvas.polygon(post, scene.tint(colour, float(zp), "front"), FENCE)

    scene.add(z0 + 0.3, paint)


def _hedge(scene: Scene, side: int, u: float, z0: float, z1: float, height: float) -> None:
    cam = scene.camera
    green = (scene.rng.uniform(40, 70), scene.rng.uniform(80, 110), scene.rng.uniform(30, 55))
    face = scene.side_face(side)

    def paint() -> None:
        scene.canvas.polygon(cam.side_quad(u, z0, z1, 0, height), scene.tint(green, z0 + 5, face), VEGETATION)
        top = cam.side_quad(u + side * 0.8, z0, z1, height - 0.01, height)
        scene.canvas.polygon(np.concatenate([cam.side_quad(u, z0, z1, height, height)[[1, 2]], top[[2, 1]]]),
                             scene.tint(green, z0 + 5, "top"), VEGETATION)  # fmt: skip
        scene.canvas.polygon(cam.front_quad(u, u + side * 0.8, z0, 0, height, anchor_u=u),
                             scene.tint(green, z0, "front"), VEGETATION)  # fmt: skip

    scene.add(z0 + 0.4, paint)


def _park_trees(scene: Scene, side: int, outer: float) -> None:
    rng = scene.rng
    for _ in range(int(rng.integers(6, 22))):
        u = outer + side * float(rng.uniform(1.5, 30))
        z = float(rng.uniform(3, 160))
        add_tree(scene, u, z, scale=float(rng.uniform(0.8, 1.6)))
    if rng.random() < 0.5:
        _building(scene, side, outer + side * rng.uniform(25, 60), 5.0, float(rng.uniform(60, 200)),
                  float(rng.uniform(10, 40)), gap_before=True)  # fmt: skip
