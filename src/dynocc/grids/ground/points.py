"""Input checks shared by the ground-removal methods, and the height filter.

See ``docs/method.md``, section "Ground segmentation" (points above 3 m are noise: section
"Grid and frames").
"""

from __future__ import annotations

import numpy as np


def _as_points(points: np.ndarray) -> np.ndarray:
    """``(N, 3)`` C-contiguous float32 (the frame record's dtype: one compiled kernel each)."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    return np.ascontiguousarray(points, dtype=np.float32)


def height_filter(points: np.ndarray, max_height_m: float = 3.0) -> np.ndarray:
    """``(N,)`` bool: True for finite returns at most ``max_height_m`` (vehicle-frame z, metres)."""
    points = _as_points(points)
    return np.isfinite(points).all(axis=1) & (points[:, 2] <= max_height_m)
