"""Sweep setup: the terrain window the sensor can reach and its max-height pyramid.

Groups of ``_TERRAIN_GROUP_BLOCKS`` x ``_TERRAIN_GROUP_BLOCKS`` blocks of
``_TERRAIN_BLOCK_CELLS`` x ``_TERRAIN_BLOCK_CELLS`` heightfield cells, built per sweep over
the square the sensor can reach. Heights in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Terrain max-height pyramid: block edge in heightfield cells, group edge in blocks.
_TERRAIN_BLOCK_CELLS = 8
_TERRAIN_GROUP_BLOCKS = 8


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
