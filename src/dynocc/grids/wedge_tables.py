"""Per-sensor tables of the wedge method of the SGM (:mod:`dynocc.grids.raytrace` explains
the method): the grid vertices sorted by their direction from the sensor, and for every cell
the wedges through its interior. They depend on the sensor's position and the grid size only,
so :mod:`dynocc.grids.raytrace` caches them; a few ms to build at 128 x 128 cells.

Grid coordinates as in the kernels: ``u = (half - x) / res`` rows, ``v = (half - y) / res``
columns; directions as diamond angles (:func:`dynocc.grids.ray_kernels.diamond_angles`).
"""

from __future__ import annotations

import numpy as np

from dynocc.grids.ray_kernels import diamond_angles


def build_wedge_tables(sensor_u: float, sensor_v: float, size: int):
    """Per-sensor tables of the wedge method (:mod:`dynocc.grids.raytrace`).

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
    angle[valid] = diamond_angles(du[valid], dv[valid])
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
    centre = diamond_angles(centre_du.ravel(), centre_dv.ravel()).reshape(size, size)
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


__all__ = ["build_wedge_tables"]
