"""Ego-motion compensation: move a past grid into the current vehicle frame.

A 2D rigid transform ``transform_to_from`` (3, 3), SE(2) in homogeneous coordinates, maps
vehicle-frame points (x forward, y left, metres) of the past frame to the current one:
``p_to = transform_to_from @ (x_from, y_from, 1)``. The warps are inverse mappings: for every
cell centre of the current grid the source point in the past grid is
``inverse(transform_to_from) @ centre``, then looked up (classes) or interpolated (masses).
Cells whose source lies outside the past grid get ``fill`` (classes) or vacuous masses, or,
for masses with ``outside="border"`` (a forecast beyond the field of view), the past grid's
border cells. The grid convention is the one of :mod:`dynocc.grids`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynocc.ego_motion import OUTSIDE_FILLS
from dynocc.grids import Cell, GridSpec


def se2_matrix(x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """``(3, 3)`` homogeneous SE(2) matrix: rotation by ``yaw_rad`` then translation."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, x_m], [s, c, y_m], [0.0, 0.0, 1.0]])


def relative_se2(pose_from: np.ndarray, pose_to: np.ndarray) -> np.ndarray:
    """``(3, 3)`` SE(2) transform taking vehicle-frame points of ``pose_from`` to ``pose_to``.

    Both poses are ``(4, 4)`` world_from_vehicle rigid transforms (metres). The full 3D
    relative transform ``inverse(pose_to) @ pose_from`` is projected on the ground plane of
    the current vehicle frame: the translation keeps its x, y; the yaw is the angle of the
    rotation closest to the upper-left 2 x 2 block of the relative rotation,
    ``atan2(R10 - R01, R00 + R11)`` (equal to the plain yaw difference when both poses are
    level, and robust to small pitch and roll differences).
    """
    pose_from = np.asarray(pose_from, dtype=np.float64)
    pose_to = np.asarray(pose_to, dtype=np.float64)
    rotation_to = pose_to[:3, :3]
    relative_rotation = rotation_to.T @ pose_from[:3, :3]
    relative_translation = rotation_to.T @ (pose_from[:3, 3] - pose_to[:3, 3])
    r = relative_rotation
    yaw = math.atan2(r[1, 0] - r[0, 1], r[0, 0] + r[1, 1])
    return se2_matrix(relative_translation[0], relative_translation[1], yaw)


def _inverse_rows(transform_to_from: np.ndarray) -> np.ndarray:
    """The top two rows of ``inverse(transform_to_from)``, shape (2, 3)."""
    t = np.asarray(transform_to_from, dtype=np.float64)
    if t.shape != (3, 3):
        raise ValueError(f"transform must be (3, 3), got {t.shape}")
    rotation = t[:2, :2]
    rotation_inv = rotation.T  # rigid: the inverse of a rotation is its transpose
    return np.ascontiguousarray(np.hstack([rotation_inv, -(rotation_inv @ t[:2, 2:3])]))


def warp_classes(
    grid: np.ndarray,
    transform_to_from: np.ndarray,
    spec: GridSpec,
    fill: int = Cell.OCCLUDED,
) -> np.ndarray:
    """Class-preserving warp of a past SGM into the current frame; ``(H, W)`` uint8.

    Nearest cell: every current cell takes the class of the past cell that contains its
    centre (the past cell whose centre is nearest), so no new class values appear. No source
    cell (outside the past grid): ``fill``. Past ``Cell.EGO`` cells become
    ``Cell.OCCLUDED``: where the ego vehicle was is not an observation.

    Args:
        grid: ``(H, W)`` uint8 past SGM.
        transform_to_from: ``(3, 3)`` SE(2), past vehicle frame to current, metres.
        spec: grid geometry.
        fill: class of cells with no source.
    """
    grid = np.ascontiguousarray(grid, dtype=np.uint8)
    if grid.shape != spec.shape:
        raise ValueError(f"grid shape {grid.shape} != {spec.shape}")
    return _warp_nearest(
        grid,
        _inverse_rows(transform_to_from),
        spec.half_extent_m,
        spec.resolution_m,
        np.uint8(fill),
        np.uint8(Cell.EGO),
        np.uint8(Cell.OCCLUDED),
    )


def warp_masses(
    masses: np.ndarray,
    transform_to_from: np.ndarray,
    spec: GridSpec,
    method: str = "bilinear",
    outside: str = "vacuous",
) -> np.ndarray:
    """Warp evidential masses ``(C, H, W)`` (e.g. ``(m_O, m_F)``) into the current frame.

    ``method="bilinear"`` (default): each channel is interpolated bilinearly between the four
    past cell centres around the source point, with vacuous mass 0 for neighbours outside
    the past grid. The result per cell is a convex combination of valid mass vectors (and
    of the vacuous one), so it stays valid: every channel in [0, 1] and m_O + m_F <= 1
    (float error clipped); cells entering the grid are vacuous, partly so along the border.
    It conserves the total mass of the warped region up to interpolation smoothing (a
    sub-cell shift spreads a cell over its neighbours). Source points within 1e-9 cells of
    a cell centre snap to it, so transforms that map centres onto centres (90-degree
    rotations, whole-cell shifts) move masses exactly.

    ``method="nearest"``: the mass vector of the past cell containing the source point,
    vacuous outside; no smoothing, exact for any transform that maps centres onto centres,
    but under a generic rotation some past cells are dropped and others duplicated.

    ``outside``: what a target cell whose source lies outside the past grid gets.
    ``"vacuous"`` (default; the eOGM filter and every measurement): zero mass, nothing was
    observed there. ``"border"``: the source point is clamped onto the past grid's border
    cell centres first, so the border rows and columns extend outward (torch's
    ``grid_sample(padding_mode="border")``). The clamp also changes the outer half-cell
    ring inside the grid: a source there takes the full border value instead of a partly
    vacuous bilinear mix. That is a forecast, not an observation: the
    scene is assumed to continue beyond the field of view (the predictors' future frames,
    :mod:`dynocc.lit.ego_frame`, and the ``*_border`` baselines).

    Why bilinear by default: the recursive eOGM filter warps its posterior every frame, and
    nearest lookup then lets evidence jump by up to half a cell per frame and duplicates or
    drops cells; bilinear keeps evidence where it is on average at the cost of a small
    blur per warp (repeated warps diffuse it), which fresh measurements sharpen again.

    Returns the input's floating dtype (float32 stays float32).
    """
    masses = np.asarray(masses)
    if masses.ndim != 3 or masses.shape[1:] != spec.shape:
        raise ValueError(f"masses must be (C, {spec.size}, {spec.size}), got {masses.shape}")
    dtype = masses.dtype if np.issubdtype(masses.dtype, np.floating) else np.float64
    source = np.ascontiguousarray(masses, dtype=np.float64)
    if outside not in OUTSIDE_FILLS:
        raise ValueError(f"unknown outside fill {outside!r}: one of {OUTSIDE_FILLS}")
    rows = _inverse_rows(transform_to_from)
    half, res = spec.half_extent_m, spec.resolution_m
    clamp = outside == "border"
    if method == "bilinear":
        warped = _warp_bilinear(source, rows, half, res, clamp)
    elif method == "nearest":
        warped = _warp_masses_nearest(source, rows, half, res, clamp)
    else:
        raise ValueError(f"unknown method {method!r}: 'bilinear' or 'nearest'")
    if warped.shape[0] == 2:
        return valid_mass_pair(warped[0], warped[1], dtype, axis=0)
    return np.clip(warped, 0.0, 1.0).astype(dtype, copy=False)


def valid_mass_pair(m_o: np.ndarray, m_f: np.ndarray, dtype=np.float64, axis: int = 0):
    """Stack (m_O, m_F) on ``axis`` as ``dtype``, clipped to [0, 1] with m_O + m_F <= 1.

    Meant for float error only (a sum past 1 is scaled back). For dtypes narrower than
    float64, where rounding each channel to nearest pushed the sum past 1, m_F becomes the
    largest value of the dtype not above ``1 - m_O``, so the invariant holds in the stored
    dtype too (exactly, also when summed in float64).
    """
    m_o = np.clip(np.asarray(m_o, np.float64), 0.0, 1.0)
    m_f = np.clip(np.asarray(m_f, np.float64), 0.0, 1.0)
    scale = 1.0 / np.maximum(m_o + m_f, 1.0)
    m_o = (m_o * scale).astype(dtype)
    m_f = (m_f * scale).astype(dtype)
    if np.dtype(dtype) != np.float64:
        room = 1.0 - m_o.astype(np.float64)  # exact: m_o has fewer mantissa bits
        over = m_f.astype(np.float64) > room
        if np.any(over):
            capped = room.astype(dtype)
            capped = np.where(
                capped.astype(np.float64) > room, np.nextafter(capped, np.zeros((), dtype)), capped
            )
            m_f = np.where(over, capped, m_f)
    return np.stack([m_o, m_f], axis=axis)


@njit(cache=True, inline="always")
def _clamp_to_centres(u, v, size):
    """(u, v) clamped onto the square of the grid's cell centres, [0.5, size - 0.5]."""
    return min(max(u, 0.5), size - 0.5), min(max(v, 0.5), size - 0.5)


@njit(cache=True, inline="always")
def _source_uv(rows, half, res, i, j):
    """Continuous grid coordinates (u, v) of the source of target cell (i, j)'s centre."""
    x = half - (i + 0.5) * res
    y = half - (j + 0.5) * res
    xs = rows[0, 0] * x + rows[0, 1] * y + rows[0, 2]
    ys = rows[1, 0] * x + rows[1, 1] * y + rows[1, 2]
    return (half - xs) / res, (half - ys) / res


@njit(cache=True)
def _warp_nearest(grid, rows, half, res, fill, ego, occluded):
    size = grid.shape[0]
    out = np.empty_like(grid)
    for i in range(size):
        for j in range(size):
            u, v = _source_uv(rows, half, res, i, j)
            si = np.floor(u)  # floats: no int overflow for far sources
            sj = np.floor(v)
            if 0.0 <= si < size and 0.0 <= sj < size:
                value = grid[int(si), int(sj)]
                out[i, j] = occluded if value == ego else value
            else:
                out[i, j] = fill
    return out


@njit(cache=True)
def _warp_masses_nearest(masses, rows, half, res, clamp):
    channels, size = masses.shape[0], masses.shape[1]
    out = np.zeros_like(masses)
    for i in range(size):
        for j in range(size):
            u, v = _source_uv(rows, half, res, i, j)
            if clamp:
                u, v = _clamp_to_centres(u, v, size)
            si = np.floor(u)  # floats: no int overflow for far sources
            sj = np.floor(v)
            if 0.0 <= si < size and 0.0 <= sj < size:
                for c in range(channels):
                    out[c, i, j] = masses[c, int(si), int(sj)]
    return out


_SNAP = 1e-9  # cells


@njit(cache=True, inline="always")
def _sample_nearest_pair(masses, u, v):
    """(m_O, m_F) of the cell containing continuous grid point (u, v); vacuous outside."""
    size = masses.shape[1]
    si = np.floor(u)  # floats: no int overflow for far sources
    sj = np.floor(v)
    if 0.0 <= si < size and 0.0 <= sj < size:
        return masses[0, int(si), int(sj)], masses[1, int(si), int(sj)]
    return 0.0, 0.0


@njit(cache=True, inline="always")
def _bilinear_corner(u, v, size):
    """Top-left neighbour (ia, ib) and fractions (fa, fb) of bilinear sampling at the
    continuous grid point (u, v), in centre-index units (cell k's centre at k); ``ok`` is
    False when all four neighbours lie outside the grid."""
    a = u - 0.5
    b = v - 0.5
    nearest_a = np.floor(a + 0.5)
    nearest_b = np.floor(b + 0.5)
    if abs(a - nearest_a) < _SNAP:
        a = nearest_a
    if abs(b - nearest_b) < _SNAP:
        b = nearest_b
    if not (-1.0 < a < size and -1.0 < b < size):
        return False, 0, 0, 0.0, 0.0
    a0 = np.floor(a)
    b0 = np.floor(b)
    return True, int(a0), int(b0), a - a0, b - b0


@njit(cache=True, inline="always")
def _sample_bilinear(masses, out, i, j, u, v):
    """Write the bilinear sample of every channel at (u, v) to ``out[:, i, j]`` (which
    must be zero); neighbours outside the grid count as vacuous (0)."""
    channels, size = masses.shape[0], masses.shape[1]
    ok, ia, ib, fa, fb = _bilinear_corner(u, v, size)
    if not ok:
        return
    if 0 <= ia and ia + 1 < size and 0 <= ib and ib + 1 < size:  # the common, inner case
        w00 = (1.0 - fa) * (1.0 - fb)
        w01 = (1.0 - fa) * fb
        w10 = fa * (1.0 - fb)
        w11 = fa * fb
        for c in range(channels):
            out[c, i, j] = (
                w00 * masses[c, ia, ib]
                + w01 * masses[c, ia, ib + 1]
                + w10 * masses[c, ia + 1, ib]
                + w11 * masses[c, ia + 1, ib + 1]
            )
        return
    for di in range(2):
        wa = fa if di else 1.0 - fa
        si = ia + di
        if wa == 0.0 or si < 0 or si >= size:
            continue
        for dj in range(2):
            wb = fb if dj else 1.0 - fb
            sj = ib + dj
            if wb == 0.0 or sj < 0 or sj >= size:
                continue
            weight = wa * wb
            for c in range(channels):
                out[c, i, j] += weight * masses[c, si, sj]


@njit(cache=True)
def _warp_bilinear(masses, rows, half, res, clamp):
    size = masses.shape[1]
    out = np.zeros_like(masses)
    for i in range(size):
        for j in range(size):
            u, v = _source_uv(rows, half, res, i, j)
            if clamp:
                u, v = _clamp_to_centres(u, v, size)
            _sample_bilinear(masses, out, i, j, u, v)
    return out


__all__ = [
    "OUTSIDE_FILLS",
    "relative_se2",
    "se2_matrix",
    "valid_mass_pair",
    "warp_classes",
    "warp_masses",
]
