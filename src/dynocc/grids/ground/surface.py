"""Numba kernels of the MRF ground segmentation that work per cell, not per label.

Binning the returns into the inner / outer grids (per-cell low height, highest z, count), the
slope-limited lower envelope that yields the seeds, the ridge-regularised plane fits of the
ground surface, and the labelling of the returns against their cell's plane. The steps and
their parameters are described in ``docs/method.md``, section "Ground segmentation".
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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
    zmin = np.full(num_inner + num_outer, np.inf, np.float32)
    zmin2 = np.full(num_inner + num_outer, np.inf, np.float32)  # second lowest
    zmax = np.full(num_inner + num_outer, -np.inf, np.float32)
    count = np.zeros(num_inner + num_outer, np.int32)
    for k in range(num):
        x = points[k, 0]
        y = points[k, 1]
        z = points[k, 2]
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
        if not abs(z) < 1e6:
            c = -1
        index[k] = c
        if c >= 0:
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


# --------------------------------------------------------------------------- labelling


@njit(cache=True)
def _cell_planes(
    label, flat, low, zmax, g, a, b, n, cell_m, tol_flat, tol_tall, tol_other, max_lift,
    step_max, step_margin, out,
):  # fmt: skip
    """Write per-cell rows ``(A, B, C, tolerance)`` of the plane ``z = A + B x + C y`` in
    vehicle-frame metres (from the cell-offset form of :func:`_fit_planes`) into ``out``.

    A tall ground cell's plane is lifted to pass through its own low height at its centre
    when that lies above the fitted plane (by at most ``max_lift``): its low return is a
    ground sample, and the fit, which spans several cells, runs below a raised sidewalk or
    a curb top next to the road. A tall ground cell with a flat ground 8-neighbour whose low
    height lies ``tol_tall`` to ``step_max`` above its own (a curb between road and
    sidewalk) is ground up to that neighbour's highest return plus ``step_margin``."""
    centre = 0.5 * n - 0.5  # half / cell - 0.5
    inv = 1.0 / cell_m
    for c in range(n * n):
        i = c // n
        j = c - i * n
        offset = g[c]
        tall_ground = label[c] == 1 and not flat[c]
        if tall_ground:
            offset = min(max(offset, low[c]), offset + max_lift)
        out[c, 0] = offset + a[c] * (centre - i) + b[c] * (centre - j)
        out[c, 1] = -a[c] * inv
        out[c, 2] = -b[c] * inv
        if label[c] == 1:
            out[c, 3] = tol_flat if flat[c] else tol_tall
        else:
            out[c, 3] = tol_other
        if tall_ground:
            # A curb step: ground up to the top of a higher flat ground neighbour.
            top = -np.inf
            for ii in range(max(i - 1, 0), min(i + 2, n)):
                for jj in range(max(j - 1, 0), min(j + 2, n)):
                    q = ii * n + jj
                    if label[q] == 1 and flat[q] and low[c] + tol_tall < low[q] < low[c] + step_max:
                        top = max(top, zmax[q])
            if top > -np.inf:
                # The plane's reach at the cell's corners: half a diagonal of slope.
                reach = 0.5 * (abs(a[c]) + abs(b[c]))
                out[c, 3] = max(out[c, 3], top + step_margin - offset + reach)


@njit(cache=True)
def _label_points(points, index, planes, tall, inner_cell, inner_n, sub, clearance, reach):
    """Ground flag of each binned point: its height above its cell's plane is below the
    cell's tolerance.

    In the tall ground cells of the inner grid (``tall``, flat inner cells) a return below
    the tolerance is no ground when its square of ``sub`` x ``sub`` squares of the cell also
    holds a return between ``clearance`` and ``reach`` above the tolerance: it is the base of
    something standing there (a wall, a pole, a wheel, a leg).
    """
    num = points.shape[0]
    side = inner_n * sub
    half = 0.5 * inner_n * inner_cell
    inv = sub / inner_cell
    num_inner = inner_n * inner_n
    standing = np.zeros(side * side, np.bool_)
    # Ground returns of tall ground cells and their squares, checked once every square is known.
    candidate = np.empty(num, np.int32)
    candidate_square = np.empty(num, np.int32)
    m = 0
    out = np.zeros(num, np.bool_)
    for k in range(num):
        c = index[k]
        if c < 0:
            continue
        x = points[k, 0]
        y = points[k, 1]
        height = points[k, 2] - (planes[c, 0] + planes[c, 1] * x + planes[c, 2] * y)
        tolerance = planes[c, 3]
        if c >= num_inner or not tall[c]:
            out[k] = height < tolerance
            continue
        square = min(int((half - x) * inv), side - 1) * side + min(int((half - y) * inv), side - 1)
        if height < tolerance:
            out[k] = True
            candidate[m] = k
            candidate_square[m] = square
            m += 1
        elif height < tolerance + reach and height > tolerance + clearance:
            standing[square] = True
    for t in range(m):
        if standing[candidate_square[t]]:
            out[candidate[t]] = False
    return out
