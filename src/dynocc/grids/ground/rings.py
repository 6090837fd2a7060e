"""Ground removal by the predecessors' ring-growing rule (see :func:`segment_ground_rings` and
``docs/method.md``, section "Ground segmentation")."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynocc.grids.ground.points import _as_points


@njit(cache=True)
def _max_abs_xy(points, cap):
    """Largest ``max(|x|, |y|)`` below ``cap`` over the finite points (0 for none)."""
    m = 0.0
    for k in range(points.shape[0]):
        x = abs(points[k, 0])
        y = abs(points[k, 1])
        if x < cap and y < cap and abs(points[k, 2]) < 1e6:
            m = max(m, x, y)
    return m


@njit(cache=True)
def _rings_kernel(points, res, k_max, threshold, ego_ground_z):
    n = 2 * k_max + 1
    num = points.shape[0]
    index = np.full(num, -1, np.int64)
    zmin = np.full((n, n), np.inf)
    zmax = np.full((n, n), -np.inf)
    inv = 1.0 / res
    for k in range(num):
        x = points[k, 0]
        y = points[k, 1]
        z = points[k, 2]
        if not (abs(z) < 1e6 and abs(x) < 1e9 and abs(y) < 1e9):
            continue
        # Square cells centred on the origin: the centre cell (k_max, k_max) holds (0, 0).
        i = k_max - int(math.floor(x * inv + 0.5))
        j = k_max - int(math.floor(y * inv + 0.5))
        if i < 0 or i >= n or j < 0 or j >= n:
            continue
        index[k] = i * n + j
        zmin[i, j] = min(zmin[i, j], z)
        zmax[i, j] = max(zmax[i, j], z)

    ground = np.zeros((n, n), np.bool_)
    height = np.full((n, n), np.nan)  # propagated ground height of every visited cell
    c = k_max
    if (
        zmax[c, c] >= zmin[c, c]
        and zmax[c, c] - zmin[c, c] < threshold
        and zmax[c, c] - ego_ground_z < threshold
    ):
        ground[c, c] = True
        height[c, c] = zmax[c, c]
    else:
        height[c, c] = ego_ground_z
    for ring in range(1, k_max + 1):
        lo = c - ring
        hi = c + ring
        for i in range(lo, hi + 1):
            step = 1 if (i == lo or i == hi) else hi - lo
            for j in range(lo, hi + 1, step):
                h_g = -np.inf
                for ii in range(i - 1, i + 2):
                    for jj in range(j - 1, j + 2):
                        if max(abs(ii - c), abs(jj - c)) == ring - 1:
                            h_g = max(h_g, height[ii, jj])
                if (
                    zmax[i, j] >= zmin[i, j]
                    and zmax[i, j] - zmin[i, j] < threshold
                    and zmax[i, j] - h_g < threshold
                ):
                    ground[i, j] = True
                    height[i, j] = zmax[i, j]
                else:
                    height[i, j] = h_g
    out = np.zeros(num, np.bool_)
    for k in range(num):
        if index[k] >= 0:
            i = index[k] // n
            out[k] = ground[i, index[k] - i * n]
    return out


def segment_ground_rings(
    points: np.ndarray,
    resolution_m: float = 1.0 / 3.0,
    threshold_m: float = 0.12,
    *,
    ego_ground_z_m: float = 0.0,
    max_range_m: float = 120.0,
) -> np.ndarray:
    """Ground flag of every return by the predecessors' ring-growing rule.

    Our reading of it: points are binned into square cells of ``resolution_m`` whose centre
    cell contains the vehicle-frame origin, on a grid large enough for the farthest finite
    point (at most ``max_range_m`` in x or y; points beyond are non-ground). Square rings of
    cells (Chebyshev distance ``k`` from the centre cell) are visited outward. A cell of
    ring ``k`` is ground when ``max z - min z < s`` and ``max z - h_G < s``, ``s =
    threshold_m``, where ``h_G`` is the highest propagated ground height among its (up to
    three) 8-neighbours on ring ``k - 1``. A ground cell propagates its own ``max z``; a
    non-ground or empty cell propagates ``h_G`` unchanged, so the height carries across the
    blind zone around the ego (no returns within about 7 m of a roof sensor) and across
    objects. The centre cell starts from ``ego_ground_z_m`` (0: the vehicle-frame origin is
    on the ground) unless its own returns pass the test. Every return of a ground cell is
    ground, every other return is not.

    Args:
        points: ``(N, 3)`` vehicle-frame returns, metres.
        resolution_m: cell size, metres (Waymo 1/3, KITTI 0.4).
        threshold_m: ``s``, metres (Waymo 0.12, KITTI 0.3).

    Returns:
        ``(N,)`` bool, True for ground returns.
    """
    points = _as_points(points)
    if points.shape[0] == 0:
        return np.zeros(0, np.bool_)
    farthest = _max_abs_xy(points, max_range_m)
    k_max = max(1, int(math.ceil(farthest / resolution_m + 0.5)))
    return _rings_kernel(
        points, float(resolution_m), k_max, float(threshold_m), float(ego_ground_z_m)
    )
