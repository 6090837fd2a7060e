"""Residual grid maps (RGM): where the current SGM and an ego-motion-compensated past SGM
hold different known classes.

A cell is 1 where both SGMs are known (``Cell.FREE`` or ``Cell.OCCUPIED``) and differ, else
0; occluded and ego cells never count. The past SGM at ``t - k`` is warped into the vehicle
frame of ``t`` with the full pose (rotation included) and nearest-cell class lookup
(:func:`dynocc.grids.warp.warp_classes`).

Tolerance (``tolerance_cells = r > 0``): a cell whose classes differ is not a change when the
difference is explained by a shift of at most ``r`` cells (Chebyshev distance): the current
class appears in the warped past SGM within ``r`` cells and the past class appears in the
current SGM within ``r`` cells. The nearest-cell warp moves thin structures by up to one
cell when the ego turns, which the paper's definition (``r = 0``) reports as change. On the
simulated demo data (offset 5, 6 segments) ``r = 1`` flags 1.7 % of the static occupied
cells instead of 16 % and 41 % of the dynamic cells instead of 52 %: the precision of
"changed" as a dynamic-cell detector rises from 0.21 to 0.66.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.ndimage import maximum_filter

from dynocc.grids import Cell, GridSpec
from dynocc.grids.warp import relative_se2, warp_classes


def _known(grid: np.ndarray) -> np.ndarray:
    return (grid == Cell.FREE) | (grid == Cell.OCCUPIED)


def _near(mask: np.ndarray, radius: int) -> np.ndarray:
    """``mask`` dilated by a ``(2 r + 1)`` square (cells within Chebyshev distance ``r``)."""
    if radius == 0:
        return mask
    return maximum_filter(mask, size=2 * radius + 1, mode="constant", cval=False)


def residual_grid_map(
    current: np.ndarray, past_warped: np.ndarray, tolerance_cells: int = 0
) -> np.ndarray:
    """``(H, W)`` uint8: 1 where both SGMs are FREE or OCCUPIED and differ, else 0; with
    ``tolerance_cells = r``, 1 only where the current class is absent from the past within
    ``r`` cells (see the module doc).

    ``current`` and ``past_warped`` are ``(H, W)`` uint8 SGMs in the same (current) vehicle
    frame; ``past_warped`` is already ego-motion compensated.
    """
    current = np.asarray(current)
    past_warped = np.asarray(past_warped)
    if current.shape != past_warped.shape:
        raise ValueError(f"shapes differ: {current.shape} vs {past_warped.shape}")
    if tolerance_cells < 0:
        raise ValueError(f"tolerance_cells must be >= 0, got {tolerance_cells}")
    changed = _known(current) & _known(past_warped) & (current != past_warped)
    if tolerance_cells:
        # explained: each SGM's class at the cell appears in the other SGM nearby
        current_found = np.zeros_like(changed)
        past_found = np.zeros_like(changed)
        for cls in (Cell.FREE, Cell.OCCUPIED):
            current_found |= (current == cls) & _near(past_warped == cls, tolerance_cells)
            past_found |= (past_warped == cls) & _near(current == cls, tolerance_cells)
        changed &= ~(current_found & past_found)
    return changed.astype(np.uint8)


def residual_grid_maps(
    sgms: np.ndarray,
    poses: np.ndarray,
    offsets: Sequence[int],
    spec: GridSpec,
    tolerance_cells: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """RGMs of every frame of a segment against the frames ``k`` steps earlier.

    Args:
        sgms: ``(T, H, W)`` uint8 SGMs, consecutive frames of one segment.
        poses: ``(T, 4, 4)`` world_from_vehicle poses of those frames, metres.
        offsets: the ``K`` frame offsets ``k >= 1`` (e.g. ``[5]``, or ``[1, 2, ..., 8]``).
        spec: grid geometry.
        tolerance_cells: see :func:`residual_grid_map`.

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
        past = [(sgms[t - k], poses[t - k]) if t - k >= 0 else None for k in offsets]
        rgms[t], valid[t] = residual_grid_maps_at(sgms[t], poses[t], past, spec, tolerance_cells)
    return rgms, valid


def residual_grid_maps_at(
    current: np.ndarray,
    pose: np.ndarray,
    past: Sequence[tuple[np.ndarray, np.ndarray] | None],
    spec: GridSpec,
    tolerance_cells: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The RGMs of one frame: ``current`` ``(H, W)`` uint8 SGM at world_from_vehicle
    ``pose`` ``(4, 4)`` against each past ``(sgm, pose)`` (one per offset; None where that
    past frame does not exist). Returns ``(K, H, W)`` uint8 and ``valid`` ``(K,)`` bool (False
    and all zero where ``past[n]`` is None). The one implementation behind
    :func:`residual_grid_maps` and the streaming forecaster (:mod:`dynocc.runtime`)."""
    rgms = np.zeros((len(past), *spec.shape), np.uint8)
    valid = np.zeros(len(past), bool)
    for n, entry in enumerate(past):
        if entry is None:
            continue
        past_sgm, past_pose = entry
        transform = relative_se2(np.asarray(past_pose, np.float64), np.asarray(pose, np.float64))
        rgms[n] = residual_grid_map(
            current, warp_classes(past_sgm, transform, spec), tolerance_cells
        )
        valid[n] = True
    return rgms, valid


__all__ = ["residual_grid_map", "residual_grid_maps", "residual_grid_maps_at"]
