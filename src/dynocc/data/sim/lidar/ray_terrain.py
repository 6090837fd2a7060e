"""Numba kernels: ray intersection with the bilinear terrain heightfield.

The terrain is marched with a 2D DDA over a two-level max-height pyramid (see
:mod:`dynocc.data.sim.lidar.terrain_pyramid`), descending into a group's blocks, and a
block's cells, only where the ray dips below that span's maximum height. Inside a cell the
bilinear surface along the ray is a quadratic in the ray parameter and is solved in closed
form, so terrain hits lie on the surface to floating-point precision and the first
crossing is never skipped. Ray parameters are ranges in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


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
