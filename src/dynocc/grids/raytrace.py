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

Two implementations:

* ``_trace_rays_traversal``: one exact Amanatides & Woo (1987) traversal per return, with
  exactly ``|di| + |dj|`` steps so that it always ends in the return's cell. O(cells crossed)
  per return: about 40 ms for 100k returns within 75 m (most of them beyond the grid) on
  one core of the development machine; kept as the reference and for the special cases.
* ``_trace_rays_wedges`` (the default, about 4 ms for the same returns): the same result,
  by visibility wedges. The directions from the sensor to the grid vertices (cell corners)
  split the plane into wedges; all segments strictly inside one wedge cross the same cell
  sequence, and along such a monotone 4-connected cell path the position of a cell is its
  Manhattan distance ``|i - i0| + |j - j0|`` from the sensor's cell. So each return only
  raises, for its wedge, the largest Manhattan distance of a return cell (returns beyond
  the grid count as infinite); a cell is FREE when some wedge through its interior reaches
  farther than the cell (a range-max query over the wedges, sparse table). Returns
  collinear with a vertex up to 1e-12 (diamond-angle units, about radians: axis-aligned
  and diagonal rays, rays through corners) are walked with the traversal instead. O(1) per
  return plus O(cells + vertices) per grid; the wedge tables depend on the sensor position
  only and are cached (a few ms to build).

The two agree cell for cell (tested on random and on boundary / corner / axis-aligned
returns); the wedge assignment is exact except for returns within float rounding of the
1e-12 band, which are walked one way or the other.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M, FREE_SPACE_OPTIONS, Cell, GridSpec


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
    role = np.full(points.shape[0], _OCCUPY)
    if free_points_xy is not None:
        freeing = np.asarray(free_points_xy, dtype=np.float64)
        if freeing.ndim != 2 or freeing.shape[1] != 2:
            raise ValueError(f"free_points_xy must be (M, 2), got {freeing.shape}")
        points = np.concatenate([points, freeing])
        role = np.concatenate([role, np.full(freeing.shape[0], _FREE_ONLY)])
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
        return _trace_rays_wedges(points, role, half, res, sensor_u, sensor_v, size, *tables)
    if method == "traversal":
        return _trace_rays_traversal(points, role, half, res, sensor_u, sensor_v, size)
    raise ValueError(f"unknown method {method!r}: 'wedges' or 'traversal'")


def _apply_ego(grid: np.ndarray, ego_mask, spec: GridSpec) -> np.ndarray:
    if ego_mask is not None:
        ego_mask = np.asarray(ego_mask, dtype=bool)
        if ego_mask.shape != spec.shape:
            raise ValueError(f"ego_mask shape {ego_mask.shape} != grid shape {spec.shape}")
        grid[ego_mask] = Cell.EGO
    return grid


_NEVER = 1e300  # finite stand-in for "never crosses this axis"
# Diamond-angle gap (about radians) under which a return counts as collinear with a vertex.
_COLLINEAR_TOLERANCE = 1e-12
_OCCLUDED = np.uint8(Cell.OCCLUDED)
_FREE = np.uint8(Cell.FREE)
_OCCUPIED = np.uint8(Cell.OCCUPIED)
# What a return does in the kernels (their ``role`` array).
_SKIP = np.uint8(0)
_OCCUPY = np.uint8(1)
_FREE_ONLY = np.uint8(2)


# --------------------------------------------------------------------------- traversal


@njit(cache=True, inline="always")
def _traversal_start(i0, j0, sensor_u, sensor_v, du, dv):
    """Start of an Amanatides-Woo walk from the sensor (cell ``(i0, j0)``) along
    ``(du, dv)``: the first cell ``(i, j)`` (the lower neighbour when the sensor sits on a
    boundary and the ray heads down), then per axis the step, the ray parameter of the first
    boundary crossing and the parameter between crossings."""
    i = i0 - 1 if (du < 0.0 and sensor_u == i0) else i0
    j = j0 - 1 if (dv < 0.0 and sensor_v == j0) else j0
    if du > 0.0:
        step_i, t_max_u, t_delta_u = 1, (i + 1 - sensor_u) / du, 1.0 / du
    elif du < 0.0:
        step_i, t_max_u, t_delta_u = -1, (i - sensor_u) / du, -1.0 / du
    else:
        step_i, t_max_u, t_delta_u = 0, _NEVER, _NEVER
    if dv > 0.0:
        step_j, t_max_v, t_delta_v = 1, (j + 1 - sensor_v) / dv, 1.0 / dv
    elif dv < 0.0:
        step_j, t_max_v, t_delta_v = -1, (j - sensor_v) / dv, -1.0 / dv
    else:
        step_j, t_max_v, t_delta_v = 0, _NEVER, _NEVER
    return i, j, step_i, t_max_u, t_delta_u, step_j, t_max_v, t_delta_v


@njit(cache=True)
def _walk_ray(free, size, sensor_u, sensor_v, point_u, point_v):
    """Amanatides-Woo walk from the sensor to one return, setting ``free`` (flat, size**2)
    on the sensor's cell and every cell crossed before the return's cell. Returns the flat
    index of the return's cell, or -1 when the walk leaves the grid first.

    When the sensor lies on a cell boundary and the ray heads to the lower side, the walk
    starts in the cell on that side (the segment's interior never enters the floor-rule
    cell, which is still marked FREE as the sensor's cell). Exactly ``|i1 - i_start|`` row
    steps and ``|j1 - j_start|`` column steps: the walk ends in the return's cell even where
    rounding in ``t_max`` would drift off near a corner. On a tie (``t_max_u == t_max_v``,
    an exact corner) it steps along the row axis first.
    """
    i0 = int(math.floor(sensor_u))
    j0 = int(math.floor(sensor_v))
    du = point_u - sensor_u
    dv = point_v - sensor_v
    # Far returns are pulled in along their ray (same direction, still outside the grid),
    # which keeps the integer cell indices small.
    far = 4.0 * size
    extent = max(abs(du), abs(dv))
    if extent > far:
        du *= far / extent
        dv *= far / extent
        i1 = int(math.floor(sensor_u + du))
        j1 = int(math.floor(sensor_v + dv))
    else:
        i1 = int(math.floor(point_u))
        j1 = int(math.floor(point_v))
    if i1 == i0 and j1 == j0:
        return i0 * size + j0
    free[i0 * size + j0] = 1

    i, j, step_i, t_max_u, t_delta_u, step_j, t_max_v, t_delta_v = _traversal_start(
        i0, j0, sensor_u, sensor_v, du, dv
    )
    if i < 0 or j < 0:
        return -1

    left_i = abs(i1 - i)
    left_j = abs(j1 - j)
    while left_i + left_j > 0:
        free[i * size + j] = 1
        if left_j == 0 or (left_i > 0 and t_max_u <= t_max_v):
            i += step_i
            t_max_u += t_delta_u
            left_i -= 1
            if i < 0 or i >= size:
                return -1
        else:
            j += step_j
            t_max_v += t_delta_v
            left_j -= 1
            if j < 0 or j >= size:
                return -1
    return i * size + j


@njit(cache=True)
def _merge(free, occupied, size):
    grid = np.empty(size * size, np.uint8)
    for c in range(size * size):
        if occupied[c]:
            grid[c] = _OCCUPIED
        elif free[c]:
            grid[c] = _FREE
        else:
            grid[c] = _OCCLUDED
    return grid.reshape(size, size)


@njit(cache=True)
def _trace_rays_traversal(points, role, half, res, sensor_u, sensor_v, size):
    """Reference SGM: one Amanatides-Woo walk per return; ``(size, size)`` uint8.

    ``points`` (N, >= 2) x, y in metres; grid coordinates as in ``GridSpec.cell_of``.
    ``role`` (N,) uint8: ``_OCCUPY`` returns occupy their cell, ``_FREE_ONLY`` ones free
    it, ``_SKIP`` ones are ignored."""
    free = np.zeros(size * size, np.uint8)
    occupied = np.zeros(size * size, np.uint8)
    for n in range(points.shape[0]):
        if role[n] == _SKIP:
            continue
        u = (half - points[n, 0]) / res
        v = (half - points[n, 1]) / res
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        hit = _walk_ray(free, size, sensor_u, sensor_v, u, v)
        if hit >= 0:
            if role[n] == _OCCUPY:
                occupied[hit] = 1
            else:
                free[hit] = 1
    return _merge(free, occupied, size)


# --------------------------------------------------------------------------- wedges


@njit(cache=True)
def _diamond_angle(du, dv):
    """A monotone stand-in for ``atan2(dv, du)`` in ``[0, 4]`` (4 = a full turn), no trig
    and no branch on the quadrant (returns come in random order in the benchmark).

    0 along +u, 1 along +v, 2 along -u, 3 along -v; opposite directions differ by 2. A
    direction just below the +u axis may round to exactly 4.0, which still sorts after
    every other direction, as it should.
    """
    ratio = dv / (abs(du) + abs(dv))
    angle = ratio if du >= 0.0 else 2.0 - ratio
    return angle + 4.0 if angle < 0.0 else angle


@njit(cache=True)
def _diamond_angles(du, dv):
    """``_diamond_angle`` over flat arrays (the very same arithmetic as the rays get)."""
    out = np.empty(du.shape[0])
    for n in range(du.shape[0]):
        out[n] = _diamond_angle(du[n], dv[n])
    return out


def _build_wedge_tables(sensor_u: float, sensor_v: float, size: int):
    """Per-sensor tables of the wedge method (see the module docstring).

    Returns ``vertex_angle`` (V,) sorted diamond angles of the grid vertices (the sensor
    itself excluded when it sits on a vertex); ``bucket_start`` (B + 1,) int32, the first
    sorted vertex at or above each of B equal angle buckets; ``ranges`` (size * size, 4)
    int64, for each cell the wedges through its interior as ``[lo1, hi1) U [lo2, hi2)``
    (wedge ``k`` lies between sorted vertices ``k`` and ``k + 1``, wedge ``V - 1`` wraps
    around), empty for the sensor's cell; ``manhattan`` (size * size,) int64, the
    ``|i - i0| + |j - j0|`` of every cell.
    """
    k, m = np.meshgrid(np.arange(size + 1.0), np.arange(size + 1.0), indexing="ij")
    du = (k - sensor_u).ravel()
    dv = (m - sensor_v).ravel()
    valid = (du != 0.0) | (dv != 0.0)
    angle = np.zeros(du.shape)
    angle[valid] = _diamond_angles(du[valid], dv[valid])
    valid_index = np.flatnonzero(valid)
    order = valid_index[np.argsort(angle[valid_index], kind="stable")]
    n_vertices = order.size
    vertex_angle = np.ascontiguousarray(angle[order])
    rank = np.full(du.shape, -1, np.int64)
    rank[order] = np.arange(n_vertices)

    n_buckets = 4 * n_vertices
    edges = np.arange(n_buckets + 1) * (4.0 / n_buckets)
    bucket_start = np.searchsorted(vertex_angle, edges).astype(np.int32)

    # The corners of every cell, on either side of the direction of its centre: by signed
    # diamond offset in (-2, 2), as a cell without the sensor inside spans at most half a
    # turn, so the wrap at 0 / 4 needs no special case.
    angle = angle.reshape(size + 1, size + 1)
    rank = rank.reshape(size + 1, size + 1)
    valid = valid.reshape(size + 1, size + 1)
    corners = [
        (slice(0, -1), slice(0, -1)),
        (slice(1, None), slice(0, -1)),
        (slice(0, -1), slice(1, None)),
        (slice(1, None), slice(1, None)),
    ]
    corner_angle = np.stack([angle[c] for c in corners])  # (4, size, size)
    corner_rank = np.stack([rank[c] for c in corners])
    corner_valid = np.stack([valid[c] for c in corners])
    ci, cj = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    centre_du, centre_dv = ci - sensor_u, cj - sensor_v
    # (A stand-in direction for the sensor's own cell, whose ranges are never used.)
    at_centre = (centre_du == 0.0) & (centre_dv == 0.0)
    centre_du = np.where(at_centre, 1.0, centre_du)
    centre = _diamond_angles(centre_du.ravel(), centre_dv.ravel()).reshape(size, size)
    offset = (corner_angle - centre + 2.0) % 4.0 - 2.0
    low = np.take_along_axis(
        corner_rank, np.argmin(np.where(corner_valid, offset, np.inf), axis=0)[None], 0
    )[0]
    high = np.take_along_axis(
        corner_rank, np.argmax(np.where(corner_valid, offset, -np.inf), axis=0)[None], 0
    )[0]
    wraps = low > high  # the wedges wrap around past the last sorted vertex
    ranges = np.stack(
        [low, np.where(wraps, n_vertices, high), np.zeros_like(low), np.where(wraps, high, 0)],
        axis=-1,
    ).reshape(size * size, 4)

    i0, j0 = int(np.floor(sensor_u)), int(np.floor(sensor_v))
    ii, jj = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    manhattan = (np.abs(ii - i0) + np.abs(jj - j0)).ravel().astype(np.int64)
    ranges[i0 * size + j0] = 0  # the sensor's cell has its own flag
    return vertex_angle, bucket_start, np.ascontiguousarray(ranges, np.int64), manhattan


@lru_cache(maxsize=16)
def _wedge_tables(sensor_u: float, sensor_v: float, size: int):
    """``_build_wedge_tables``, cached per sensor position (a few ms to build)."""
    return _build_wedge_tables(sensor_u, sensor_v, size)


@njit(cache=True)
def _range_max(table, log2, lo, hi):
    """Max of the wedge reaches over ``[lo, hi)`` from the sparse table; -1 when empty."""
    if hi <= lo:
        return -1
    level = log2[hi - lo]
    return max(table[level, lo], table[level, hi - (1 << level)])


@njit(cache=True)
def _trace_rays_wedges(
    points,
    role,
    half,
    res,
    sensor_u,
    sensor_v,
    size,
    vertex_angle,
    bucket_start,
    ranges,
    manhattan,
):
    """Wedge-method SGM (module docstring); same result as ``_trace_rays_traversal``.

    ``role`` as in ``_trace_rays_traversal``; a freeing return's wedge reaches one cell
    farther than the return's Manhattan distance, so that its own cell is freed."""
    n_vertices = vertex_angle.shape[0]
    n_buckets = bucket_start.shape[0] - 1
    bucket_scale = n_buckets / 4.0
    i0 = int(math.floor(sensor_u))
    j0 = int(math.floor(sensor_v))
    beyond = 4 * size  # reach of a return outside the grid: more than any Manhattan distance

    # Sparse table for range-max queries over the wedges; level 0, the "reach" of every
    # wedge, is the Manhattan distance of its farthest return cell (-1: no return).
    levels = 1
    while (1 << levels) <= n_vertices:
        levels += 1
    table = np.empty((levels, n_vertices), np.int64)
    for k in range(n_vertices):  # (loops, not np.full / slice assignment: faster to compile)
        table[0, k] = -1
    free = np.zeros(size * size, np.uint8)  # cells freed by returns walked one by one
    occupied = np.zeros(size * size + 1, np.uint8)  # the last slot takes returns off the grid
    sensor_cell_free = False
    for n in range(points.shape[0]):
        if role[n] == _SKIP:
            continue
        u = (half - points[n, 0]) / res  # the arithmetic of GridSpec.cell_of
        v = (half - points[n, 1]) / res
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        # Select rather than branch (returns in random order would defeat the predictor);
        # the float floors are clamped before the int conversion, far returns would overflow.
        row = min(max(np.floor(u), -1.0), float(size))
        column = min(max(np.floor(v), -1.0), float(size))
        inside = (row >= 0.0) & (row < size) & (column >= 0.0) & (column < size)
        occupies = role[n] == _OCCUPY
        i1 = int(row)
        j1 = int(column)
        occupied[i1 * size + j1 if inside and occupies else size * size] = 1
        distance = abs(i1 - i0) + abs(j1 - j0) if inside else beyond
        if distance == 0:
            # A return in the sensor's own cell frees it only if it is a freeing return.
            sensor_cell_free = sensor_cell_free or not occupies
            continue
        sensor_cell_free = True
        reach = distance if occupies or not inside else distance + 1
        angle = _diamond_angle(u - sensor_u, v - sensor_v)
        k = bucket_start[min(int(angle * bucket_scale), n_buckets - 1)]
        while k > 0 and vertex_angle[k - 1] >= angle:
            k -= 1
        while k < n_vertices and vertex_angle[k] < angle:
            k += 1
        # Now vertex_angle[k - 1] < angle <= vertex_angle[k] (cyclically). A return
        # collinear with a vertex, up to rounding, is walked on its own.
        above = vertex_angle[k] if k < n_vertices else vertex_angle[0] + 4.0
        below = vertex_angle[k - 1] if k > 0 else vertex_angle[n_vertices - 1] - 4.0
        if above - angle <= _COLLINEAR_TOLERANCE or angle - below <= _COLLINEAR_TOLERANCE:
            hit = _walk_ray(free, size, sensor_u, sensor_v, u, v)
            if hit >= 0 and not occupies:
                free[hit] = 1
            continue
        wedge = k - 1 if k > 0 else n_vertices - 1
        table[0, wedge] = max(table[0, wedge], reach)

    for level in range(1, levels):
        stride = 1 << (level - 1)
        for k in range(n_vertices - (1 << level) + 1):
            table[level, k] = max(table[level - 1, k], table[level - 1, k + stride])
    log2 = np.zeros(n_vertices + 1, np.int64)
    for length in range(2, n_vertices + 1):
        log2[length] = log2[length // 2] + 1

    if sensor_cell_free:
        free[i0 * size + j0] = 1
    for c in range(size * size):
        if free[c]:
            continue
        m = manhattan[c]
        if (
            _range_max(table, log2, ranges[c, 0], ranges[c, 1]) > m
            or _range_max(table, log2, ranges[c, 2], ranges[c, 3]) > m
        ):
            free[c] = 1
    return _merge(free, occupied[: size * size], size)


# --------------------------------------------------------------------------- border rays


@njit(cache=True)
def _walk_until_occupied(free, occupied, size, sensor_u, sensor_v, target_u, target_v):
    """Amanatides-Woo walk from the sensor to an in-grid target point, setting ``free``
    (flat) on every cell after the sensor's until the first ``occupied`` cell (excluded)
    or the target's cell (included). Same stepping and tie rule as ``_walk_ray``."""
    i0 = int(math.floor(sensor_u))
    j0 = int(math.floor(sensor_v))
    i1 = int(math.floor(target_u))
    j1 = int(math.floor(target_v))
    du = target_u - sensor_u
    dv = target_v - sensor_v
    i, j, step_i, t_max_u, t_delta_u, step_j, t_max_v, t_delta_v = _traversal_start(
        i0, j0, sensor_u, sensor_v, du, dv
    )
    if i < 0 or j < 0 or occupied[i * size + j]:
        return
    free[i * size + j] = 1  # (the sensor's cell, or the one beside it the ray starts in)
    left_i = abs(i1 - i)
    left_j = abs(j1 - j)
    while left_i + left_j > 0:
        if left_j == 0 or (left_i > 0 and t_max_u <= t_max_v):
            i += step_i
            t_max_u += t_delta_u
            left_i -= 1
        else:
            j += step_j
            t_max_v += t_delta_v
            left_j -= 1
        if i < 0 or i >= size or j < 0 or j >= size or occupied[i * size + j]:
            return
        free[i * size + j] = 1


@njit(cache=True)
def _trace_border_rays(occupied, size, sensor_u, sensor_v):
    """Free flags (flat) of the border-ray SGM: one ray from the sensor to the centre of
    every border cell, free up to the first occupied cell (a return in the sensor's own
    cell blocks nothing: the rays start there)."""
    free = np.zeros(size * size, np.uint8)
    i0 = int(math.floor(sensor_u))
    j0 = int(math.floor(sensor_v))
    free[i0 * size + j0] = 1
    for k in range(size):
        for i, j in ((0, k), (size - 1, k), (k, 0), (k, size - 1)):
            _walk_until_occupied(free, occupied, size, sensor_u, sensor_v, i + 0.5, j + 0.5)
    return free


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
    free = _trace_border_rays(occupied, size, sensor_u, sensor_v)
    grid = _merge(free, occupied, size)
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
    role = np.asarray(is_obstacle, dtype=np.uint8) * _OCCUPY
    if free_space == "all_returns":
        role = np.where(np.asarray(is_ground, bool) & (role == _SKIP), _FREE_ONLY, role)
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
