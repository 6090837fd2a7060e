"""A ray-casting spinning LiDAR for the simulated urban world.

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

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numba import njit

from dynocc.data.frame import check_rigid
from dynocc.data.sim.scene import NO_HIT, TERRAIN_HIT, Scene

# Width of the "waymo" beam warping: the beam spacing far from the horizon is about
# cosh(_WAYMO_WARP * fraction_of_fov_away) times the spacing at the horizon.
_WAYMO_WARP = 2.0

# Terrain max-height pyramid: block edge in heightfield cells, group edge in blocks.
_TERRAIN_BLOCK_CELLS = 8
_TERRAIN_GROUP_BLOCKS = 8

_KIND_BOX = 0
_KIND_CYLINDER = 1
_KIND_SPHERE = 2

_BEAM_SPACINGS = ("waymo", "uniform")


@dataclass
class LidarConfig:
    """Intrinsics and noise model of a spinning LiDAR (defaults: Waymo's top LiDAR).

    Attributes:
        num_beams: number of lasers (rows of the range image).
        inclination_min_deg, inclination_max_deg: inclination of the lowest and highest
            beam above the sensor's xy plane, degrees.
        beam_spacing: ``"waymo"`` (beams denser near the horizon, by a smooth sinh warping
            of a uniform spacing) or ``"uniform"``.
        azimuth_steps: firings per revolution (columns of the range image).
        max_range_m: returns farther than this are dropped, metres.
        min_range_m: returns nearer than this are dropped, metres.
        range_noise_std_m: standard deviation of the Gaussian range noise, metres.
        dropout_prob: probability that a ray with a return loses it, independently per ray.
        mount_xyz_m: sensor origin in the vehicle frame, metres.
        rate_hz: revolutions per second (sweep period ``1 / rate_hz``).
    """

    num_beams: int = 64
    inclination_min_deg: float = -17.6
    inclination_max_deg: float = 2.4
    beam_spacing: str = "waymo"
    azimuth_steps: int = 2650
    max_range_m: float = 75.0
    min_range_m: float = 0.5
    range_noise_std_m: float = 0.02
    dropout_prob: float = 0.03
    mount_xyz_m: tuple = (1.43, 0.0, 2.18)
    rate_hz: float = 10.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range."""

        def fail(name: str, requirement: str) -> None:
            raise ValueError(f"{name} must be {requirement}, got {getattr(self, name)!r}")

        for name in ("num_beams", "azimuth_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                fail(name, "an integer")
            if value <= 0:
                fail(name, "> 0")
        for name in (
            "inclination_min_deg",
            "inclination_max_deg",
            "max_range_m",
            "min_range_m",
            "range_noise_std_m",
            "dropout_prob",
            "rate_hz",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                fail(name, "a number")
            if not math.isfinite(value):
                fail(name, "finite")
        for name in ("inclination_min_deg", "inclination_max_deg"):
            if not -90.0 < getattr(self, name) < 90.0:
                fail(name, "strictly between -90 and 90 degrees")
        if self.inclination_min_deg >= self.inclination_max_deg:
            raise ValueError(
                f"inclination_min_deg must be < inclination_max_deg, got "
                f"{self.inclination_min_deg!r} >= {self.inclination_max_deg!r}"
            )
        if self.beam_spacing not in _BEAM_SPACINGS:
            fail("beam_spacing", f"one of {_BEAM_SPACINGS}")
        if self.max_range_m <= 0:
            fail("max_range_m", "> 0")
        if self.min_range_m < 0:
            fail("min_range_m", ">= 0")
        if self.min_range_m >= self.max_range_m:
            raise ValueError(
                f"min_range_m must be < max_range_m, got {self.min_range_m!r} >= "
                f"{self.max_range_m!r}"
            )
        if self.range_noise_std_m < 0:
            fail("range_noise_std_m", ">= 0")
        if not 0.0 <= self.dropout_prob < 1.0:
            fail("dropout_prob", "in [0, 1)")
        if self.rate_hz <= 0:
            fail("rate_hz", "> 0")
        try:
            mount = np.asarray(self.mount_xyz_m, dtype=np.float64)
        except (TypeError, ValueError):
            fail("mount_xyz_m", "three finite numbers")
        if mount.shape != (3,) or not np.all(np.isfinite(mount)):
            fail("mount_xyz_m", "three finite numbers")

    def beam_inclinations_rad(self) -> np.ndarray:
        """``(num_beams,)`` float64 beam inclinations, radians, strictly ascending."""
        low = math.radians(self.inclination_min_deg)
        high = math.radians(self.inclination_max_deg)
        n = int(self.num_beams)
        if n == 1:
            return np.array([0.5 * (low + high)])
        u = np.linspace(0.0, 1.0, n)
        if self.beam_spacing == "uniform":
            inclinations = low + (high - low) * u
        else:
            inclinations = _horizon_dense_warp(u, low, high, _WAYMO_WARP)
        inclinations[0], inclinations[-1] = low, high
        return inclinations

    def column_azimuths_rad(self) -> np.ndarray:
        """``(azimuth_steps,)`` float64 column azimuths in ``[-pi, pi)``, radians, ascending."""
        w = int(self.azimuth_steps)
        return -np.pi + 2.0 * np.pi * (np.arange(w) + 0.5) / w


def _horizon_dense_warp(u: np.ndarray, low: float, high: float, k: float) -> np.ndarray:
    """Map uniform ``u`` in [0, 1] to inclinations in [low, high], densest at 0 rad.

    ``theta(u) = horizon + A sinh(k (u - u0))``: the derivative is smallest at ``u0`` where
    the beam crosses the horizon. ``u0`` and ``A`` are chosen so that the ends map to
    ``low`` and ``high``; if the horizon is outside the field of view the densest end is the
    one nearest to it.
    """
    if low >= 0.0:
        return low + (high - low) * np.sinh(k * u) / np.sinh(k)
    if high <= 0.0:
        return high - (high - low) * np.sinh(k * (1.0 - u)) / np.sinh(k)
    # Solve sinh(k (1 - u0)) / sinh(k u0) = high / -low for u0 in (0, 1) (monotone).
    target = high / -low
    lo, hi = 1e-12, 1.0 - 1e-12
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if math.sinh(k * (1.0 - mid)) / math.sinh(k * mid) > target:
            lo = mid
        else:
            hi = mid
    u0 = 0.5 * (lo + hi)
    amplitude = high / math.sinh(k * (1.0 - u0))
    return amplitude * np.sinh(k * (u - u0))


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


# --------------------------------------------------------------------------------------
# Setup: primitive culling and azimuth binning (numpy + a small numba CSR builder).


def _bin_primitives(scene, origin, rotation, azimuths, max_range, exclude_objects):
    """Cull primitives beyond range and bin the rest by the columns they may cover.

    Returns the primitive arrays the kernel consumes (see :func:`_cast_rays`).
    """
    prims = scene.primitives
    box_center = np.asarray(prims.box_center, np.float64).reshape(-1, 3)
    box_size = np.asarray(prims.box_size, np.float64).reshape(-1, 3)
    box_yaw = np.asarray(prims.box_yaw, np.float64).reshape(-1)
    cyl_xy = np.asarray(prims.cyl_center_xy, np.float64).reshape(-1, 2)
    cyl_radius = np.asarray(prims.cyl_radius, np.float64).reshape(-1)
    cyl_z = np.asarray(prims.cyl_z, np.float64).reshape(-1, 2)
    sph_center = np.asarray(prims.sph_center, np.float64).reshape(-1, 3)
    sph_radius = np.asarray(prims.sph_radius, np.float64).reshape(-1)

    num_box, num_cyl, num_sph = box_center.shape[0], cyl_xy.shape[0], sph_center.shape[0]
    cyl_center = np.column_stack((cyl_xy, 0.5 * (cyl_z[:, 0] + cyl_z[:, 1])))
    cyl_half_height = 0.5 * np.abs(cyl_z[:, 1] - cyl_z[:, 0])

    bound_center = np.concatenate((box_center, cyl_center, sph_center))
    bound_radius = np.concatenate(
        (
            0.5 * np.linalg.norm(box_size, axis=1),
            np.hypot(cyl_radius, cyl_half_height),
            sph_radius,
        )
    )
    kind = np.concatenate(
        (
            np.full(num_box, _KIND_BOX, np.int32),
            np.full(num_cyl, _KIND_CYLINDER, np.int32),
            np.full(num_sph, _KIND_SPHERE, np.int32),
        )
    )
    index_in_kind = np.concatenate(
        (np.arange(num_box), np.arange(num_cyl), np.arange(num_sph))
    ).astype(np.int32)
    object_index = np.concatenate(
        (
            np.asarray(prims.box_object).reshape(-1),
            np.asarray(prims.cyl_object).reshape(-1),
            np.asarray(prims.sph_object).reshape(-1),
        )
    ).astype(np.int32)

    relative = bound_center - origin
    distance = np.linalg.norm(relative, axis=1)
    near = distance - bound_radius
    keep = near < max_range
    excluded = np.asarray(list(exclude_objects), dtype=np.int64)
    if excluded.size:
        keep &= ~np.isin(object_index, excluded)
    order = np.flatnonzero(keep)
    order = order[np.argsort(near[order], kind="stable")]

    kind, index_in_kind, object_index = kind[order], index_in_kind[order], object_index[order]
    relative, bound_radius, near = relative[order], bound_radius[order], near[order]

    # Azimuth interval of each bounding sphere in the sensor frame (vehicle axes), where
    # a column's rays span a vertical half-plane.
    relative_sensor = relative @ rotation
    horizontal = np.hypot(relative_sensor[:, 0], relative_sensor[:, 1])
    center_azimuth = np.arctan2(relative_sensor[:, 1], relative_sensor[:, 0])
    full_circle = horizontal <= bound_radius
    half_width = np.arcsin(np.clip(bound_radius / np.maximum(horizontal, 1e-300), 0.0, 1.0))
    num_columns = azimuths.shape[0]
    columns_per_rad = num_columns / (2.0 * np.pi)
    # Column c is at azimuth -pi + (c + 0.5) / columns_per_rad; one column of margin.
    first = (
        np.ceil((center_azimuth - half_width + np.pi) * columns_per_rad - 0.5).astype(np.int64) - 1
    )
    last = (
        np.floor((center_azimuth + half_width + np.pi) * columns_per_rad - 0.5).astype(np.int64) + 1
    )
    full_circle |= (last - first + 1) >= num_columns
    first[full_circle] = 0
    last[full_circle] = num_columns - 1

    column_start, column_items = _build_column_lists(first, last, num_columns)

    box_cos = np.cos(box_yaw)
    box_sin = np.sin(box_yaw)
    box_offset = origin - box_center
    # Sensor origin in each box's frame (rotation by -yaw about z).
    box_local_origin = np.column_stack(
        (
            box_cos * box_offset[:, 0] + box_sin * box_offset[:, 1],
            -box_sin * box_offset[:, 0] + box_cos * box_offset[:, 1],
            box_offset[:, 2],
        )
    )
    cyl_bottom_top = np.column_stack((cyl_z.min(axis=1), cyl_z.max(axis=1)))

    return (
        column_start,
        column_items,
        kind,
        index_in_kind,
        object_index,
        np.ascontiguousarray(near),
        np.ascontiguousarray(relative),
        np.ascontiguousarray(bound_radius**2),
        np.ascontiguousarray(box_local_origin),
        np.ascontiguousarray(box_cos),
        np.ascontiguousarray(box_sin),
        np.ascontiguousarray(0.5 * np.abs(box_size)),
        np.ascontiguousarray(cyl_xy - origin[:2]),
        np.ascontiguousarray(cyl_radius**2),
        np.ascontiguousarray(cyl_bottom_top - origin[2]),
        np.ascontiguousarray(sph_center - origin),
        np.ascontiguousarray(sph_radius**2),
    )


@njit(cache=True)
def _build_column_lists(first, last, num_columns):
    """CSR lists of candidates per column; columns ``first[k]..last[k]`` wrap modulo W.

    Candidates keep their input order (sorted by near distance), so each list is sorted.
    """
    counts = np.zeros(num_columns + 1, np.int64)
    for k in range(first.shape[0]):
        for c in range(first[k], last[k] + 1):
            counts[(c % num_columns) + 1] += 1
    for c in range(num_columns):
        counts[c + 1] += counts[c]
    items = np.empty(counts[num_columns], np.int32)
    fill = counts[:num_columns].copy()
    for k in range(first.shape[0]):
        for c in range(first[k], last[k] + 1):
            column = c % num_columns
            items[fill[column]] = k
            fill[column] += 1
    return counts, items


# --------------------------------------------------------------------------------------
# Setup: the terrain window and its max-height pyramid.


def _terrain_window(scene, origin, max_range):
    """Heightfield arrays for the kernel, with a two-level max-height pyramid.

    The window (in sample indices, possibly beyond the sampled area where heights are
    clamped to the edge) covers the sensor's xy +- ``max_range``. ``block_max`` holds the
    maximum over blocks of ``_TERRAIN_BLOCK_CELLS``^2 cells, ``group_max`` over groups of
    ``_TERRAIN_GROUP_BLOCKS``^2 blocks.
    """
    terrain = scene.terrain
    heights = np.asarray(terrain.heights)
    if heights.dtype != np.float32 or not heights.flags.c_contiguous:
        heights = np.ascontiguousarray(heights, dtype=np.float32)
    x0, y0 = (float(v) for v in np.asarray(terrain.origin_xy, np.float64).reshape(2))
    resolution = float(terrain.resolution_m)
    block, group = _TERRAIN_BLOCK_CELLS, _TERRAIN_GROUP_BLOCKS
    reach = max_range / resolution + 2.0
    gx, gy = (origin[0] - x0) / resolution, (origin[1] - y0) / resolution
    i_lo, j_lo = int(math.floor(gx - reach)), int(math.floor(gy - reach))
    ngx = int(math.ceil((math.ceil(gx + reach) - i_lo) / (block * group)))
    ngy = int(math.ceil((math.ceil(gy + reach) - j_lo) / (block * group)))
    block_max = _build_block_max(heights, i_lo, j_lo, ngx * group, ngy * group, block)
    group_max = block_max.reshape(ngx, group, ngy, group).max(axis=(1, 3))
    return (
        heights,
        x0,
        y0,
        resolution,
        i_lo,
        j_lo,
        block,
        block_max,
        group,
        group_max,
        float(group_max.max()),
    )


@njit(cache=True)
def _build_block_max(heights, i_lo, j_lo, nbx, nby, block):
    """``(nbx, nby)`` max terrain height over each block's ``(block+1)^2`` samples, metres.

    Block ``(bi, bj)`` spans window samples ``[bi*block, bi*block + block]`` in each axis,
    window sample ``(li, lj)`` being heightfield sample ``clamp(i_lo + li, j_lo + lj)``.
    """
    nx, ny = heights.shape
    num_rows = nbx * block + 1
    num_cols = nby * block + 1
    cols = np.empty(num_cols, np.int64)
    for lj in range(num_cols):
        cols[lj] = min(max(j_lo + lj, 0), ny - 1)
    row_block_max = np.empty((num_rows, nby))
    for li in range(num_rows):
        row = heights[min(max(i_lo + li, 0), nx - 1)]
        for bj in range(nby):
            first = bj * block
            m = row[cols[first]]
            for lj in range(first + 1, first + block + 1):
                v = row[cols[lj]]
                if v > m:
                    m = v
            row_block_max[li, bj] = m
    block_max = np.empty((nbx, nby))
    for bi in range(nbx):
        first = bi * block
        for bj in range(nby):
            block_max[bi, bj] = row_block_max[first, bj]
        for li in range(first + 1, first + block + 1):
            for bj in range(nby):
                if row_block_max[li, bj] > block_max[bi, bj]:
                    block_max[bi, bj] = row_block_max[li, bj]
    return block_max


# --------------------------------------------------------------------------------------
# Kernels: per-ray intersection tests. Directions are unit vectors in the world frame,
# positions are relative to the sensor origin; all return the ray parameter (= range,
# metres) of the nearest entry at t > 0, or inf.


@njit(cache=True)
def _slab(origin, direction, half, t_near, t_far):
    """Clip ``[t_near, t_far]`` to the slab ``|origin + t direction| <= half``."""
    if abs(direction) < 1e-15:
        if abs(origin) > half:
            return 1.0, 0.0
        return t_near, t_far
    inverse = 1.0 / direction
    t0 = (-half - origin) * inverse
    t1 = (half - origin) * inverse
    if t0 > t1:
        t0, t1 = t1, t0
    return max(t_near, t0), min(t_far, t1)


@njit(cache=True)
def _ray_box(local_origin, cos_yaw, sin_yaw, half, dx, dy, dz, b):
    """Ray vs box ``b`` (``local_origin``: sensor in the box frame)."""
    local_dx = cos_yaw[b] * dx + sin_yaw[b] * dy
    local_dy = -sin_yaw[b] * dx + cos_yaw[b] * dy
    t_near, t_far = _slab(local_origin[b, 0], local_dx, half[b, 0], -np.inf, np.inf)
    t_near, t_far = _slab(local_origin[b, 1], local_dy, half[b, 1], t_near, t_far)
    t_near, t_far = _slab(local_origin[b, 2], dz, half[b, 2], t_near, t_far)
    if t_near > t_far or t_near <= 0.0:
        return np.inf
    return t_near


@njit(cache=True)
def _ray_cylinder(center_xy, radius2, bottom_top, dx, dy, dz, k):
    """Ray vs vertical cylinder ``k``: side interval intersected with the cap slab."""
    a = dx * dx + dy * dy
    ox = -center_xy[k, 0]
    oy = -center_xy[k, 1]
    c = ox * ox + oy * oy - radius2[k]
    if a < 1e-24:
        if c > 0.0:
            return np.inf
        t_near, t_far = -np.inf, np.inf
    else:
        b = ox * dx + oy * dy
        disc = b * b - a * c
        if disc < 0.0:
            return np.inf
        root = math.sqrt(disc)
        t_near = (-b - root) / a
        t_far = (-b + root) / a
    half = 0.5 * (bottom_top[k, 1] - bottom_top[k, 0])
    mid = 0.5 * (bottom_top[k, 1] + bottom_top[k, 0])
    t_near, t_far = _slab(-mid, dz, half, t_near, t_far)
    if t_near > t_far or t_near <= 0.0:
        return np.inf
    return t_near


@njit(cache=True)
def _ray_sphere(center, radius2, dx, dy, dz, k):
    """Ray vs sphere ``k``; a sensor inside the sphere does not see it."""
    cx, cy, cz = center[k, 0], center[k, 1], center[k, 2]
    c = cx * cx + cy * cy + cz * cz - radius2[k]
    if c <= 0.0:
        return np.inf
    b = cx * dx + cy * dy + cz * dz
    disc = b * b - c
    if b <= 0.0 or disc < 0.0:
        return np.inf
    t = b - math.sqrt(disc)
    if t <= 0.0:
        return np.inf
    return t


@njit(cache=True)
def _first_root_in_cell(heights, ci, cj, i_lo, j_lo, gu, gv, gdx, gdy, oz, dz, ta, tb):
    """First ``t`` in ``[ta, tb]`` where the ray meets the bilinear patch of cell (ci, cj).

    ``(ci, cj)`` are window cell indices, ``(gu, gv)`` the ray origin in window grid units
    and ``(gdx, gdy)`` the direction in grid units per metre of ray. Along the ray the
    bilinear height is quadratic in t, so ``z(t) - h(t)`` is solved in closed form.
    """
    nx, ny = heights.shape
    i0 = min(max(i_lo + ci, 0), nx - 1)
    i1 = min(max(i_lo + ci + 1, 0), nx - 1)
    j0 = min(max(j_lo + cj, 0), ny - 1)
    j1 = min(max(j_lo + cj + 1, 0), ny - 1)
    h00 = np.float64(heights[i0, j0])
    h10 = np.float64(heights[i1, j0])
    h01 = np.float64(heights[i0, j1])
    h11 = np.float64(heights[i1, j1])
    z_a = oz + dz * ta
    z_b = oz + dz * tb
    if min(z_a, z_b) > max(max(h00, h10), max(h01, h11)):
        return np.inf
    ua = gu + gdx * ta - ci
    va = gv + gdy * ta - cj
    slope_u = h10 - h00
    slope_v = h01 - h00
    twist = h11 - h10 - h01 + h00
    # f(s) = z(ta + s) - h(ta + s) = qa s^2 + qb s + qc
    qc = z_a - (h00 + slope_u * ua + slope_v * va + twist * ua * va)
    if qc <= 0.0:
        return ta
    qb = dz - (slope_u * gdx + slope_v * gdy + twist * (ua * gdy + va * gdx))
    qa = -twist * gdx * gdy
    length = tb - ta
    best = np.inf
    if qa == 0.0:
        if qb < 0.0:
            best = -qc / qb
    else:
        disc = qb * qb - 4.0 * qa * qc
        if disc < 0.0:
            return np.inf
        q = -0.5 * (qb + math.copysign(math.sqrt(disc), qb))
        r1 = q / qa
        r2 = qc / q
        if r1 >= 0.0:
            best = r1
        if 0.0 <= r2 < best:
            best = r2
    if best <= length * (1.0 + 1e-12) + 1e-12:
        return ta + min(best, length)
    return np.inf


@njit(cache=True)
def _dda_start(g0, gd, inverse_gd, t_probe, size, lowest, highest):
    """Start a 1D DDA axis: the cell of edge ``size`` at ``t_probe`` (clamped to
    ``[lowest, highest]``), the ray parameter of its exit, the parameter per cell and the
    index step."""
    cell = int(math.floor((g0 + gd * t_probe) / size))
    cell = min(max(cell, lowest), highest)
    if gd > 0.0:
        return cell, ((cell + 1) * size - g0) * inverse_gd, size * inverse_gd, 1
    if gd < 0.0:
        return cell, (cell * size - g0) * inverse_gd, -size * inverse_gd, -1
    return cell, np.inf, np.inf, 0


@njit(cache=True)
def _ray_terrain(
    origin,
    dx,
    dy,
    dz,
    t_end,
    heights,
    x0,
    y0,
    resolution,
    i_lo,
    j_lo,
    block,
    block_max,
    group,
    group_max,
    h_max,
):
    """Nearest terrain hit in ``(0, t_end)`` for the ray from world point ``origin``, or inf.

    A 2D DDA over the groups of the max-height pyramid descends into a group's blocks,
    and a block's cells, only where the ray's z over that span reaches their maximum.
    """
    oz = origin[2]
    t_start = 0.0
    if oz > h_max:
        if dz >= 0.0:
            return np.inf
        t_start = (h_max - oz) / dz  # the ray cannot reach the terrain above its maximum
    if t_start >= t_end:
        return np.inf
    gu = (origin[0] - x0) / resolution - i_lo  # ray origin in window cell units
    gv = (origin[1] - y0) / resolution - j_lo
    gdx = dx / resolution
    gdy = dy / resolution
    inverse_gdx = 1.0 / gdx if gdx != 0.0 else 0.0
    inverse_gdy = 1.0 / gdy if gdy != 0.0 else 0.0
    group_cells = block * group
    ngx, ngy = group_max.shape
    t_probe = t_start + min(1e-7, 0.5 * (t_end - t_start))
    gi, next_i, delta_i, step_i = _dda_start(gu, gdx, inverse_gdx, t_probe, group_cells, 0, ngx - 1)
    gj, next_j, delta_j, step_j = _dda_start(gv, gdy, inverse_gdy, t_probe, group_cells, 0, ngy - 1)
    t = t_start
    while True:
        t_stop = min(min(next_i, next_j), t_end)
        if t_stop >= t and min(oz + dz * t, oz + dz * t_stop) <= group_max[gi, gj]:
            hit = _march_group(
                heights,
                gi,
                gj,
                block,
                group,
                block_max,
                i_lo,
                j_lo,
                gu,
                gv,
                gdx,
                gdy,
                inverse_gdx,
                inverse_gdy,
                oz,
                dz,
                t,
                t_stop,
            )
            if hit < np.inf:
                return hit
        if t_stop >= t_end:
            return np.inf
        if next_i < next_j:
            gi += step_i
            next_i += delta_i
            if gi < 0 or gi >= ngx:
                return np.inf  # left the reachable window (only past max range)
        else:
            gj += step_j
            next_j += delta_j
            if gj < 0 or gj >= ngy:
                return np.inf
        t = max(t, t_stop)


@njit(cache=True)
def _march_group(
    heights,
    gi,
    gj,
    block,
    group,
    block_max,
    i_lo,
    j_lo,
    gu,
    gv,
    gdx,
    gdy,
    inverse_gdx,
    inverse_gdy,
    oz,
    dz,
    ta,
    tb,
):
    """DDA over the blocks of group (gi, gj) between ray parameters ``ta`` and ``tb``."""
    first_i, first_j = gi * group, gj * group
    t_probe = ta + min(1e-7, 0.5 * (tb - ta))
    bi, next_i, delta_i, step_i = _dda_start(
        gu, gdx, inverse_gdx, t_probe, block, first_i, first_i + group - 1
    )
    bj, next_j, delta_j, step_j = _dda_start(
        gv, gdy, inverse_gdy, t_probe, block, first_j, first_j + group - 1
    )
    t = ta
    while True:
        t_stop = min(min(next_i, next_j), tb)
        if t_stop >= t and min(oz + dz * t, oz + dz * t_stop) <= block_max[bi, bj]:
            hit = _march_block(
                heights,
                bi,
                bj,
                block,
                i_lo,
                j_lo,
                gu,
                gv,
                gdx,
                gdy,
                inverse_gdx,
                inverse_gdy,
                oz,
                dz,
                t,
                t_stop,
            )
            if hit < np.inf:
                return hit
        if t_stop >= tb:
            return np.inf
        if next_i < next_j:
            bi += step_i
            next_i += delta_i
            if bi < first_i or bi >= first_i + group:
                return np.inf
        else:
            bj += step_j
            next_j += delta_j
            if bj < first_j or bj >= first_j + group:
                return np.inf
        t = max(t, t_stop)


@njit(cache=True)
def _march_block(
    heights,
    bi,
    bj,
    block,
    i_lo,
    j_lo,
    gu,
    gv,
    gdx,
    gdy,
    inverse_gdx,
    inverse_gdy,
    oz,
    dz,
    ta,
    tb,
):
    """DDA over the cells of block (bi, bj) between ray parameters ``ta`` and ``tb``."""
    first_i, first_j = bi * block, bj * block
    t_probe = ta + min(1e-7, 0.5 * (tb - ta))
    ci, next_i, delta_i, step_i = _dda_start(
        gu, gdx, inverse_gdx, t_probe, 1, first_i, first_i + block - 1
    )
    cj, next_j, delta_j, step_j = _dda_start(
        gv, gdy, inverse_gdy, t_probe, 1, first_j, first_j + block - 1
    )
    t = ta
    while True:
        t_stop = min(min(next_i, next_j), tb)
        if t_stop >= t:
            hit = _first_root_in_cell(
                heights, ci, cj, i_lo, j_lo, gu, gv, gdx, gdy, oz, dz, t, t_stop
            )
            if hit < np.inf:
                return hit
        if t_stop >= tb:
            return np.inf
        if next_i < next_j:
            ci += step_i
            next_i += delta_i
            if ci < first_i or ci >= first_i + block:
                return np.inf
        else:
            cj += step_j
            next_j += delta_j
            if cj < first_j or cj >= first_j + block:
                return np.inf
        t = max(t, t_stop)


@njit(cache=True)
def _cast_rays(
    origin,
    rotation,
    sin_incl,
    cos_incl,
    cos_az,
    sin_az,
    max_range,
    column_start,
    column_items,
    kind,
    index_in_kind,
    object_index,
    near,
    bound_center,
    bound_radius2,
    box_local_origin,
    box_cos,
    box_sin,
    box_half,
    cyl_center_xy,
    cyl_radius2,
    cyl_bottom_top,
    sph_center,
    sph_radius2,
    heights,
    x0,
    y0,
    resolution,
    i_lo,
    j_lo,
    block,
    block_max,
    group,
    group_max,
    h_max,
    out_range,
    out_hit,
):
    """Fill ``out_range`` (metres, inf without a hit) and ``out_hit`` for every ray.

    Primitive positions are relative to the sensor origin (world axes); see
    :func:`_bin_primitives` for the layout.
    """
    num_beams = sin_incl.shape[0]
    num_columns = cos_az.shape[0]
    for c in range(num_columns):
        start, stop = column_start[c], column_start[c + 1]
        for b in range(num_beams):
            vx = cos_incl[b] * cos_az[c]
            vy = cos_incl[b] * sin_az[c]
            vz = sin_incl[b]
            dx = rotation[0, 0] * vx + rotation[0, 1] * vy + rotation[0, 2] * vz
            dy = rotation[1, 0] * vx + rotation[1, 1] * vy + rotation[1, 2] * vz
            dz = rotation[2, 0] * vx + rotation[2, 1] * vy + rotation[2, 2] * vz
            best = max_range
            best_object = NO_HIT
            for item in range(start, stop):
                p = column_items[item]
                if near[p] >= best:
                    break  # lists are sorted by near distance
                px, py, pz = bound_center[p, 0], bound_center[p, 1], bound_center[p, 2]
                along = px * dx + py * dy + pz * dz
                miss2 = px * px + py * py + pz * pz - along * along
                if miss2 > bound_radius2[p] or along * along > bound_radius2[p] and along < 0:
                    continue  # misses the bounding sphere
                k = index_in_kind[p]
                if kind[p] == _KIND_BOX:
                    t = _ray_box(box_local_origin, box_cos, box_sin, box_half, dx, dy, dz, k)
                elif kind[p] == _KIND_CYLINDER:
                    t = _ray_cylinder(cyl_center_xy, cyl_radius2, cyl_bottom_top, dx, dy, dz, k)
                else:
                    t = _ray_sphere(sph_center, sph_radius2, dx, dy, dz, k)
                if t < best:
                    best = t
                    best_object = object_index[p]
            t = _ray_terrain(
                origin,
                dx,
                dy,
                dz,
                best,
                heights,
                x0,
                y0,
                resolution,
                i_lo,
                j_lo,
                block,
                block_max,
                group,
                group_max,
                h_max,
            )
            if t < best:
                best = t
                best_object = TERRAIN_HIT
            out_range[b, c] = best if best_object != NO_HIT else np.inf
            out_hit[b, c] = best_object
