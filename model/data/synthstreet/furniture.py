"""Street furniture along the curb: trees, street lamps, sign posts and traffic lights."""

from __future__ import annotations

import cv2
import numpy as np

from model.data.synthstreet.classes import LIGHT, POLE, SIGN, VEGETATION
from model.data.synthstreet.scene import Scene


def add_tree(scene: Scene, u: float, z: float, scale: float) -> None:
    """A trunk and a crown of overlapping blobs, with a ground shadow when the sun is out."""
    cam, rng = scene.camera, scene.rng
    trunk_h = float(rng.uniform(1.8, 3.5) * scale)
    crown = float(rng.uniform(1.5, 3.2) * scale)
    trunk_w = float(rng.uniform(0.2, 0.4) * scale)
    bark = scene.jitter((80, 65, 50), 0.2)
    greens = [
        (rng.uniform(35, 80), rng.uniform(70, 120), rng.uniform(25, 60)) for _ in range(3)
    ]  # fmt: skip
    blobs = [
        (rng.uniform(-0.8, 0.8) * crown, trunk_h + crown * rng.uniform(0.5, 1.3), crown * rng.uniform(0.55, 0.9))
        for _ in range(int(rng.integers(4, 9)))
    ]  # fmt: skip
    if scene.lighting.sun_side:
        lean = -scene.lighting.sun_side * (trunk_h + crown) * 0.6
        centre = cam.project(cam.road_x(u + lean * 0.6, z), 0.0, z)
        ppm = cam.pixels_per_metre(z)
        ax, ay = crown * ppm, crown * ppm * cam.camera_height / max(z, 1.0) * 0.8
        ellipse = cv2.ellipse2Poly((int(centre[0]), int(centre[1])), (max(int(ax), 1), max(int(ay), 1)),
                                   0, 0, 360, 20).astype(np.float64)  # fmt: skip
        scene.shadow_polygon(ellipse)

    def paint() -> None:
        canvas = scene.canvas
        shape = np.array([[-trunk_w / 2, 0], [-trunk_w / 2, trunk_h + crown], [trunk_w / 2, trunk_h + crown],
                          [trunk_w / 2, 0]])  # fmt: skip
        canvas.polygon(cam.billboard(u, z, shape), scene.tint(bark, z), VEGETATION)
        ppm = cam.pixels_per_metre(z)
        for k, (bx, by, br) in enumerate(blobs):
            centre = cam.billboard(u, z, np.array([[bx, by]]))[0]
            colour = scene.tint(greens[k % 3], z, "front" if k % 2 else "top")
            canvas.ellipse((centre[0], centre[1]), (br * ppm, br * ppm * 0.85), colour, VEGETATION)

    scene.add(z, paint)


def add_street_lamp(scene: Scene, side: int, u: float, z: float) -> None:
    """A pole whose arm reaches over the road from ``side``."""
    cam, rng = scene.camera, scene.rng
    height = float(rng.uniform(6, 9))
    arm = float(rng.uniform(1.0, 2.2))
    width = float(rng.uniform(0.12, 0.22))
    metal = scene.jitter((105, 108, 112), 0.2)

    def paint() -> None:
        canvas = scene.canvas
        pole = np.array([[-width / 2, 0], [-width / 2, height], [width / 2, height], [width / 2, 0]])
        canvas.polygon(cam.billboard(u, z, pole), scene.tint(metal, z), POLE)
        reach = -side * arm
        arm_shape = np.array([[0, height - 0.1], [reach, height + 0.1], [reach, height], [0, height - 0.22]])
        canvas.polygon(cam.billboard(u, z, arm_shape), scene.tint(metal, z), POLE)
        head = np.array([[reach - 0.35, height + 0.05], [reach + 0.35, height + 0.05],
                         [reach + 0.25, height - 0.15], [reach - 0.25, height - 0.15]])  # fmt: skip
        canvas.polygon(cam.billboard(u, z, head), scene.tint((200, 200, 190), z), POLE)

    scene.add(z, paint)


def add_sign_post(scene: Scene, side: int, u: float, z: float) -> None:
    """A post with a round, triangular, square or rectangular sign (rim labelled, face image-only)."""
    cam, rng = scene.camera, scene.rng
    height = float(rng.uniform(2.0, 3.0))
    kind = rng.choice(["round", "triangle", "square", "rect"])
    size = float(rng.uniform(0.55, 0.8))
    metal = scene.jitter((130, 132, 135), 0.15)
    palettes = {
        "round": ((200, 30, 30), (240, 240, 240)),
        "triangle": ((210, 30, 30), (240, 240, 235)),
        "square": ((30, 70, 170), (235, 235, 235)),
        "rect": ((20, 110, 60), (235, 235, 235)),
    }
    rim, inner = palettes[str(kind)]

    def paint() -> None:
        canvas = scene.canvas
        pole = np.array([[-0.04, 0], [-0.04, height], [0.04, height], [0.04, 0]])
        canvas.polygon(cam.billboard(u, z, pole), scene.tint(metal, z), POLE)
        cy = height + size / 2
        if kind == "round":
            centre = cam.billboard(u, z, np.array([[0.0, cy]]))[0]
            r = size / 2 * cam.pixels_per_metre(z)
            canvas.ellipse((centre[0], centre[1]), (r, r), scene.tint(rim, z), SIGN)
            canvas.ellipse((centre[0], centre[1]), (r * 0.72, r * 0.72), scene.tint(inner, z), None)
        elif kind == "triangle":
            tri = np.array([[-size / 2, cy - size / 2.4], [0, cy + size / 2], [size / 2, cy - size / 2.4]])
            canvas.polygon(cam.billboard(u, z, tri), scene.tint(rim, z), SIGN)
            canvas.polygon(cam.billboard(u, z, (tri - [0, cy]) * 0.6 + [0, cy - 0.03]), scene.tint(inner, z), None)
        else:
            w = size * (1.6 if kind == "rect" else 1.0)
            rect = np.array([[-w / 2, cy - size / 2], [-w / 2, cy + size / 2], [w / 2, cy + size / 2],
                             [w / 2, cy - size / 2]])  # fmt: skip
            canvas.polygon(cam.billboard(u, z, rect), scene.tint(rim, z), SIGN)
            canvas.polygon(cam.billboard(u, z, (rect - [0, cy]) * [0.8, 0.3] + [0, cy]), scene.tint(inner, z), None)

    scene.add(z, paint)


def add_traffic_light(scene: Scene, side: int, u: float, z: float) -> None:
    """A three-lamp signal on a post, or hung from a mast over the road from ``side``."""
    cam, rng = scene.camera, scene.rng
    height = float(rng.uniform(2.6, 3.6))
    overhead = rng.random() < 0.4
    reach = -side * float(rng.uniform(3.0, 6.0)) if overhead else 0.0
    metal = scene.jitter((70, 72, 75), 0.2)
    housing = scene.jitter((35, 35, 38), 0.2)
    lit = int(rng.integers(0, 3))
    lamps = ((230, 40, 30), (240, 180, 30), (40, 220, 90))

    def paint() -> None:
        canvas = scene.canvas
        top = height + (2.5 if overhead else 0.0)
        pole = np.array([[-0.07, 0], [-0.07, top], [0.07, top], [0.07, 0]])
        canvas.polygon(cam.billboard(u, z, pole), scene.tint(metal, z), POLE)
        box_x = 0.0
        box_top = height + 0.9
        if overhead:
            mast = np.array([[0, top], [reach, top], [reach, top - 0.12], [0, top - 0.12]])
            canvas.polygon(cam.billboard(u, z, mast), scene.tint(metal, z), POLE)
            box_x, box_top = reach, top - 0.12
        box = np.array([[box_x - 0.17, box_top - 0.9], [box_x - 0.17, box_top], [box_x + 0.17, box_top],
                        [box_x + 0.17, box_top - 0.9]])  # fmt: skip
        canvas.polygon(cam.billboard(u, z, box), scene.tint(housing, z), LIGHT)
        ppm = cam.pixels_per_metre(z)
        for k in range(3):
            centre = cam.billboard(u, z, np.array([[box_x, box_top - 0.15 - 0.3 * k]]))[0]
            colour = lamps[k] if k == lit else tuple(c * 0.25 for c in lamps[k])
            canvas.ellipse((centre[0], centre[1]), (0.1 * ppm, 0.1 * ppm), colour, None)  # type: ignore[arg-type]

    scene.add(z, paint)
