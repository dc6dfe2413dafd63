"""People: pedestrians on the sidewalks and crossing at the crosswalk, and cyclists seen from behind."""

from __future__ import annotations

import numpy as np

from model.data.synthstreet.classes import BICYCLE, PERSON, RIDER
from model.data.synthstreet.palette import CLOTHES, SKIN
from model.data.synthstreet.scene import Scene


def add_people(scene: Scene) -> None:
    """Pedestrians on either sidewalk, and maybe a few on the crosswalk."""
    lay, rng = scene.layout, scene.rng
    for _ in range(int(rng.integers(0, 12))):
        side = int(rng.choice([-1, 1]))
        curb, outer = lay.road_edge(side), lay.sidewalk_edge(side)
        u = float(rng.uniform(min(curb, outer) + 0.4, max(curb, outer) - 0.4))
        _person(scene, u, float(rng.uniform(3, 70)))
    if scene.crosswalk is not None and rng.random() < 0.7:
        z0, z1 = scene.crosswalk
        for _ in range(int(rng.integers(1, 5))):
            u = float(rng.uniform(lay.road_edge(-1), lay.road_edge(1)))
            _person(scene, u, float(rng.uniform(z0, z1)))


def _figure(height: float, stride: float) -> list[tuple[str, np.ndarray]]:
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


def _person(scene: Scene, u: float, z: float) -> None:
    cam, rng = scene.camera, scene.rng
    height = float(rng.uniform(1.55, 1.95))
    stride = float(rng.uniform(-0.12, 0.12))
    colours = {
        "leg": scene.jitter(scene.pick(CLOTHES), 0.15),
        "torso": scene.jitter(scene.pick(CLOTHES), 0.15),
        "skin": scene.pick(SKIN),
    }
    colours["arm"] = colours["torso"] if rng.random() < 0.6 else colours["skin"]
    hair = scene.jitter(scene.pick(((30, 25, 20), (90, 60, 30), (160, 130, 80), (120, 120, 120))), 0.1)
    if scene.lighting.sun_side:
        scene.shadow_polygon(cam.ground_band(u - 0.25, u + 0.25, z, z + 0.6, steps=2))

    def paint() -> None:
        canvas = scene.canvas
        for part, shape in _figure(height, stride):
            canvas.polygon(cam.billboard(u, z, shape), scene.tint(colours[part], z), PERSON)
        s = height / 1.75
        ppm = cam.pixels_per_metre(z)
        head = cam.billboard(u, z, np.array([[0.0, 1.65 * s]]))[0]
        canvas.ellipse((head[0], head[1]), (0.1 * s * ppm, 0.125 * s * ppm), scene.tint(colours["skin"], z), PERSON)
        top = cam.billboard(u, z, np.array([[0.0, 1.7 * s]]))[0]
        canvas.ellipse((top[0], top[1]), (0.105 * s * ppm, 0.07 * s * ppm), scene.tint(hair, z), PERSON)

    scene.add(z, paint)


def add_cyclist(scene: Scene, u: float, z: float) -> None:
    """A cyclist seen from behind: a seated rider over an edge-on bicycle."""
    cam = scene.camera
    shirt = scene.jitter(scene.pick(CLOTHES), 0.15)
    pants = scene.jitter(scene.pick(CLOTHES), 0.15)
    skin = scene.pick(SKIN)
    frame = scene.jitter(scene.pick(((30, 30, 30), (150, 20, 20), (30, 60, 150), (200, 200, 200))), 0.1)

    def paint() -> None:
        canvas = scene.canvas
        wheel = np.array([[-0.025, 0.0], [-0.025, 0.7], [0.025, 0.7], [0.025, 0.0]])
        canvas.polygon(cam.billboard(u, z + 1.0, wheel), scene.tint((25, 25, 25), z), BICYCLE)
        bar = np.array([[-0.3, 1.0], [-0.3, 1.04], [0.3, 1.04], [0.3, 1.0]])
        canvas.polygon(cam.billboard(u, z + 1.0, bar), scene.tint(frame, z), BICYCLE)
        canvas.polygon(cam.billboard(u, z, wheel), scene.tint((25, 25, 25), z), BICYCLE)
        post = np.array([[-0.03, 0.35], [-0.03, 0.85], [0.03, 0.85], [0.03, 0.35]])
        canvas.polygon(cam.billboard(u, z, post), scene.tint(frame, z), BICYCLE)
        legs = [np.array([[-0.16, 0.95], [-0.02, 0.95], [-0.08, 0.25], [-0.16, 0.25]]),
                np.array([[0.02, 0.95], [0.16, 0.95], [0.16, 0.45], [0.08, 0.45]])]  # fmt: skip
        for leg in legs:
            canvas.polygon(cam.billboard(u, z + 0.2, leg), scene.tint(pants, z), RIDER)
        torso = np.array([[-0.2, 0.9], [-0.18, 1.5], [0.18, 1.5], [0.2, 0.9]])
        canvas.polygon(cam.billboard(u, z + 0.2, torso), scene.tint(shirt, z), RIDER)
        ppm = cam.pixels_per_metre(z + 0.2)
        head = cam.billboard(u, z + 0.2, np.array([[0.0, 1.63]]))[0]
        canvas.ellipse((head[0], head[1]), (0.1 * ppm, 0.12 * ppm), scene.tint(skin, z), RIDER)

    scene.add(z, paint)
