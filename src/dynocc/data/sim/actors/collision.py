"""Overlap of 2D oriented boxes (separating-axis test), metres and radians."""

from __future__ import annotations

import math

import numpy as np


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
    a_axes = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])  # (2, 2)
    b_axes = np.stack(
        [np.stack([np.cos(yaws), np.sin(yaws)], -1), np.stack([-np.sin(yaws), np.cos(yaws)], -1)],
        axis=1,
    )  # (N, 2, 2)
    delta = centers - center  # (N, 2)
    depth = np.full(len(centers), np.inf)
    for k in range(2):
        axis = a_axes[k]
        ra = half[k]
        rb = np.abs(b_axes[:, 0] @ axis) * halves[:, 0] + np.abs(b_axes[:, 1] @ axis) * halves[:, 1]
        depth = np.minimum(depth, ra + rb - np.abs(delta @ axis))
    for k in range(2):
        axes = b_axes[:, k]  # (N, 2)
        rb = halves[:, k]
        ra = np.abs(axes @ a_axes[0]) * half[0] + np.abs(axes @ a_axes[1]) * half[1]
        depth = np.minimum(depth, ra + rb - np.abs(np.sum(delta * axes, axis=1)))
    return depth
