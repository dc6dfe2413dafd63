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
val = seeds ``VAL_SEED + k`` (500 samples), calib = seeds ``CALIB_SEED + k`` (frames neither trained
nor evaluated on, for calibrating the served blend); the streams cannot overlap below a million samples.
"""

from __future__ import annotations

import numpy as np

from model.data.synthstreet.classes import (
    BICYCLE,
    BUILDING,
    BUS,
    CAR,
    FENCE,
    LIGHT,
    PERSON,
    POLE,
    RIDER,
    ROAD,
    SIDEWALK,
    SIGN,
    SKY,
    TERRAIN,
    TRUCK,
    VEGETATION,
    WALL,
)
from model.data.synthstreet.finishing import finish
from model.data.synthstreet.layout import Lighting, RoadLayout
from model.data.synthstreet.palette import Colour
from model.data.synthstreet.people import add_people
from model.data.synthstreet.randomise import DomainRandomisation, randomise
from model.data.synthstreet.road import paint_ground, paint_markings
from model.data.synthstreet.roadside import add_roadside
from model.data.synthstreet.scene import Scene
from model.data.synthstreet.sky import paint_sky, paint_skyline
from model.data.synthstreet.vehicles import add_traffic

__all__ = [
    "BICYCLE",
    "BUILDING",
    "BUS",
    "CALIB_SEED",
    "CAR",
    "DEFAULT_HEIGHT",
    "DEFAULT_WIDTH",
    "FENCE",
    "LIGHT",
    "PERSON",
    "POLE",
    "RIDER",
    "ROAD",
    "SIDEWALK",
    "SIGN",
    "SKY",
    "TERRAIN",
    "TRAIN_SEED",
    "TRUCK",
    "VAL_COUNT",
    "VAL_SEED",
    "VEGETATION",
    "WALL",
    "Colour",
    "DomainRandomisation",
    "Lighting",
    "RoadLayout",
    "render",
]

TRAIN_SEED = 0
VAL_SEED = 1_000_000
CALIB_SEED = 2_000_000
VAL_COUNT = 500
DEFAULT_WIDTH = 1024
DEFAULT_HEIGHT = 512


def render(
    seed: int,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    randomisation: DomainRandomisation | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One scene: RGB uint8 [height, width, 3] and trainIds uint8 [height, width] (no void).

    The steps run in a fixed order because they share one random stream: changing it changes every scene.
    ``randomisation`` perturbs the finished image from a stream of its own (see ``randomise``), so
    the scene and its labels are the same with or without it.
    """
    scene = Scene(np.random.default_rng(seed), width, height)  # draws lighting, road layout, camera
    paint_sky(scene)
    paint_skyline(scene)
    paint_ground(scene)
    paint_markings(scene)
    for side in (-1, 1):
        add_roadside(scene, side)
    add_traffic(scene)
    add_people(scene)
    scene.apply_shadow()  # onto the ground only: the objects queued above paint over it
    scene.paint_objects()
    image = finish(scene.rng, scene.canvas.image, scene.canvas.label)
    if randomisation is not None:
        image = randomise(image, scene.canvas.label, seed, randomisation)
    return image, scene.canvas.label
