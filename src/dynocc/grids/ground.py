"""Ground removal for LiDAR sweeps: an MRF segmentation and the predecessors' ring-growing rule.

All functions take ``points``: ``(N, 3)`` float32 returns (other dtypes are converted) in
the vehicle frame (x forward, y left, z up, metres; origin on the ground below the mid rear
axle, though the MRF method does not rely on that) and return per-point ``(N,)`` bool
arrays. Non-finite points are never ground and never kept; they do not disturb the
estimate for the others.

Both methods bin points into square cells in the grid convention of :mod:`dynocc.grids`
(``row = floor((half - x) / cell)``, ``column = floor((half - y) / cell)``) but on their own
grids (cell size and extent are parameters here, not the occupancy grid's).

MRF method (:func:`segment_ground_mrf`), in the spirit of Postica et al. (IROS 2016)
-------------------------------------------------------------------------------------
1. Inner grid: ``cell_m`` cells over ``|x|, |y| < roi_half_extent_m`` (default 0.4 m cells,
   +-25.6 m: the 42.7 m occupancy grid plus a 4.3 m margin). Per cell: its low height (the
   second lowest z of its returns, so that a single spurious low return does not count;
   the only one if it has one), its highest z and its number of returns. "Flat" cells
   spread (highest - low) less than ``flat_spread_m``; the others are "tall".
2. Seeds: a slope-limited lower envelope, the largest surface that rises at most
   ``max_slope`` per metre and stays below every cell's low height (two chamfer passes),
   clips whatever stands above its surroundings (car roofs, bus sides). The height fed to
   it is the second lowest low height of the cell's 3 x 3 neighbourhood, so that one cell
   with spurious low returns (multipath) cannot drag it down. Flat cells whose low height
   lies less than ``seed_height_m`` above the envelope (and not more than
   ``outlier_depth_m`` below it) seed the ground set.
3. Ground surface: at every occupied cell, a least-squares plane through the low heights
   of the ground cells in a square window around it, slopes ridge-regularised (window sums
   from integral images, so the cost does not depend on the window). The smallest of
   ``fit_radii_m`` with at least ``fit_min_cells`` ground cells is used; where even the
   largest has too few, the envelope stands in.
4. MRF over the occupied cells, labels ground / non-ground. Unary: with ``d`` the height of
   the cell's low height above the surface, ``clip((d - tau) / unary_sigma_m, -3, 3)``
   for "ground" and 0 for "non-ground"; ``tau = unary_tau_m`` for flat cells and the
   smaller ``unary_tau_tall_m`` for tall ones (a low bottom under something tall is more
   likely a car's sill than ground). Pairwise: Potts between 8-neighbours weighted
   ``pairwise_weight / (1 + ((d_i - d_j) / pairwise_sigma_m)^2)`` (diagonals / sqrt 2):
   neighbours at similar heights above the surface agree, a step between them (road to
   car) is cheap to cut. Solved by ICM (``icm_sweeps`` raster sweeps in alternating
   directions from the unary minimum). Steps 3-4 run ``iterations`` times, then the surface
   is refitted on the final ground cells. Ground cells more than ``outlier_depth_m`` below
   the surface stay ground but are no ground samples.
5. Points: a return is ground when it lies less than a tolerance above its cell's plane
   (evaluated at the return's x, y): ``ground_tolerance_m`` in flat ground cells (curb
   faces, sidewalk edges, bumps), ``tall_cell_tolerance_m`` in tall ground cells (the
   ground beside a pedestrian or a wall; the bases of objects there are nearly
   indistinguishable from it), ``nonground_tolerance_m`` in non-ground cells. Returns below
   the surface are ground.

Outer region: the same pipeline runs on an outer grid of ``outer_cell_factor`` x
``outer_cell_factor`` inner cells (1.6 m by default) reaching at least ``max_range_m`` in
x and y, aligned with the inner grid. Its statistics over the inner region are aggregated
from the inner cells (its surface is continuous with the inner one) and it labels only the
returns outside the inner grid. Returns farther than the outer grid are non-ground.

Cost: one pass over the points to bin them, one to label them; everything else is per cell.

Ring method (:func:`segment_ground_rings`): see its docstring.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_UNARY_CLIP = 3.0


# --------------------------------------------------------------------------- binning


@njit(cache=True)
def _bin_points(points, inner_cell, inner_n, factor, outer_n):
    """Bin the finite points into the inner grid, and the others into the outer grid.

    The outer grid has cells of ``factor`` inner cells, is centred like the inner grid and
    aligned with it (``inner_n`` is a multiple of ``factor``), so its statistics over the
    inner region are aggregated from the inner cells instead of binning those points twice.

    Returns ``(index, inner_stats, outer_stats)``: per point a cell of the concatenated
    grids (inner flat cell, or ``inner_n**2`` + outer flat cell; -1 outside both), and per
    grid flat ``(n * n,)`` arrays ``(low, zmax, count)``, ``low`` the second lowest z of
    the cell's returns (the lowest when it has one).
    """
    num = points.shape[0]
    num_inner = inner_n * inner_n
    num_outer = outer_n * outer_n
    index = np.empty(num, np.int32)
    in_inv = 1.0 / inner_cell
    in_half = 0.5 * inner_n * inner_cell
    out_inv = 1.0 / (inner_cell * factor)
    out_half = 0.5 * outer_n * inner_cell * factor
    for k in range(num):
        x = points[k, 0]
        y = points[k, 1]
        c = -1
        fi = (in_half - x) * in_inv
        fj = (in_half - y) * in_inv
        # NaN fails every comparison, so non-finite points stay unbinned.
        if fi >= 0.0 and fi < inner_n and fj >= 0.0 and fj < inner_n:
            c = int(fi) * inner_n + int(fj)
        else:
            fi = (out_half - x) * out_inv
            fj = (out_half - y) * out_inv
            if fi >= 0.0 and fi < outer_n and fj >= 0.0 and fj < outer_n:
                c = num_inner + int(fi) * outer_n + int(fj)
        if not abs(points[k, 2]) < 1e6:
            c = -1
        index[k] = c
    zmin = np.full(num_inner + num_outer, np.inf, np.float32)
    zmin2 = np.full(num_inner + num_outer, np.inf, np.float32)  # second lowest
    zmax = np.full(num_inner + num_outer, -np.inf, np.float32)
    count = np.zeros(num_inner + num_outer, np.int32)
    for k in range(num):
        c = index[k]
        if c >= 0:
            z = points[k, 2]
            count[c] += 1
            zmin2[c] = min(zmin2[c], max(zmin[c], z))
            zmin[c] = min(zmin[c], z)
            zmax[c] = max(zmax[c], z)
    offset = (outer_n - inner_n // factor) // 2
    for i in range(inner_n):
        for j in range(inner_n):
            c = i * inner_n + j
            if count[c] > 0:
                d = num_inner + (offset + i // factor) * outer_n + offset + j // factor
                count[d] += count[c]
                zmin2[d] = min(zmin2[d], zmin2[c], max(zmin[d], zmin[c]))
                zmin[d] = min(zmin[d], zmin[c])
                zmax[d] = max(zmax[d], zmax[c])
    # A cell's low height: its second lowest return, so one spurious low return per cell
    # does not count; the only return of a cell that has one.
    for c in range(num_inner + num_outer):
        if count[c] >= 2:
            zmin[c] = zmin2[c]
    inner = (zmin[:num_inner], zmax[:num_inner], count[:num_inner])
    outer = (zmin[num_inner:], zmax[num_inner:], count[num_inner:])
    return index, inner, outer


# --------------------------------------------------------------------------- surface


@njit(cache=True)
def _lower_envelope(heights, n, rise_per_cell):
    """Largest surface <= ``heights`` (flat ``n x n``) rising at most ``rise_per_cell`` per cell,
    by a forward and a backward chamfer pass over 8-neighbours."""
    env = heights.copy()
    diag = rise_per_cell * math.sqrt(2.0)
    for i in range(n):
        row = i * n
        if i > 0:
            # Terms from the previous row first (independent across j), then the row's chain.
            for j in range(n):
                v = min(env[row + j], env[row - n + j] + rise_per_cell)
                if j > 0:
                    v = min(v, env[row - n + j - 1] + diag)
                if j < n - 1:
                    v = min(v, env[row - n + j + 1] + diag)
                env[row + j] = v
        carry = env[row]
        for j in range(1, n):
            carry = min(env[row + j], carry + rise_per_cell)
            env[row + j] = carry
    for i in range(n - 1, -1, -1):
        row = i * n
        if i < n - 1:
            for j in range(n):
                v = min(env[row + j], env[row + n + j] + rise_per_cell)
                if j > 0:
                    v = min(v, env[row + n + j - 1] + diag)
                if j < n - 1:
                    v = min(v, env[row + n + j + 1] + diag)
                env[row + j] = v
        carry = env[row + n - 1]
        for j in range(n - 2, -1, -1):
            carry = min(env[row + j], carry + rise_per_cell)
            env[row + j] = carry
    return env


@njit(cache=True)
def _fit_planes(support, height, n, cells, fallback, radii, min_cells, ridge, sat, g, a, b):
    """Planes ``g + a * di + b * dj`` (di, dj: offsets in cells from the cell centre) at the
    flat cell indices ``cells``, least-squares through ``height`` of the ``support`` cells in the
    smallest square window of half size in ``radii`` holding ``min_cells`` of them; slope
    terms ridge-regularised by ``ridge``. Where no window qualifies: ``fallback``, slope 0.
    ``sat`` is scratch space of ``(n + 1)^2 * 9`` floats."""
    m = n + 1
    # Integral images, interleaved per cell: w, w*u, w*v, w*h, w*u^2, w*u*v, w*v^2, w*u*h, w*v*h;
    # each row adds its running sums to the row above.
    sat[: m * 9] = 0.0
    for i in range(1, m):
        sat[i * m * 9 : i * m * 9 + 9] = 0.0
    for i in range(n):
        r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = r8 = 0.0
        u = float(i)
        for j in range(n):
            c = i * n + j
            if support[c]:
                v = float(j)
                h = height[c]
                r0 += 1.0
                r1 += u
                r2 += v
                r3 += h
                r4 += u * u
                r5 += u * v
                r6 += v * v
                r7 += u * h
                r8 += v * h
            base = ((i + 1) * m + (j + 1)) * 9
            up = base - m * 9
            sat[base + 0] = sat[up + 0] + r0
            sat[base + 1] = sat[up + 1] + r1
            sat[base + 2] = sat[up + 2] + r2
            sat[base + 3] = sat[up + 3] + r3
            sat[base + 4] = sat[up + 4] + r4
            sat[base + 5] = sat[up + 5] + r5
            sat[base + 6] = sat[up + 6] + r6
            sat[base + 7] = sat[up + 7] + r7
            sat[base + 8] = sat[up + 8] + r8
    s = np.zeros(9)
    for c in cells:
        i = c // n
        j = c - i * n
        g[c] = fallback[c]
        a[c] = 0.0
        b[c] = 0.0
        for r in radii:
            i0 = max(i - r, 0)
            i1 = min(i + r + 1, n)
            j0 = max(j - r, 0)
            j1 = min(j + r + 1, n)
            p11 = (i1 * m + j1) * 9
            p01 = (i0 * m + j1) * 9
            p10 = (i1 * m + j0) * 9
            p00 = (i0 * m + j0) * 9
            sw = sat[p11] - sat[p01] - sat[p10] + sat[p00]
            if sw < min_cells:
                continue
            for q in range(1, 9):
                s[q] = sat[p11 + q] - sat[p01 + q] - sat[p10 + q] + sat[p00 + q]
            # Moments about the cell (i, j).
            fi = float(i)
            fj = float(j)
            su = s[1] - fi * sw
            sv = s[2] - fj * sw
            sh = s[3]
            suu = s[4] - 2.0 * fi * s[1] + fi * fi * sw + ridge
            suv = s[5] - fi * s[2] - fj * s[1] + fi * fj * sw
            svv = s[6] - 2.0 * fj * s[2] + fj * fj * sw + ridge
            suh = s[7] - fi * sh
            svh = s[8] - fj * sh
            # 3x3 symmetric positive definite normal equations, by cofactors.
            c00 = suu * svv - suv * suv
            c01 = sv * suv - su * svv
            c02 = su * suv - sv * suu
            det = sw * c00 + su * c01 + sv * c02
            if det <= 1e-9:
                continue
            c11 = sw * svv - sv * sv
            c12 = su * sv - sw * suv
            c22 = sw * suu - su * su
            g[c] = (c00 * sh + c01 * suh + c02 * svh) / det
            a[c] = (c01 * sh + c11 * suh + c12 * svh) / det
            b[c] = (c02 * sh + c12 * suh + c22 * svh) / det
            break


# --------------------------------------------------------------------------- MRF


@njit(cache=True)
def _icm(cells, position, n, unary, height_above, labels, weight, sigma_m, sweeps):
    """ICM over the occupied flat cells ``cells`` (8-connected); ``labels`` (1 = ground) in place.

    Energy: ``unary`` summed over ground cells plus, for each pair of occupied neighbours with
    different labels, ``weight / (1 + ((h_i - h_j) / sigma)^2)`` (diagonal pairs / sqrt 2),
    ``h`` the height of the cell's low height above the ground surface.
    ``position[c]`` is the index of flat cell ``c`` in ``cells`` (-1 when empty).
    """
    m = cells.shape[0]
    neighbour = np.full((m, 8), -1, np.int64)
    w = np.zeros((m, 8))
    di = (-1, -1, -1, 0, 0, 1, 1, 1)
    dj = (-1, 0, 1, -1, 1, -1, 0, 1)
    inv_sqrt2 = 1.0 / math.sqrt(2.0)
    for p in range(m):
        c = cells[p]
        i = c // n
        j = c - i * n
        for k in range(8):
            ii = i + di[k]
            jj = j + dj[k]
            if ii < 0 or ii >= n or jj < 0 or jj >= n:
                continue
            q = position[ii * n + jj]
            if q < 0:
                continue
            t = (height_above[p] - height_above[q]) / sigma_m
            neighbour[p, k] = q
            w[p, k] = (
                weight
                / (1.0 + t * t)
                * (inv_sqrt2 if (k == 0 or k == 2 or k == 5 or k == 7) else 1.0)
            )
    for sweep in range(sweeps):
        changed = 0
        for step in range(m):
            p = step if sweep % 2 == 0 else m - 1 - step
            # Cost of "ground" minus cost of "non-ground": a ground neighbour charges w to
            # "non-ground", a non-ground neighbour charges w to "ground".
            delta = unary[p]
            for k in range(8):
                q = neighbour[p, k]
                if q >= 0:
                    delta += -w[p, k] if labels[q] == 1 else w[p, k]
            new = 1 if delta < 0.0 else 0
            if new != labels[p]:
                labels[p] = new
                changed += 1
        if changed == 0:
            break


@njit(cache=True)
def _second_lowest_around(low, count, n, cells):
    """Per occupied cell (``cells``: flat indices), the second lowest ``low`` height among the
    occupied cells of its 3 x 3 neighbourhood (its own when it is alone); +inf for empty
    cells. A single cell pulled down by a spurious low return cannot pull the envelope."""
    out = np.full(n * n, np.inf)
    for c in cells:
        i = c // n
        j = c - i * n
        lowest = np.inf
        second = np.inf
        for ii in range(max(i - 1, 0), min(i + 2, n)):
            for jj in range(max(j - 1, 0), min(j + 2, n)):
                q = ii * n + jj
                if count[q] == 0:
                    continue
                z = low[q]
                if z < lowest:
                    second = lowest
                    lowest = z
                elif z < second:
                    second = z
        out[c] = second if second < np.inf else lowest
    return out


@njit(cache=True)
def _mrf_on_grid(
    low, zmax, count, n, cell_m,
    max_slope, seed_height, flat_spread, outlier_depth, radii, fit_min_cells, ridge,
    tau, tau_tall, sigma, pair_weight, pair_sigma, icm_sweeps, iterations,
):  # fmt: skip
    """The MRF pipeline on one grid of per-cell statistics (flat ``n * n`` arrays: low
    height, highest z, count; see :func:`_bin_points`).

    Returns flat per-cell ``(label, flat, g, a, b)``: label 1 for ground cells, flat True
    for cells spreading less than ``flat_spread``, and the ground plane of every occupied
    cell (see :func:`_fit_planes`).
    """
    num_cells = n * n
    position = np.full(num_cells, -1, np.int64)
    m = 0
    for c in range(num_cells):
        if count[c] > 0:
            position[c] = m
            m += 1
    cells = np.empty(m, np.int64)
    for c in range(num_cells):
        if position[c] >= 0:
            cells[position[c]] = c

    envelope = _lower_envelope(_second_lowest_around(low, count, n, cells), n, max_slope * cell_m)
    support = np.zeros(num_cells, np.bool_)
    flat = np.zeros(num_cells, np.bool_)
    for c in cells:
        flat[c] = zmax[c] - low[c] < flat_spread
        above = low[c] - envelope[c]
        support[c] = flat[c] and above < seed_height and above > -outlier_depth

    g = np.zeros(num_cells)
    a = np.zeros(num_cells)
    b = np.zeros(num_cells)
    unary = np.zeros(m)
    height_above = np.zeros(m)
    labels = np.zeros(m, np.uint8)
    sat = np.empty((n + 1) * (n + 1) * 9)
    for _ in range(max(1, iterations)):
        _fit_planes(support, low, n, cells, envelope, radii, fit_min_cells, ridge, sat, g, a, b)
        for p in range(m):
            c = cells[p]
            d = low[c] - g[c]
            height_above[p] = d
            u = (d - (tau if flat[c] else tau_tall)) / sigma
            unary[p] = min(max(u, -_UNARY_CLIP), _UNARY_CLIP)
            labels[p] = 1 if unary[p] < 0.0 else 0
        _icm(cells, position, n, unary, height_above, labels, pair_weight, pair_sigma, icm_sweeps)
        # Cells far below the surface are ground (nothing stands below it) but their low
        # return is no ground sample: keep them out of the fit.
        for p in range(m):
            support[cells[p]] = labels[p] == 1 and height_above[p] > -outlier_depth
    _fit_planes(support, low, n, cells, envelope, radii, fit_min_cells, ridge, sat, g, a, b)
    label = np.zeros(num_cells, np.uint8)
    for p in range(m):
        label[cells[p]] = labels[p]
    return label, flat, g, a, b


@njit(cache=True)
def _cell_planes(label, flat, g, a, b, n, cell_m, tol_flat, tol_tall, tol_other, out):
    """Write per-cell rows ``(A, B, C, tolerance)`` of the plane ``z = A + B x + C y`` in
    vehicle-frame metres (from the cell-offset form of :func:`_fit_planes`) into ``out``."""
    centre = 0.5 * n - 0.5  # half / cell - 0.5
    inv = 1.0 / cell_m
    for c in range(n * n):
        i = c // n
        j = c - i * n
        out[c, 0] = g[c] + a[c] * (centre - i) + b[c] * (centre - j)
        out[c, 1] = -a[c] * inv
        out[c, 2] = -b[c] * inv
        if label[c] == 1:
            out[c, 3] = tol_flat if flat[c] else tol_tall
        else:
            out[c, 3] = tol_other


@njit(cache=True)
def _label_points(points, index, planes):
    """Ground flag of each binned point: its height above its cell's plane is below the
    cell's tolerance."""
    out = np.zeros(points.shape[0], np.bool_)
    for k in range(points.shape[0]):
        c = index[k]
        if c >= 0:
            plane = points[k, 2] - (
                planes[c, 0] + planes[c, 1] * points[k, 0] + planes[c, 2] * points[k, 1]
            )
            out[k] = plane < planes[c, 3]
    return out


@njit(cache=True)
def _segment_mrf(
    points, inner_cell, inner_n, factor, outer_n,
    max_slope, seed_height, flat_spread, outlier_depth, radii_m, fit_min_cells,
    tau, tau_tall, sigma, pair_weight, pair_sigma, icm_sweeps, iterations,
    tol_flat, tol_tall, tol_other,
):  # fmt: skip
    index, inner_stats, outer_stats = _bin_points(points, inner_cell, inner_n, factor, outer_n)
    planes = np.empty((inner_n * inner_n + outer_n * outer_n, 4))
    for level in range(2):
        cell_m, n = (inner_cell, inner_n) if level == 0 else (inner_cell * factor, outer_n)
        low, zmax, count = inner_stats if level == 0 else outer_stats
        radii = np.empty(len(radii_m), np.int64)
        for r in range(len(radii_m)):
            radii[r] = max(1, int(round(radii_m[r] / cell_m)))
        label, flat, g, a, b = _mrf_on_grid(
            low, zmax, count, n, cell_m, max_slope, seed_height, flat_spread, outlier_depth, np.unique(radii),
            fit_min_cells, 0.5, tau, tau_tall, sigma, pair_weight, pair_sigma, icm_sweeps, iterations,
        )  # fmt: skip
        first = 0 if level == 0 else inner_n * inner_n
        _cell_planes(
            label,
            flat,
            g,
            a,
            b,
            n,
            cell_m,
            tol_flat,
            tol_tall,
            tol_other,
            planes[first : first + n * n],
        )
    return _label_points(points, index, planes)


def _as_points(points: np.ndarray) -> np.ndarray:
    """``(N, 3)`` C-contiguous float32 (the frame record's dtype: one compiled kernel each)."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    return np.ascontiguousarray(points, dtype=np.float32)


def segment_ground_mrf(
    points: np.ndarray,
    *,
    cell_m: float = 0.4,
    roi_half_extent_m: float = 25.6,
    outer_cell_factor: int = 4,
    max_range_m: float = 80.0,
    max_slope: float = 0.15,
    seed_height_m: float = 0.2,
    flat_spread_m: float = 0.25,
    outlier_depth_m: float = 0.25,
    fit_radii_m: tuple[float, ...] = (0.8, 1.6, 3.2, 6.4),
    fit_min_cells: int = 5,
    unary_tau_m: float = 0.15,
    unary_tau_tall_m: float = 0.1,
    unary_sigma_m: float = 0.05,
    pairwise_weight: float = 0.5,
    pairwise_sigma_m: float = 0.1,
    icm_sweeps: int = 4,
    iterations: int = 1,
    ground_tolerance_m: float = 0.2,
    tall_cell_tolerance_m: float = 0.06,
    nonground_tolerance_m: float = 0.1,
) -> np.ndarray:
    """Ground flag of every return by the MRF segmentation described in the module docstring.

    Args:
        points: ``(N, 3)`` vehicle-frame returns, metres.
        cell_m, roi_half_extent_m: inner grid cell size and half extent (rounded up to whole
            cells), metres.
        outer_cell_factor, max_range_m: outer grid cell size in inner cells and its least
            half extent (rounded up to whole outer cells), metres.
        max_slope: steepest terrain slope the seed envelope follows, m/m.
        seed_height_m, flat_spread_m: seed cells lie less than this above the envelope, and
            flat cells (the only seeds) spread (max z - min z) less than ``flat_spread_m``,
            metres.
        outlier_depth_m: a cell whose low height lies more than this below the envelope
            or the surface is ground but not a ground sample (spurious low returns), metres.
        fit_radii_m, fit_min_cells: plane-fit window half sizes tried in order (metres,
            rounded to cells) and the number of ground cells a window needs.
        unary_tau_m, unary_tau_tall_m, unary_sigma_m: unary threshold for flat and tall
            cells and its softness, metres.
        pairwise_weight, pairwise_sigma_m: Potts weight and its height scale (metres).
        icm_sweeps, iterations: ICM sweeps per solve and surface/MRF rounds.
        ground_tolerance_m, tall_cell_tolerance_m, nonground_tolerance_m: a return is ground
            below this height above the surface in a flat ground cell, a tall ground cell, a
            non-ground cell, metres.

    Returns:
        ``(N,)`` bool, True for ground returns.
    """
    points = _as_points(points)
    if points.shape[0] == 0:
        return np.zeros(0, np.bool_)
    factor = max(1, int(outer_cell_factor))
    # Inner grid: whole outer cells; outer grid: the inner one plus whole outer cells each side.
    inner_n = factor * max(1, int(math.ceil(2.0 * roi_half_extent_m / (cell_m * factor) - 1e-9)))
    inner_half = 0.5 * inner_n * cell_m
    ring = max(0, int(math.ceil((max_range_m - inner_half) / (cell_m * factor) - 1e-9)))
    outer_n = inner_n // factor + 2 * ring
    return _segment_mrf(
        points, float(cell_m), inner_n, factor, outer_n,
        float(max_slope), float(seed_height_m), float(flat_spread_m), float(outlier_depth_m),
        np.asarray(fit_radii_m, np.float64), float(fit_min_cells),
        float(unary_tau_m), float(unary_tau_tall_m), float(unary_sigma_m),
        float(pairwise_weight), float(pairwise_sigma_m), int(icm_sweeps), int(iterations),
        float(ground_tolerance_m), float(tall_cell_tolerance_m), float(nonground_tolerance_m),
    )  # fmt: skip


# --------------------------------------------------------------------------- rings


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


# --------------------------------------------------------------------------- helpers


def height_filter(points: np.ndarray, max_height_m: float = 3.0) -> np.ndarray:
    """``(N,)`` bool: True for finite returns at most ``max_height_m`` (vehicle-frame z, metres)."""
    points = _as_points(points)
    return np.isfinite(points).all(axis=1) & (points[:, 2] <= max_height_m)


_METHODS = {"mrf": segment_ground_mrf, "rings": segment_ground_rings}


def remove_ground(points: np.ndarray, method: str = "mrf", **params) -> np.ndarray:
    """``(N,)`` bool ground flags by ``method`` (``"mrf"`` or ``"rings"``); ``params`` go to it."""
    try:
        segment = _METHODS[method]
    except KeyError:
        raise ValueError(
            f"unknown ground removal method {method!r}; expected one of {sorted(_METHODS)}"
        ) from None
    return segment(points, **params)


__all__ = ["height_filter", "remove_ground", "segment_ground_mrf", "segment_ground_rings"]
