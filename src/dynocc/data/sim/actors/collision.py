"""Overlap of 2D oriented boxes (separating-axis test), metres and radians."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _penetration_kernel(cx, cy, yaw, half_l, half_w, centers, yaws, halves):
    """Per box of ``centers (N, 2)``, ``yaws (N,)``, ``halves (N, 2)`` the overlap depth
    with the box at ``(cx, cy)``, ``yaw``, half extents ``half_l, half_w`` (see
    :func:`box_penetration`)."""
    num = centers.shape[0]
    depth = np.empty(num)
    ca, sa = math.cos(yaw), math.sin(yaw)
    for i in range(num):
        cb, sb = math.cos(yaws[i]), math.sin(yaws[i])
        hl, hw = halves[i, 0], halves[i, 1]
        dx, dy = centers[i, 0] - cx, centers[i, 1] - cy
        best = math.inf
        # The axes of the first box: (ca, sa) and (-sa, ca).
        for ax, ay, ra in ((ca, sa, half_l), (-sa, ca, half_w)):
            rb = abs(cb * ax + sb * ay) * hl + abs(-sb * ax + cb * ay) * hw
            best = min(best, ra + rb - abs(dx * ax + dy * ay))
        # The axes of the other box: (cb, sb) and (-sb, cb).
        for ax, ay, rb in ((cb, sb, hl), (-sb, cb, hw)):
            ra = abs(ax * ca + ay * sa) * half_l + abs(ax * -sa + ay * ca) * half_w
            best = min(best, ra + rb - abs(dx * ax + dy * ay))
        depth[i] = best
    return depth


def box_penetration(
    center: np.ndarray,
    yaw: float,
    half: np.ndarray,
    centers: np.ndarray,
    yaws: np.ndarray,
    halves: np.ndarray,
) -> np.ndarray:
    """Overlap depth (metres, > 0 means overlapping) of one 2D oriented box against many.

    ``center (2,)``, ``half (2,)`` half length/width; ``centers (N, 2)``, ``yaws (N,)``,
    ``halves (N, 2)``. The depth is the smallest projection overlap over the four
    separating axes (negative: the boxes are apart by at least that much on some axis).
    """
    if len(centers) == 0:
        return np.zeros(0)
    return _penetration_kernel(
        float(center[0]),
        float(center[1]),
        float(yaw),
        float(half[0]),
        float(half[1]),
        np.ascontiguousarray(centers, np.float64).reshape(-1, 2),
        np.ascontiguousarray(yaws, np.float64).reshape(-1),
        np.ascontiguousarray(halves, np.float64).reshape(-1, 2),
    )
