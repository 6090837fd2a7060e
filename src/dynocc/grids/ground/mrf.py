"""Ground removal by an MRF segmentation in the spirit of Postica et al. (IROS 2016).

Seeds from a slope-limited lower envelope, a least-squares ground surface, an MRF over the
occupied cells (labels ground / non-ground; unary from the height above the surface, Potts
pairwise between 8-neighbours) solved by ICM, on an inner grid and a coarser outer grid. The
full description, with every parameter, is ``docs/method.md``, section "Ground
segmentation". The per-cell kernels live in :mod:`dynocc.grids.ground.surface`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynocc.grids.ground.points import _as_points
from dynocc.grids.ground.surface import (
    _bin_points,
    _cell_planes,
    _fit_planes,
    _label_points,
    _lower_envelope,
    _second_lowest_around,
)

_UNARY_CLIP = 3.0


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
def _segment_mrf(
    points, inner_cell, inner_n, factor, outer_n,
    max_slope, seed_height, flat_spread, outlier_depth, radii_m, fit_min_cells,
    tau, tau_tall, sigma, pair_weight, pair_sigma, icm_sweeps, iterations,
    tol_flat, tol_tall, tol_other, max_lift, step_max, step_margin, sub, clearance, reach,
):  # fmt: skip
    index, inner_stats, outer_stats = _bin_points(points, inner_cell, inner_n, factor, outer_n)
    planes = np.empty((inner_n * inner_n + outer_n * outer_n, 4))
    tall = np.zeros(inner_n * inner_n, np.bool_)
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
        if level == 0:
            tall[:] = (label == 1) & ~flat
        _cell_planes(
            label,
            flat,
            low,
            zmax,
            g,
            a,
            b,
            n,
            cell_m,
            tol_flat,
            tol_tall,
            tol_other,
            max_lift,
            step_max,
            step_margin,
            planes[first : first + n * n],
        )
    return _label_points(points, index, planes, tall, inner_cell, inner_n, sub, clearance, reach)


def segment_ground_mrf(
    points: np.ndarray,
    *,
    cell_m: float = 0.4,
    roi_half_extent_m: float = 25.6,
    outer_cell_factor: int = 4,
    max_range_m: float = 80.0,
    max_slope: float = 0.15,
    seed_height_m: float = 0.25,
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
    tall_cell_tolerance_m: float = 0.04,
    nonground_tolerance_m: float = 0.1,
    tall_cell_lift_m: float = 0.4,
    curb_step_max_m: float = 0.4,
    curb_step_margin_m: float = 0.02,
    object_base_squares: int = 8,
    object_base_clearance_m: float = 0.05,
    object_base_reach_m: float = 0.4,
) -> np.ndarray:
    """Ground flag of every return by the MRF segmentation (``docs/method.md``, section
    "Ground segmentation").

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
        tall_cell_lift_m: the most a tall ground cell's plane is lifted to its own low
            height, metres.
        curb_step_max_m, curb_step_margin_m: a tall ground cell next to a flat ground cell
            whose low height lies ``tall_cell_tolerance_m`` to ``curb_step_max_m`` above its
            own (a curb step) is ground up to that cell's highest return plus
            ``curb_step_margin_m``, metres.
        object_base_squares, object_base_clearance_m, object_base_reach_m: a return of a
            tall ground cell of the inner grid is no ground when its square (the cell cut
            into ``object_base_squares`` x ``object_base_squares``) holds a return
            ``object_base_clearance_m`` to ``object_base_reach_m`` above the cell's
            tolerance, metres.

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
        float(tall_cell_lift_m), float(curb_step_max_m), float(curb_step_margin_m),
        max(1, int(object_base_squares)), float(object_base_clearance_m), float(object_base_reach_m),
    )  # fmt: skip
