"""Sensor grid map (SGM) by 2D ray tracing, and the ego footprint mask.

Every cell starts ``Cell.OCCLUDED``; for each LiDAR return the 2D segment from the sensor to
the return is traced; the cells it crosses before the return's cell become ``Cell.FREE`` and
the return's cell becomes ``Cell.OCCUPIED``. Occupied wins over free whatever the order of
the returns. Returns outside the grid free the cells up to the grid border and occupy
nothing. Finally the ego footprint cells become ``Cell.EGO``.

Difference from the predecessor's code: it traced one ray to every *border* cell of the grid,
sampling each ray at 0.01 * res steps, and looked up the returns along it, which can skip
cells at corners and costs about 0.65 s a sweep. Here every return counts with its exact
segment.

Conventions (see :mod:`dynocc.grids`): vehicle frame, metres. Internally, continuous grid
coordinates ``u = (half - x) / res`` (row axis) and ``v = (half - y) / res`` (column axis);
a point belongs to cell ``(floor(u), floor(v))``, exactly as ``GridSpec.cell_of`` computes
it, so the OCCUPIED cell of a return is ``spec.cell_of`` of the return, also for returns
exactly on a cell boundary.

Which cells a segment crosses (both methods below give the same SGM):

* the sensor's own cell (by the same floor rule) is the first cell of every segment and is
  FREE as soon as one return lies outside it, even when the sensor sits on the cell's
  boundary and the segment leaves the cell at once;
* otherwise a cell is crossed when the segment passes through its interior before reaching
  the return's cell;
* a segment exactly along a cell boundary, or exactly through a cell corner, is walked with
  the Amanatides-Woo traversal below: along a boundary it stays in the cells the floor rule
  gives for the boundary coordinate; at a corner it steps along the row axis first, so one
  of the two cells beside the corner (which the segment touches at the corner) is FREE.

Two implementations (the compiled kernels are in :mod:`dynocc.grids.ray_kernels`):

* ``traversal`` (:func:`~dynocc.grids.ray_kernels.trace_rays_traversal`): one exact
  Amanatides & Woo (1987) traversal per return, with exactly ``|di| + |dj|`` steps so that
  it always ends in the return's cell. O(cells crossed) per return: about 40 ms for 100k
  returns within 75 m (most of them beyond the grid) on one core of the development
  machine; kept as the reference and for the special cases.
* ``wedges`` (:func:`~dynocc.grids.ray_kernels.trace_rays_wedges`, the default, about 4 ms
  for the same returns): the same result, by visibility wedges. The directions from the
  sensor to the grid vertices (cell corners) split the plane into wedges; all segments
  strictly inside one wedge cross the same cell sequence, and along such a monotone
  4-connected cell path the position of a cell is its Manhattan distance
  ``|i - i0| + |j - j0|`` from the sensor's cell. So each return only raises, for its
  wedge, the largest Manhattan distance of a return cell (returns beyond the grid count as
  infinite); a cell is FREE when some wedge through its interior reaches farther than the
  cell (a range-max query over the wedges, sparse table). Returns collinear with a vertex
  up to 1e-12 (diamond-angle units, about radians: axis-aligned and diagonal rays, rays
  through corners) are walked with the traversal instead. O(1) per return plus
  O(cells + vertices) per grid; the wedge tables (:mod:`dynocc.grids.wedge_tables`) depend
  on the sensor position only and are cached (a few ms to build).

The two agree cell for cell (tested on random and on boundary / corner / axis-aligned
returns); the wedge assignment is exact except for returns within float rounding of the
1e-12 band, which are walked one way or the other.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M, FREE_SPACE_OPTIONS, Cell, GridSpec
from dynocc.grids.ray_kernels import (
    FREE_ONLY,
    OCCUPY,
    SKIP,
    merge_flags,
    trace_border_rays,
    trace_rays_traversal,
    trace_rays_wedges,
)
from dynocc.grids.wedge_tables import build_wedge_tables


def ego_footprint_mask(
    spec: GridSpec,
    x_range_m: tuple[float, float] = EGO_FOOTPRINT_X_M,
    y_range_m: tuple[float, float] = EGO_FOOTPRINT_Y_M,
) -> np.ndarray:
    """``(H, W)`` bool: cells whose centre lies in the ego footprint (closed box).

    ``x_range_m`` / ``y_range_m`` are ``(min, max)`` in the vehicle frame, metres; the
    defaults are the predecessor's footprint (x from -0.8 to 4.371 m, |y| <= 1 m).
    """
    x, y = spec.cell_centers()
    return (x >= x_range_m[0]) & (x <= x_range_m[1]) & (y >= y_range_m[0]) & (y <= y_range_m[1])


def sensor_grid_map(
    points_xy: np.ndarray,
    sensor_xy: np.ndarray,
    spec: GridSpec,
    ego_mask: np.ndarray | None = None,
    *,
    free_points_xy: np.ndarray | None = None,
    method: str = "wedges",
) -> np.ndarray:
    """``(H, W)`` uint8 SGM of ``Cell`` values from the returns ``points_xy``.

    Args:
        points_xy: ``(N, 2)`` x, y of the occupying returns in the vehicle frame, metres:
            the caller has already removed ground returns and returns above 3 m. Each frees
            the cells its ray crosses and occupies its own cell. Returns outside the grid
            free the cells up to the grid border and occupy nothing; non-finite rows are
            ignored.
        free_points_xy: optional ``(M, 2)`` returns, same frame and units, that free the
            cells their rays cross *and their own cell* but occupy nothing: the ground
            returns under ``free_space="all_returns"``. Occupied still wins.
        sensor_xy: ``(2,)`` x, y of the sensor origin in the vehicle frame, metres; must lie
            inside the grid.
        spec: grid geometry.
        ego_mask: optional ``(H, W)`` bool, cells set to ``Cell.EGO`` at the end (they
            override FREE and OCCUPIED), e.g. :func:`ego_footprint_mask`.
        method: ``"wedges"`` (default, fast) or ``"traversal"`` (one Amanatides-Woo walk
            per return, the reference); both give the same map (module docstring).
    """
    points = np.asarray(points_xy, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points_xy must be (N, 2), got {points.shape}")
    sensor_u, sensor_v = _sensor_uv(sensor_xy, spec)
    role = np.full(points.shape[0], OCCUPY)
    if free_points_xy is not None:
        freeing = np.asarray(free_points_xy, dtype=np.float64)
        if freeing.ndim != 2 or freeing.shape[1] != 2:
            raise ValueError(f"free_points_xy must be (M, 2), got {freeing.shape}")
        points = np.concatenate([points, freeing])
        role = np.concatenate([role, np.full(freeing.shape[0], FREE_ONLY)])
    grid = _trace(np.ascontiguousarray(points), role, sensor_u, sensor_v, spec, method)
    return _apply_ego(grid, ego_mask, spec)


def _sensor_uv(sensor_xy, spec: GridSpec) -> tuple[float, float]:
    """Continuous grid coordinates of the sensor: the same arithmetic as
    ``GridSpec.cell_of``, so floor() gives the very same cells."""
    sensor = np.asarray(sensor_xy, dtype=np.float64).reshape(2)
    half, res, size = float(spec.half_extent_m), float(spec.resolution_m), spec.size
    sensor_u = float((half - sensor[0]) / res)
    sensor_v = float((half - sensor[1]) / res)
    if not (0.0 <= sensor_u < size and 0.0 <= sensor_v < size):
        raise ValueError(f"sensor {sensor.tolist()} lies outside the grid")
    return sensor_u, sensor_v


def _trace(points, role, sensor_u, sensor_v, spec: GridSpec, method: str) -> np.ndarray:
    """Run one kernel: ``points`` (N, >= 2) C-contiguous, ``role`` (N,) uint8."""
    half, res, size = float(spec.half_extent_m), float(spec.resolution_m), spec.size
    if method == "wedges":
        tables = _wedge_tables(sensor_u, sensor_v, size)
        return trace_rays_wedges(points, role, half, res, sensor_u, sensor_v, size, *tables)
    if method == "traversal":
        return trace_rays_traversal(points, role, half, res, sensor_u, sensor_v, size)
    raise ValueError(f"unknown method {method!r}: 'wedges' or 'traversal'")


def _apply_ego(grid: np.ndarray, ego_mask, spec: GridSpec) -> np.ndarray:
    if ego_mask is not None:
        ego_mask = np.asarray(ego_mask, dtype=bool)
        if ego_mask.shape != spec.shape:
            raise ValueError(f"ego_mask shape {ego_mask.shape} != grid shape {spec.shape}")
        grid[ego_mask] = Cell.EGO
    return grid


@lru_cache(maxsize=16)
def _wedge_tables(sensor_u: float, sensor_v: float, size: int):
    """:func:`dynocc.grids.wedge_tables.build_wedge_tables`, cached per sensor position (a
    few ms to build)."""
    return build_wedge_tables(sensor_u, sensor_v, size)


def border_ray_grid_map(
    points_xy: np.ndarray,
    sensor_xy: np.ndarray,
    spec: GridSpec,
    ego_mask: np.ndarray | None = None,
) -> np.ndarray:
    """``(H, W)`` uint8 SGM the predecessors' way (``free_space="border_rays"``).

    The returns ``points_xy`` (``(N, 2)``, vehicle frame, metres; non-ground, under the
    height limit) occupy their cells; then one ray from the sensor ``sensor_xy`` to the
    centre of every border cell frees the cells it crosses up to the first occupied cell.
    Everything else stays occluded, then ``ego_mask`` cells become ``Cell.EGO``. The
    predecessor sampled each ray every 0.01 * res and looked the cells up, which can skip a
    cell at a corner; the exact traversal here does not.
    """
    points = np.asarray(points_xy, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points_xy must be (N, 2), got {points.shape}")
    sensor = np.asarray(sensor_xy, dtype=np.float64).reshape(2)
    half, res, size = float(spec.half_extent_m), float(spec.resolution_m), spec.size
    sensor_u = float((half - sensor[0]) / res)
    sensor_v = float((half - sensor[1]) / res)
    if not (0.0 <= sensor_u < size and 0.0 <= sensor_v < size):
        raise ValueError(f"sensor {sensor.tolist()} lies outside the grid")
    rows, cols = spec.cell_of(points[:, 0], points[:, 1])
    inside = (rows >= 0) & (rows < size) & (cols >= 0) & (cols < size)
    occupied = np.zeros(size * size, np.uint8)
    occupied[rows[inside] * size + cols[inside]] = 1
    free = trace_border_rays(occupied, size, sensor_u, sensor_v)
    grid = merge_flags(free, occupied, size)
    if ego_mask is not None:
        grid[np.asarray(ego_mask, dtype=bool)] = Cell.EGO
    return grid


def sensor_grid_map_from_returns(
    points: np.ndarray,
    is_obstacle: np.ndarray,
    is_ground: np.ndarray,
    sensor_xy: np.ndarray,
    spec: GridSpec,
    ego_mask: np.ndarray | None = None,
    *,
    free_space: str = "all_returns",
) -> np.ndarray:
    """``(H, W)`` uint8 SGM from one sweep whose returns are flagged obstacle or ground.

    ``points`` ``(N, >= 2)``: x, y (then anything) in the vehicle frame, metres, finite.
    ``is_obstacle`` / ``is_ground`` ``(N,)`` bool: the non-ground returns under the height
    limit, and the ground returns (a return may be neither, e.g. above the limit: it is
    ignored). ``free_space`` says which returns free space:

    * ``"all_returns"``: every flagged return frees the cells its ray crosses; a ground
      return also frees its own cell; obstacle returns occupy theirs; occupied wins.
    * ``"nonground_returns"``: only the obstacle returns trace rays.
    * ``"border_rays"``: the predecessors' grid, :func:`border_ray_grid_map`.

    The flags select the returns inside the kernel: no copy of the sweep is made.
    """
    if free_space == "border_rays":
        points = np.asarray(points)
        return border_ray_grid_map(points[is_obstacle, :2], sensor_xy, spec, ego_mask)
    if free_space not in FREE_SPACE_OPTIONS:
        raise ValueError(f"unknown free_space {free_space!r}: one of {FREE_SPACE_OPTIONS}")
    points = np.ascontiguousarray(points)
    if points.ndim != 2 or points.shape[1] < 2:
        raise ValueError(f"points must be (N, >= 2), got {points.shape}")
    role = np.asarray(is_obstacle, dtype=np.uint8) * OCCUPY
    if free_space == "all_returns":
        role = np.where(np.asarray(is_ground, bool) & (role == SKIP), FREE_ONLY, role)
    sensor_u, sensor_v = _sensor_uv(sensor_xy, spec)
    grid = _trace(points, role.astype(np.uint8), sensor_u, sensor_v, spec, "wedges")
    return _apply_ego(grid, ego_mask, spec)


__all__ = [
    "FREE_SPACE_OPTIONS",
    "border_ray_grid_map",
    "ego_footprint_mask",
    "sensor_grid_map",
    "sensor_grid_map_from_returns",
]
