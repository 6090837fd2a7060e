"""Time the grid kernels on one core: SGM ray tracing, warps, RGM and the eOGM update.

Usage: ``python benchmarks/grid_kernels.py [--repeats N] [--points N] [--seed S]``. Prints
one JSON line of milliseconds per call (median over ``--repeats`` calls after a JIT warm-up,
numba on 1 thread) on the default 128 x 128 grid at 1/3 m:

* ``sgm_wedges_ms`` / ``sgm_traversal_ms``: ``sensor_grid_map`` with ``--points`` returns
  spread uniformly over the disc of 75 m around the sensor (most beyond the grid), default
  wedge method and the per-return Amanatides-Woo reference; ``sgm_wedges_cold_ms`` includes
  building the per-sensor wedge tables (once per sensor position, then cached);
* ``warp_classes_ms``, ``warp_masses_bilinear_ms``, ``warp_masses_nearest_ms``: one warp
  with a generic transform (1.3 m, 0.4 m, 8 degrees);
* ``rgm_frame_ms``: one RGM for one frame and one offset (pose transform, class warp,
  residual);
* ``evidential_update_ms``: one eOGM filter step (measurement masses, bilinear mass warp,
  aging, Dempster combination).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

try:
    import dynocc  # noqa: F401
except ImportError:  # not installed: run from a checkout
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

import numba  # noqa: E402

from dynocc.grids import GridSpec, raytrace  # noqa: E402
from dynocc.grids.evidential import evidential_update  # noqa: E402
from dynocc.grids.raytrace import ego_footprint_mask, sensor_grid_map  # noqa: E402
from dynocc.grids.rgm import residual_grid_map  # noqa: E402
from dynocc.grids.warp import relative_se2, warp_classes, warp_masses  # noqa: E402

SENSOR_XY = (1.2, 0.0)


def _median_ms(fn, repeats: int) -> float:
    fn()  # JIT warm-up (and numba cache load)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return round(1000.0 * float(np.median(times)), 3)


def _pose(x, y, yaw):
    pose = np.eye(4)
    pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    pose[:2, 3] = (x, y)
    return pose


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    numba.set_num_threads(1)
    spec = GridSpec()
    rng = np.random.default_rng(args.seed)
    radius = 75.0 * np.sqrt(rng.random(args.points))
    azimuth = rng.uniform(-np.pi, np.pi, args.points)
    points = np.c_[SENSOR_XY[0] + radius * np.cos(azimuth), radius * np.sin(azimuth)]
    ego = ego_footprint_mask(spec)

    results: dict[str, float | int] = {}
    results["sgm_wedges_ms"] = _median_ms(
        lambda: sensor_grid_map(points, SENSOR_XY, spec, ego), args.repeats
    )

    def cold():
        raytrace._wedge_tables.cache_clear()
        sensor_grid_map(points, SENSOR_XY, spec, ego)

    results["sgm_wedges_cold_ms"] = _median_ms(cold, max(3, args.repeats // 10))
    results["sgm_traversal_ms"] = _median_ms(
        lambda: sensor_grid_map(points, SENSOR_XY, spec, ego, method="traversal"),
        max(3, args.repeats // 3),
    )

    sgm_past = sensor_grid_map(points, SENSOR_XY, spec, ego)
    sgm_now = sensor_grid_map(points[::-1] + 0.2, SENSOR_XY, spec, ego)
    pose_past, pose_now = _pose(0.0, 0.0, 0.0), _pose(1.3, 0.4, math.radians(8.0))
    transform = relative_se2(pose_past, pose_now)
    masses = rng.dirichlet([1, 1, 1], spec.shape).transpose(2, 0, 1)[:2].copy()

    results["warp_classes_ms"] = _median_ms(
        lambda: warp_classes(sgm_past, transform, spec), args.repeats
    )
    results["warp_masses_bilinear_ms"] = _median_ms(
        lambda: warp_masses(masses, transform, spec), args.repeats
    )
    results["warp_masses_nearest_ms"] = _median_ms(
        lambda: warp_masses(masses, transform, spec, method="nearest"), args.repeats
    )
    results["rgm_frame_ms"] = _median_ms(
        lambda: residual_grid_map(
            sgm_now, warp_classes(sgm_past, relative_se2(pose_past, pose_now), spec)
        ),
        args.repeats,
    )
    results["evidential_update_ms"] = _median_ms(
        lambda: evidential_update(masses, sgm_now, transform, spec), args.repeats
    )
    results["points"] = args.points
    results["grid"] = spec.size
    results["threads"] = numba.get_num_threads()
    print(json.dumps(results))


if __name__ == "__main__":
    main()
