"""Residual grid maps (RGM): where the current SGM and an ego-motion-compensated past SGM
hold different known classes.

A cell is 1 where both SGMs are known (``Cell.FREE`` or ``Cell.OCCUPIED``) and differ, else
0; occluded and ego cells never count. The past SGM at ``t - k`` is warped into the vehicle
frame of ``t`` with the full pose (rotation included) and nearest-cell class lookup
(:func:`dynocc.grids.warp.warp_classes`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dynocc.grids import Cell, GridSpec
from dynocc.grids.warp import relative_se2, warp_classes


def _known(grid: np.ndarray) -> np.ndarray:
    return (grid == Cell.FREE) | (grid == Cell.OCCUPIED)


def residual_grid_map(current: np.ndarray, past_warped: np.ndarray) -> np.ndarray:
    """``(H, W)`` uint8: 1 where both SGMs are FREE or OCCUPIED and differ, else 0.

    ``current`` and ``past_warped`` are ``(H, W)`` uint8 SGMs in the same (current) vehicle
    frame; ``past_warped`` is already ego-motion compensated.
    """
    current = np.asarray(current)
    past_warped = np.asarray(past_warped)
    if current.shape != past_warped.shape:
        raise ValueError(f"shapes differ: {current.shape} vs {past_warped.shape}")
    return (_known(current) & _known(past_warped) & (current != past_warped)).astype(np.uint8)


def residual_grid_maps(
    sgms: np.ndarray,
    poses: np.ndarray,
    offsets: Sequence[int],
    spec: GridSpec,
) -> tuple[np.ndarray, np.ndarray]:
    """RGMs of every frame of a segment against the frames ``k`` steps earlier.

    Args:
        sgms: ``(T, H, W)`` uint8 SGMs, consecutive frames of one segment.
        poses: ``(T, 4, 4)`` world_from_vehicle poses of those frames, metres.
        offsets: the ``K`` frame offsets ``k >= 1`` (e.g. ``[5]``, or ``[1, 2, ..., 8]``).
        spec: grid geometry.

    Returns:
        ``rgms`` ``(T, K, H, W)`` uint8, ``rgms[t, n]`` compares frame ``t`` with frame
        ``t - offsets[n]`` warped into frame ``t``; ``valid`` ``(T, K)`` bool, False where
        frame ``t`` has fewer than ``offsets[n]`` predecessors in the segment; those maps are
        all zero and must be treated as missing, not as "no change".
    """
    sgms = np.asarray(sgms)
    poses = np.asarray(poses, dtype=np.float64)
    offsets = [int(k) for k in offsets]
    if sgms.ndim != 3 or sgms.shape[1:] != spec.shape:
        raise ValueError(f"sgms must be (T, {spec.size}, {spec.size}), got {sgms.shape}")
    if poses.shape != (sgms.shape[0], 4, 4):
        raise ValueError(f"poses must be ({sgms.shape[0]}, 4, 4), got {poses.shape}")
    if any(k < 1 for k in offsets):
        raise ValueError(f"offsets must be >= 1, got {offsets}")
    num_frames = sgms.shape[0]
    rgms = np.zeros((num_frames, len(offsets), *spec.shape), np.uint8)
    valid = np.zeros((num_frames, len(offsets)), bool)
    for t in range(num_frames):
        for n, k in enumerate(offsets):
            if t - k < 0:
                continue
            transform = relative_se2(poses[t - k], poses[t])
            past = warp_classes(sgms[t - k], transform, spec)
            rgms[t, n] = residual_grid_map(sgms[t], past)
            valid[t, n] = True
    return rgms, valid


__all__ = ["residual_grid_map", "residual_grid_maps"]
