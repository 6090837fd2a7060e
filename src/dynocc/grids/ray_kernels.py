"""The compiled (numba) kernels of the SGM's ray tracing: :mod:`dynocc.grids.raytrace` has
the method, the conventions and the public functions.

* :func:`trace_rays_traversal`: one Amanatides & Woo (1987) walk per return, the reference;
* :func:`trace_rays_wedges`: the same map by visibility wedges, over the tables of
  :func:`dynocc.grids.wedge_tables.build_wedge_tables`;
* :func:`trace_border_rays`: the predecessors' border-ray free space;
* :func:`merge_flags`: free / occupied flags to ``Cell`` codes.

Every kernel takes continuous grid coordinates (``u = (half - x) / res`` rows,
``v = (half - y) / res`` columns, the arithmetic of ``GridSpec.cell_of``) and flat
``size * size`` flag arrays. The kernels that call one another live in this one module:
numba's on-disk cache (``cache=True``) notices a change in the calling function's own file
only.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynocc.grids import Cell

_NEVER = 1e300  # finite stand-in for "never crosses this axis"
# Diamond-angle gap (about radians) under which a return counts as collinear with a vertex.
_COLLINEAR_TOLERANCE = 1e-12
_OCCLUDED = np.uint8(Cell.OCCLUDED)
_FREE = np.uint8(Cell.FREE)
_OCCUPIED = np.uint8(Cell.OCCUPIED)
# What a return does in the kernels (their ``role`` array).
SKIP = np.uint8(0)
OCCUPY = np.uint8(1)
FREE_ONLY = np.uint8(2)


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
def merge_flags(free, occupied, size):
    """``(size, size)`` uint8 ``Cell`` codes from flat ``free`` / ``occupied`` flags
    (``size * size`` each): occupied wins over free, the rest is occluded."""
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
def trace_rays_traversal(points, role, half, res, sensor_u, sensor_v, size):
    """Reference SGM: one Amanatides-Woo walk per return; ``(size, size)`` uint8.

    ``points`` (N, >= 2) x, y in metres; grid coordinates as in ``GridSpec.cell_of``.
    ``role`` (N,) uint8: ``OCCUPY`` returns occupy their cell, ``FREE_ONLY`` ones free
    it, ``SKIP`` ones are ignored."""
    free = np.zeros(size * size, np.uint8)
    occupied = np.zeros(size * size, np.uint8)
    for n in range(points.shape[0]):
        if role[n] == SKIP:
            continue
        u = (half - points[n, 0]) / res
        v = (half - points[n, 1]) / res
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        hit = _walk_ray(free, size, sensor_u, sensor_v, u, v)
        if hit >= 0:
            if role[n] == OCCUPY:
                occupied[hit] = 1
            else:
                free[hit] = 1
    return merge_flags(free, occupied, size)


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
def diamond_angles(du, dv):
    """``_diamond_angle`` over flat arrays (the very same arithmetic as the rays get)."""
    out = np.empty(du.shape[0])
    for n in range(du.shape[0]):
        out[n] = _diamond_angle(du[n], dv[n])
    return out


@njit(cache=True)
def _range_max(table, log2, lo, hi):
    """Max of the wedge reaches over ``[lo, hi)`` from the sparse table; -1 when empty."""
    if hi <= lo:
        return -1
    level = log2[hi - lo]
    return max(table[level, lo], table[level, hi - (1 << level)])


@njit(cache=True)
def trace_rays_wedges(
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
    """Wedge-method SGM (:mod:`dynocc.grids.raytrace`); the same result as
    ``trace_rays_traversal``. ``vertex_angle``, ``bucket_start``, ``ranges``, ``manhattan``:
    the sensor's tables, :func:`dynocc.grids.wedge_tables.build_wedge_tables`.

    ``role`` as in ``trace_rays_traversal``; a freeing return's wedge reaches one cell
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
        if role[n] == SKIP:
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
        occupies = role[n] == OCCUPY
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
    return merge_flags(free, occupied[: size * size], size)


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
def trace_border_rays(occupied, size, sensor_u, sensor_v):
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
