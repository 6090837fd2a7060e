"""Time one default LiDAR sweep (64 x 2650 rays) on one core in a representative town scene.

Usage: ``python benchmarks/lidar.py [--sweeps N] [--seed S]``. Prints one JSON line.

The scene is built here: a 400 m x 400 m heightfield at 0.1 m (gentle slope, bumps, two
crossing roads with 0.15 m curbs), about 50 vehicles, 100 buildings and walls, 100 poles
and 80 tree crowns within 75 m of the sensor.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

try:
    import dynocc  # noqa: F401
except ImportError:  # not installed: run from a checkout
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

import numba  # noqa: E402

from dynocc.data.sim.lidar import LidarConfig, cast_sweep  # noqa: E402
from dynocc.data.sim.scene import Heightfield, Primitives, Scene  # noqa: E402

ROAD_HALF_WIDTH_M = 5.0
SIDEWALK_WIDTH_M = 3.0
CURB_HEIGHT_M = 0.15


def build_town(rng: np.random.Generator, half_extent_m: float = 200.0, resolution_m: float = 0.1):
    """A synthetic town around the world origin; the ego drives along the x road."""
    n = int(round(2 * half_extent_m / resolution_m)) + 1
    axis = -half_extent_m + resolution_m * np.arange(n)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    heights = 0.02 * x + 0.01 * y + 0.3 * np.sin(x / 23.0) * np.cos(y / 17.0)
    heights += 0.03 * np.sin(x * 1.7 + 0.4) * np.sin(y * 1.3)
    # Sidewalks beside the x road (|y| <= 5) and the y road (|x - 40| <= 5) are raised.
    on_road = (np.abs(y) <= ROAD_HALF_WIDTH_M) | (np.abs(x - 40.0) <= ROAD_HALF_WIDTH_M)
    heights += np.where(on_road, 0.0, CURB_HEIGHT_M)
    terrain = Heightfield(
        origin_xy=np.array([-half_extent_m, -half_extent_m]),
        resolution_m=resolution_m,
        heights=heights.astype(np.float32),
    )

    def ground(px, py):
        return terrain.height_at(np.asarray(px), np.asarray(py))

    parts = []
    objects = 0

    # Vehicles on the roads.
    num_vehicles = 50
    along = rng.uniform(-70, 70, num_vehicles)
    lane = rng.choice([-2.5, 2.5], num_vehicles)
    on_x_road = rng.random(num_vehicles) < 0.7
    vx = np.where(on_x_road, along, 40.0 + lane)
    vy = np.where(on_x_road, lane, along)
    keep = np.hypot(vx, vy) > 6.0
    vx, vy = vx[keep], vy[keep]
    size = np.column_stack(
        (
            rng.uniform(4.0, 5.2, vx.size),
            rng.uniform(1.8, 2.1, vx.size),
            rng.uniform(1.4, 2.0, vx.size),
        )
    )
    yaw = np.where(on_x_road[keep], 0.0, np.pi / 2) + rng.normal(0, 0.05, vx.size)
    center = np.column_stack((vx, vy, ground(vx, vy) + size[:, 2] / 2))
    parts.append(_boxes(center, size, yaw, objects))
    objects += vx.size

    # Buildings and walls beyond the sidewalks.
    num_buildings = 100
    bx = rng.uniform(-75, 75, num_buildings)
    side = rng.choice([-1.0, 1.0], num_buildings)
    depth = rng.uniform(0.3, 15.0, num_buildings)  # thin ones are walls
    by = side * (
        ROAD_HALF_WIDTH_M + SIDEWALK_WIDTH_M + 1.0 + depth / 2 + rng.uniform(0, 40, num_buildings)
    )
    size = np.column_stack(
        (rng.uniform(5.0, 25.0, num_buildings), depth, rng.uniform(2.0, 20.0, num_buildings))
    )
    center = np.column_stack((bx, by, ground(bx, by) + size[:, 2] / 2 - 0.5))
    parts.append(_boxes(center, size, rng.normal(0, 0.1, num_buildings), objects))
    objects += num_buildings

    # Poles on the sidewalks and tree crowns.
    num_poles = 100
    px = rng.uniform(-75, 75, num_poles)
    py = rng.choice([-1.0, 1.0], num_poles) * (
        ROAD_HALF_WIDTH_M + rng.uniform(0.5, SIDEWALK_WIDTH_M, num_poles)
    )
    pz = ground(px, py)
    radius = rng.uniform(0.08, 0.35, num_poles)
    top = pz + rng.uniform(2.5, 8.0, num_poles)
    poles = Primitives.empty()
    poles.cyl_center_xy = np.column_stack((px, py))
    poles.cyl_radius = radius
    poles.cyl_z = np.column_stack((pz - 0.2, top))
    poles.cyl_object = np.arange(objects, objects + num_poles, dtype=np.int32)
    parts.append(poles)
    objects += num_poles

    num_crowns = 80
    sx = rng.uniform(-75, 75, num_crowns)
    sy = rng.choice([-1.0, 1.0], num_crowns) * (
        ROAD_HALF_WIDTH_M + rng.uniform(1.0, 6.0, num_crowns)
    )
    crowns = Primitives.empty()
    crowns.sph_radius = rng.uniform(1.2, 3.0, num_crowns)
    crowns.sph_center = np.column_stack((sx, sy, ground(sx, sy) + 3.0 + crowns.sph_radius))
    crowns.sph_object = np.arange(objects, objects + num_crowns, dtype=np.int32)
    parts.append(crowns)
    objects += num_crowns

    return Scene(terrain=terrain, primitives=Primitives.concatenate(parts), objects=[])


def _boxes(center, size, yaw, first_object):
    boxes = Primitives.empty()
    boxes.box_center = center
    boxes.box_size = size
    boxes.box_yaw = np.asarray(yaw, np.float64)
    boxes.box_object = np.arange(first_object, first_object + center.shape[0], dtype=np.int32)
    return boxes


def ego_pose(scene: Scene) -> np.ndarray:
    """World-from-vehicle pose at the origin, on the road, following the terrain slope."""
    x, y = 0.0, -2.5
    z = float(scene.terrain.height_at(np.array(x), np.array(y)))
    pitch = -np.arctan(0.02)  # climbing the +x slope (nose up is negative pitch about y)
    roll = np.arctan(0.01)
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    rot_y = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rot_x = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    pose = np.eye(4)
    pose[:3, :3] = rot_y @ rot_x
    pose[:3, 3] = (x, y, z)
    return pose


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sweeps", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    numba.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    scene = build_town(rng)
    pose = ego_pose(scene)
    config = LidarConfig()
    cast_sweep(scene, pose, config, rng)  # JIT warm-up

    times = []
    points = []
    for _ in range(args.sweeps):
        start = time.perf_counter()
        sweep = cast_sweep(scene, pose, config, rng)
        times.append(time.perf_counter() - start)
        points.append(sweep.num_points)
    print(
        json.dumps(
            {
                "ms_per_sweep": round(1000.0 * float(np.median(times)), 2),
                "ms_per_sweep_min": round(1000.0 * float(np.min(times)), 2),
                "points_per_sweep": int(np.mean(points)),
                "beams": config.num_beams,
                "azimuth_steps": config.azimuth_steps,
                "threads": numba.get_num_threads(),
            }
        )
    )


if __name__ == "__main__":
    main()
