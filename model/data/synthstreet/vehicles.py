"""Road vehicles: parked cars along the curb, traffic in every lane (cars, trucks, buses) and the
occasional cyclist; each vehicle is a set of shaded boxes on tyres."""

from __future__ import annotations

import numpy as np

from model.data.synthstreet.classes import BUS, CAR, TRUCK
from model.data.synthstreet.palette import CAR_PAINTS
from model.data.synthstreet.people import add_cyclist
from model.data.synthstreet.scene import Scene


def add_parked_cars(scene: Scene, side: int) -> None:
    """A row of cars in the parking lane on ``side``, most facing away."""
    rng = scene.rng
    curb = scene.layout.road_edge(side)
    z = float(rng.uniform(2.0, 10.0))
    while z < 90:
        if rng.random() < 0.6:
            length = float(rng.uniform(3.9, 4.9))
            u = curb - side * rng.uniform(1.05, 1.3)
            _car(scene, u, z, length, facing_camera=bool(rng.random() < 0.3))
            z += length + float(rng.uniform(0.6, 2.5))
        else:
            z += float(rng.uniform(3, 10))


def add_traffic(scene: Scene) -> None:
    """Vehicles in each lane (oncoming ones face the camera), then maybe cyclists by the right curb."""
    lay, rng = scene.layout, scene.rng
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
                    _car(scene, u, z, length, facing_camera=oncoming)
                elif kind == "truck":
                    length = float(rng.uniform(7, 10))
                    _truck(scene, u, z, length, facing_camera=oncoming)
                else:
                    length = float(rng.uniform(11, 13))
                    _bus(scene, u, z, length, facing_camera=oncoming)
                z += length + float(rng.uniform(4, 25))
            else:
                z += float(rng.uniform(8, 30))
    if rng.random() < 0.3:
        for _ in range(int(rng.integers(1, 3))):
            u = lay.road_edge(1) - float(rng.uniform(0.5, 1.0))
            add_cyclist(scene, u, float(rng.uniform(6, 40)))


def _box_faces(
    scene: Scene, u0: float, u1: float, y0: float, y1: float, z0: float, z1: float
) -> list[tuple[str, np.ndarray]]:
    """The faces of an axis-aligned box the camera can see, in painting order."""
    cam = scene.camera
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


def _vehicle_shadow(scene: Scene, u0: float, u1: float, z0: float, z1: float) -> None:
    scene.shadow_polygon(scene.camera.ground_band(u0 - 0.1, u1 + 0.1, max(z0 - 0.2, 0.6), z1, steps=4))


def _wheels(scene: Scene, u0: float, u1: float, z0: float, z1: float, radius: float, label: int) -> None:
    """Tyres: discs on the visible side face, and the tyre bottoms seen under the front face."""
    cam, canvas = scene.camera, scene.canvas
    rubber = scene.tint((25, 25, 27), z0)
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


def _car(scene: Scene, u: float, z: float, length: float, facing_camera: bool) -> None:
    rng = scene.rng
    width = float(rng.uniform(1.7, 1.95))
    body_h = float(rng.uniform(0.85, 1.05))
    roof_h = float(rng.uniform(1.35, 1.6)) if rng.random() < 0.8 else float(rng.uniform(1.7, 1.95))
    paint_colour = scene.jitter(scene.pick(CAR_PAINTS), 0.1)
    glass = scene.jitter((45, 55, 65), 0.2)
    u0, u1 = u - width / 2, u + width / 2
    z0, z1 = z, z + length
    cabin_z0 = z0 + length * (0.28 if facing_camera else 0.22)
    cabin_z1 = z1 - length * (0.22 if facing_camera else 0.28)
    _vehicle_shadow(scene, u0, u1, z0, z1)

    def paint() -> None:
        canvas, cam = scene.canvas, scene.camera
        _wheels(scene, u0, u1, z0, z1, 0.32, CAR)
        for face, quad in _box_faces(scene, u0, u1, 0.28, body_h, z0, z1):
            canvas.polygon(quad, scene.tint(paint_colour, z0, face), CAR)
        for face, quad in _box_faces(scene, u0 + 0.12, u1 - 0.12, body_h, roof_h, cabin_z0, cabin_z1):
            canvas.polygon(quad, scene.tint(paint_colour if face == "top" else glass, z0, face), CAR)
        # the sloped windshield / rear window joining the bonnet to the cabin
        slope = cam.front_quad(u0 + 0.15, u1 - 0.15, (z0 + cabin_z0) / 2, body_h, (body_h + roof_h) / 2, anchor_u=u)
        canvas.polygon(slope, scene.tint(glass, z0, "front"), CAR)
        lamp = (250, 245, 220) if facing_camera else (200, 25, 25)
        for lx in (u0 + 0.1, u1 - 0.35):
            quad = cam.front_quad(lx, lx + 0.25, z0, body_h - 0.3, body_h - 0.14, anchor_u=u)
            canvas.polygon(quad, scene.tint(lamp, z0), None)
        plate = cam.front_quad(u - 0.26, u + 0.26, z0, 0.4, 0.52, anchor_u=u)
        canvas.polygon(plate, scene.tint((225, 225, 220), z0), None)

    scene.add(z0, paint)


def _truck(scene: Scene, u: float, z: float, length: float, facing_camera: bool) -> None:
    rng = scene.rng
    width = 2.5
    box_h = float(rng.uniform(3.2, 3.9))
    cab_len = 2.3
    cargo = scene.jitter(scene.pick(((230, 230, 230), (200, 60, 40), (60, 80, 140), (180, 180, 170))), 0.1)
    cab = scene.jitter(scene.pick(CAR_PAINTS), 0.1)
    glass = scene.jitter((40, 50, 60), 0.2)
    u0, u1 = u - width / 2, u + width / 2
    z0, z1 = z, z + length
    _vehicle_shadow(scene, u0, u1, z0, z1)
    if facing_camera:
        cab_span, cargo_span = (z0, z0 + cab_len), (z0 + cab_len + 0.3, z1)
    else:
        cargo_span, cab_span = (z0, z1 - cab_len - 0.3), (z1 - cab_len, z1)

    def paint() -> None:
        canvas, cam = scene.canvas, scene.camera
        _wheels(scene, u0, u1, z0, z1, 0.5, TRUCK)
        parts = [(cargo_span, 1.0, box_h, cargo), (cab_span, 0.7, 3.0, cab)]
        if facing_camera:
            parts = parts[::-1]
        for (pz0, pz1), y0, y1, colour in sorted(parts, key=lambda p: -p[0][0]):
            for face, quad in _box_faces(scene, u0, u1, y0, y1, pz0, pz1):
                canvas.polygon(quad, scene.tint(colour, pz0, face), TRUCK)
        if facing_camera:
            wind = cam.front_quad(u0 + 0.2, u1 - 0.2, z0, 1.9, 2.8, anchor_u=u)
            canvas.polygon(wind, scene.tint(glass, z0), None)
        else:
            seam = cam.front_quad(u - 0.02, u + 0.02, z0, 1.1, box_h - 0.1, anchor_u=u)
            canvas.polygon(seam, scene.tint((60, 60, 60), z0), None)
        bumper = cam.front_quad(u0, u1, z0, 0.45, 0.7, anchor_u=u)
        canvas.polygon(bumper, scene.tint((40, 40, 40), z0), TRUCK)

    scene.add(z0, paint)


def _bus(scene: Scene, u: float, z: float, length: float, facing_camera: bool) -> None:
    rng = scene.rng
    width, height = 2.55, float(rng.uniform(3.0, 3.3))
    body = scene.jitter(scene.pick(((230, 200, 40), (200, 40, 40), (240, 240, 240), (40, 110, 170))), 0.1)
    glass = scene.jitter((35, 45, 55), 0.2)
    u0, u1 = u - width / 2, u + width / 2
    z0, z1 = z, z + length
    _vehicle_shadow(scene, u0, u1, z0, z1)

    def paint() -> None:
        canvas, cam = scene.canvas, scene.camera
        _wheels(scene, u0, u1, z0, z1, 0.5, BUS)
        for face, quad in _box_faces(scene, u0, u1, 0.3, height, z0, z1):
            canvas.polygon(quad, scene.tint(body, z0, face), BUS)
            if face in ("left", "right"):
                side_u = u0 if face == "left" else u1
                band = cam.side_quad(side_u, z0 + 0.4, z1 - 0.6, 1.3, height - 0.35)
                canvas.polygon(band, scene.tint(glass, z0, face), None)
        window = cam.front_quad(u0 + 0.15, u1 - 0.15, z0, 1.3 if facing_camera else 1.8, height - 0.3, anchor_u=u)
        canvas.polygon(window, scene.tint(glass, z0), None)

    scene.add(z0, paint)
