"""Kinds of vehicles (sizes and dynamics), the traffic mixes and size sampling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynocc.data.frame import ObjectClass


@dataclass(frozen=True)
class VehicleType:
    """Size ranges (metres) and dynamics of one kind of vehicle.

    ``rear_overhang`` and ``wheelbase`` are fractions of the length.
    """

    name: str
    class_id: int
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    rear_overhang: float
    wheelbase: float
    accel: tuple[float, float]
    desired_speed: tuple[float, float]
    max_steer: float


VEHICLE_TYPES = {
    "car": VehicleType(
        "car",
        ObjectClass.VEHICLE,
        (4.1, 4.9),
        (1.75, 1.95),
        (1.40, 1.70),
        0.19,
        0.60,
        (1.4, 2.0),
        (10.5, 14.0),
        0.65,
    ),
    "van": VehicleType(
        "van",
        ObjectClass.VEHICLE,
        (5.5, 6.5),
        (2.0, 2.2),
        (2.2, 2.7),
        0.20,
        0.58,
        (1.1, 1.5),
        (10.0, 13.0),
        0.65,
    ),
    "truck": VehicleType(
        "truck",
        ObjectClass.VEHICLE,
        (7.0, 10.0),
        (2.4, 2.55),
        (3.0, 3.5),
        0.21,
        0.55,
        (0.8, 1.1),
        (9.0, 11.5),
        0.75,
    ),
    "bus": VehicleType(
        "bus",
        ObjectClass.VEHICLE,
        (10.5, 12.0),
        (2.5, 2.6),
        (3.0, 3.3),
        0.23,
        0.54,
        (0.8, 1.0),
        (9.0, 11.0),
        0.75,
    ),
    "cyclist": VehicleType(
        "cyclist",
        ObjectClass.CYCLIST,
        (1.7, 1.9),
        (0.6, 0.7),
        (1.65, 1.85),
        0.19,
        0.58,
        (0.8, 1.2),
        (4.0, 6.5),
        0.7,
    ),
}
MOVING_MIX = (("car", 0.74), ("van", 0.12), ("truck", 0.08), ("bus", 0.06))
PARKED_MIX = (("car", 0.8), ("van", 0.2))


def _pick(rng: np.random.Generator, mix) -> str:
    names = [m[0] for m in mix]
    weights = np.array([m[1] for m in mix])
    return names[int(rng.choice(len(names), p=weights / weights.sum()))]


def _sample_vehicle_dims(rng: np.random.Generator, kind: str):
    vt = VEHICLE_TYPES[kind]
    length = rng.uniform(*vt.length)
    width = rng.uniform(*vt.width)
    height = rng.uniform(*vt.height)
    return length, width, height, vt.rear_overhang * length, vt.wheelbase * length
