"""Ground removal on a raised sidewalk with a 0.25 m curb, a 2 % cross-slope and a curb ramp,
with cars parked beside them (a synthetic sweep from ``tests/synthetic.py``'s ray caster)."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import KIND_VEHICLE, Scene, cast_sweep

from dynocc.grids.ground import segment_ground_mrf

ROAD_HALF_WIDTH_M = 4.0
SIDEWALK_WIDTH_M = 4.0
CURB_M = 0.25
CROSS_SLOPE = 0.02
ROAD_GRADE = 0.01
RAMP_X_M = (6.0, 9.0)  # the curb cut's full-depth stretch along the curb
RAMP_SLOPE = 1.0 / 12.0  # its ramps, across the sidewalk and its flares along it

ROAD, SIDEWALK, TERRAIN = 0, 1, 2


class CurbTerrain:
    """Vehicle-frame ground ``z = h(x, y)``, metres; ``h(0, 0) = 0``.

    A road ``|y| <= 4`` on a 1 % grade along x. Left (``y > 4``): a 0.25 m curb, a 4 m
    sidewalk rising 2 % away from the road, and a curb cut at ``x`` in 6-9 m whose 1:12 ramps
    lead down to the road (flared along x); behind the sidewalk, terrain 5 cm higher. Right:
    a 0.10 m curb, a 2 m sidewalk rising 1 %, then terrain.
    """

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        w = ROAD_HALF_WIDTH_M
        road = ROAD_GRADE * x
        left = road + CURB_M + CROSS_SLOPE * (y - w)
        flare = np.maximum(np.maximum(RAMP_X_M[0] - x, x - RAMP_X_M[1]), 0.0)
        ramp = road + np.minimum(CURB_M, RAMP_SLOPE * (np.maximum(y - w, 0.0) + flare))
        left = np.minimum(left, ramp + CROSS_SLOPE * (y - w))
        left = np.where(y > w + SIDEWALK_WIDTH_M, road + CURB_M + 0.05 + CROSS_SLOPE * 4, left)
        right = road + 0.10 + 0.01 * (-w - y)
        return np.where(y > w, left, np.where(y < -w, right, road))

    def surface(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, float)
        w = ROAD_HALF_WIDTH_M
        return np.where(
            (y > w + SIDEWALK_WIDTH_M) | (y < -w - 2.0),
            TERRAIN,
            np.where(np.abs(y) > w, SIDEWALK, ROAD),
        )


def curb_scene() -> Scene:
    """The terrain with two cars parked at the left curb: one beside the raised sidewalk,
    one beside the curb ramp (body boxes on four wheel boxes that touch the road)."""
    terrain = CurbTerrain()
    boxes = []
    for ident, (cx, cy) in enumerate([(12.0, 3.0), (7.5, 2.9)]):
        length, width, height, clearance = 4.5, 1.85, 1.5, 0.25
        g = float(terrain.height(np.array([cx]), np.array([cy]))[0])
        boxes.append((cx, cy, 0.0, length, width, g + clearance, g + height, KIND_VEHICLE, ident))
        for along in (-0.32 * length, 0.32 * length):
            for across in (-0.5 * width + 0.15, 0.5 * width - 0.15):
                boxes.append(
                    (cx + along, cy + across, 0.0, 0.68, 0.24, g - 0.05, g + clearance + 0.3)
                    + (KIND_VEHICLE, ident)
                )
    return Scene(terrain, np.array(boxes, float).reshape(-1, 9))


@pytest.fixture(scope="module", params=[0, 1])
def curb_cloud(request):
    scene = curb_scene()
    cloud = cast_sweep(scene, np.random.default_rng(request.param), azimuth_steps=1024)
    near = (np.abs(cloud.points[:, 0]) < 21.0) & (np.abs(cloud.points[:, 1]) < 21.0)
    surface = scene.terrain.surface(cloud.points[:, 0], cloud.points[:, 1])
    return cloud, near, surface, segment_ground_mrf(cloud.points)


def test_raised_sidewalk_curb_face_and_ramp_are_ground(curb_cloud):
    cloud, near, surface, ground = curb_cloud
    x, y = cloud.points[:, 0], cloud.points[:, 1]
    on_sidewalk = cloud.is_ground & near & (surface == SIDEWALK)
    on_ramp = on_sidewalk & (y > ROAD_HALF_WIDTH_M) & (x > RAMP_X_M[0] - 3) & (x < RAMP_X_M[1] + 3)
    # the curb face and the first 0.4 m of the sidewalk top behind it
    at_curb = on_sidewalk & (np.abs(y) > ROAD_HALF_WIDTH_M) & (np.abs(y) < ROAD_HALF_WIDTH_M + 0.4)
    assert on_sidewalk.sum() > 5000 and on_ramp.sum() > 1000 and at_curb.sum() > 300
    assert ground[on_sidewalk].mean() > 0.999
    assert ground[on_ramp].mean() > 0.999
    assert ground[at_curb].mean() > 0.995
    for kind in (ROAD, TERRAIN):
        assert ground[cloud.is_ground & near & (surface == kind)].mean() > 0.995


def test_cars_beside_the_curb_are_not_ground(curb_cloud):
    cloud, near, _, ground = curb_cloud
    car = cloud.kind == KIND_VEHICLE
    assert car.sum() > 3000
    # Nothing of a car more than 0.15 m above the ground (sills, wheels, body) is ground,
    # and the few returns called ground are its lowest centimetres.
    assert not ground[car & (cloud.height_above_ground_m > 0.15)].any()
    assert ground[car].mean() < 0.01
    precision = (ground & cloud.is_ground & near).sum() / (ground & near).sum()
    assert precision > 0.999
