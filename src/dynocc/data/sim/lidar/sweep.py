"""Casting one sweep: :func:`cast_sweep` and its result :class:`Sweep`.

A ray-casting spinning LiDAR for the simulated urban world.

The sensor is modelled on Waymo's top LiDAR: ``num_beams`` lasers at fixed inclinations
spin about the vehicle's z axis and fire ``azimuth_steps`` times per revolution. The sweep
is instantaneous (no rolling shutter): every ray leaves the sensor at the same pose.

Frames and conventions
----------------------
* Vehicle frame: x forward, y left, z up, metres, origin on the ground below the middle of
  the rear axle. The sensor origin is ``LidarConfig.mount_xyz_m`` in this frame and its
  axes are the vehicle axes.
* World frame: that of :class:`dynocc.data.sim.scene.Scene`; ``vehicle_pose`` maps vehicle
  to world (``p_world = R @ p_vehicle + t``). Ray directions are defined in the vehicle
  frame and rotated by the full 3D rotation ``R``, so a pitched or rolled vehicle scans a
  tilted cone.
* Range image ``(num_beams, azimuth_steps)``: row ``b`` is the beam with the ``b``-th
  smallest inclination (row 0 points lowest); column ``c`` has azimuth
  ``-pi + 2 pi (c + 0.5) / azimuth_steps`` radians, counter-clockwise from the vehicle's
  +x axis, so the columns tile the full circle.
* Range is the distance from the sensor origin along the ray, metres.

Geometry
--------
Rays are intersected exactly with oriented boxes (slab test in the box frame), vertical
finite cylinders (side and caps, as an interval intersection) and spheres, and with the
bilinear terrain heightfield. The nearest positive hit wins, so objects occlude each other
and the terrain. A ray starting inside a solid does not see that solid (so a sensor inside
the ego vehicle's own box sees through it).

Acceleration: primitives beyond ``max_range_m`` are culled; each remaining primitive's
bounding sphere, seen from the sensor, subtends an azimuth interval that is exact under
pitch and roll because it is computed in the sensor frame. Primitives are binned by column
in CSR lists sorted by their nearest possible distance, so each ray tests only its
column's candidates and stops once the next candidate cannot beat the current hit. The
terrain is marched with a 2D DDA over a two-level max-height pyramid (groups of 8 x 8
blocks of 8 x 8 cells, built per sweep over the square the sensor can reach), descending
into a group's blocks, and a block's cells, only where the ray dips below that span's
maximum height. Inside a cell the bilinear surface along the ray is a quadratic in the ray
parameter and is solved in closed form, so terrain hits lie on the surface to
floating-point precision (no iterative refinement needed) and the first crossing is never
skipped, whatever the slope, bumps or curb steps.

The kernels are serial (one core); parallelise across sweeps if needed.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from dynocc.data.frame import check_rigid
from dynocc.data.sim.lidar.binning import _bin_primitives
from dynocc.data.sim.lidar.cast_kernel import _cast_rays
from dynocc.data.sim.lidar.config import LidarConfig
from dynocc.data.sim.lidar.terrain_pyramid import _terrain_window
from dynocc.data.sim.scene import NO_HIT, Scene


@dataclass
class Sweep:
    """One LiDAR sweep.

    Attributes:
        points_vehicle: ``(N, 3)`` float32, returns in the vehicle frame, metres.
        object_index: ``(N,)`` int32, ``Scene.objects`` index of what each return hit, or
            ``TERRAIN_HIT``.
        ranges: ``(num_beams, azimuth_steps)`` float32 range image (noisy), metres; 0 where
            a ray has no return.
        hit: ``(num_beams, azimuth_steps)`` int32 object index, ``TERRAIN_HIT`` or
            ``NO_HIT`` (also for dropped-out and out-of-range rays).
        beam: ``(N,)`` int32 range-image row of each return.
        column: ``(N,)`` int32 range-image column of each return.
        sensor_origin_vehicle: ``(3,)`` float64, sensor origin in the vehicle frame, metres.
    Points are in range-image order (row-major over ``(beam, column)``).
    """

    points_vehicle: np.ndarray
    object_index: np.ndarray
    ranges: np.ndarray
    hit: np.ndarray
    beam: np.ndarray
    column: np.ndarray
    sensor_origin_vehicle: np.ndarray

    @property
    def num_points(self) -> int:
        return int(self.points_vehicle.shape[0])


def cast_sweep(
    scene: Scene,
    vehicle_pose: np.ndarray,
    config: LidarConfig,
    rng: np.random.Generator,
    exclude_objects: Iterable[int] = (),
) -> Sweep:
    """Cast one instantaneous sweep of ``config`` from ``vehicle_pose`` into ``scene``.

    Args:
        scene: world-frame terrain and primitives.
        vehicle_pose: ``(4, 4)`` world-from-vehicle rigid transform.
        config: sensor model (validated here).
        rng: the only source of randomness (dropout, then range noise; both are drawn for
            every ray, so sweeps with equal seeds and shapes share their random streams).
        exclude_objects: ``Scene.objects`` indices whose primitives are invisible to this
            sensor (e.g. the ego vehicle itself).
    Returns:
        A :class:`Sweep`; see its docstring for shapes and frames.
    """
    config.validate()
    pose = np.asarray(vehicle_pose, dtype=np.float64)
    check_rigid(pose, "vehicle_pose: ")
    rotation = np.ascontiguousarray(pose[:3, :3])
    mount = np.asarray(config.mount_xyz_m, dtype=np.float64)
    origin = rotation @ mount + pose[:3, 3]
    max_range = float(config.max_range_m)

    inclinations = config.beam_inclinations_rad()
    azimuths = config.column_azimuths_rad()
    num_beams, num_columns = inclinations.shape[0], azimuths.shape[0]

    candidates = _bin_primitives(scene, origin, rotation, azimuths, max_range, exclude_objects)
    terrain = _terrain_window(scene, origin, max_range)

    true_range = np.empty((num_beams, num_columns), np.float64)
    true_hit = np.empty((num_beams, num_columns), np.int32)
    _cast_rays(
        origin,
        rotation,
        np.sin(inclinations),
        np.cos(inclinations),
        np.cos(azimuths),
        np.sin(azimuths),
        max_range,
        *candidates,
        *terrain,
        true_range,
        true_hit,
    )

    dropped = rng.random((num_beams, num_columns)) < config.dropout_prob
    noisy_range = true_range + config.range_noise_std_m * rng.standard_normal(
        (num_beams, num_columns)
    )
    valid = (
        (true_hit != NO_HIT)
        & ~dropped
        & (noisy_range >= config.min_range_m)
        & (noisy_range <= max_range)
        & (true_range >= config.min_range_m)
    )

    beam, column = np.nonzero(valid)
    point_range = noisy_range[beam, column]
    cos_incl = np.cos(inclinations)[beam]
    directions = np.stack(
        (
            cos_incl * np.cos(azimuths)[column],
            cos_incl * np.sin(azimuths)[column],
            np.sin(inclinations)[beam],
        ),
        axis=1,
    )
    points = mount + point_range[:, None] * directions

    return Sweep(
        points_vehicle=points.astype(np.float32),
        object_index=true_hit[beam, column].astype(np.int32),
        ranges=np.where(valid, noisy_range, 0.0).astype(np.float32),
        hit=np.where(valid, true_hit, NO_HIT).astype(np.int32),
        beam=beam.astype(np.int32),
        column=column.astype(np.int32),
        sensor_origin_vehicle=mount.copy(),
    )
