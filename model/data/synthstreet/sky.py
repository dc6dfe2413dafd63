"""The sky (gradient and clouds) and the hazy skyline of distant buildings and trees on the horizon."""

from __future__ import annotations

import math

import numpy as np

from model.data.street_canvas import smooth_noise
from model.data.synthstreet.classes import BUILDING, VEGETATION
from model.data.synthstreet.palette import FACADES
from model.data.synthstreet.scene import Scene


def paint_sky(scene: Scene) -> None:
    w = scene.width
    h = min(scene.height, math.ceil(scene.camera.horizon_y) + 2)  # the ground covers every row below
    horizon = scene.camera.horizon_y
    t = np.clip(1.0 - np.arange(h, dtype=np.float32) / max(horizon, 1.0), 0.0, 1.0) ** 0.6
    zen = np.array(scene.lighting.sky_zenith, dtype=np.float32)
    hor = np.array(scene.lighting.sky_horizon, dtype=np.float32)
    rows = hor[None, :] * (1 - t[:, None]) + zen[None, :] * t[:, None]
    sky = np.broadcast_to(rows[:, None, :], (h, w, 3))
    if scene.rng.random() < 0.75:
        clouds = smooth_noise(scene.rng, h, w, int(scene.rng.integers(30, 90)))
        clouds += 0.5 * smooth_noise(scene.rng, h, w, 12)
        cover = float(scene.rng.uniform(-0.3, 1.2))
        alpha = np.clip((clouds - cover) * 0.8, 0.0, 0.85)[..., None]
        white = np.array([245, 245, 248], dtype=np.float32) * scene.rng.uniform(0.8, 1.0)
        sky = sky * (1 - alpha) + white * alpha
    scene.canvas.image[:h] = np.clip(sky, 0, 255).astype(np.uint8)


def paint_skyline(scene: Scene) -> None:
    cam, rng = scene.camera, scene.rng
    depth = float(rng.uniform(250, 450))
    base = cam.ground_y(depth) + 3
    ppm = cam.pixels_per_metre(depth)
    x = -10.0
    while x < scene.width + 10:
        seg = float(rng.uniform(15, 90))
        kind = rng.random()
        if kind < 0.5:
            top = base - ppm * rng.uniform(8, 60)
            shape = np.array([[x, base], [x, top], [x + seg, top], [x + seg, base]])
            colour = scene.tint(scene.jitter(scene.pick(FACADES), 0.15), depth)
            scene.canvas.polygon(shape, colour, BUILDING)
        elif kind < 0.85:
            xs = np.linspace(x, x + seg, 8)
            tops = base - ppm * rng.uniform(6, 18, size=8)
            shape = np.concatenate([[[x, base]], np.stack([xs, tops], 1), [[x + seg, base]]])
            green = (rng.uniform(40, 80), rng.uniform(70, 110), rng.uniform(30, 60))
            scene.canvas.polygon(shape, scene.tint(green, depth), VEGETATION)
        x += seg
