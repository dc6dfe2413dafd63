"""SynthStreet's trainIds, by Cityscapes class name: the labels every painter writes."""

from __future__ import annotations

from model.labels import CLASS_NAMES

_ID = {name: index for index, name in enumerate(CLASS_NAMES)}
ROAD, SIDEWALK, BUILDING, WALL, FENCE = (_ID[n] for n in ("road", "sidewalk", "building", "wall", "fence"))
POLE, LIGHT, SIGN, VEGETATION, TERRAIN = (
    _ID[n] for n in ("pole", "traffic light", "traffic sign", "vegetation", "terrain")
)
SKY, PERSON, RIDER, CAR, TRUCK, BUS = (_ID[n] for n in ("sky", "person", "rider", "car", "truck", "bus"))
BICYCLE = _ID["bicycle"]
