"""Ground removal for LiDAR sweeps: an MRF segmentation and the predecessors' ring-growing rule.

All functions take ``points``: ``(N, 3)`` float32 returns (other dtypes are converted) in
the vehicle frame (x forward, y left, z up, metres) and return per-point ``(N,)`` bool
arrays; non-finite points are never ground and never kept. Both methods bin points into
square cells in the grid convention of :mod:`dynocc.grids`, on their own grids.

The algorithms and their parameters are described in ``docs/method.md``, section "Ground
segmentation". Modules:

* :mod:`~dynocc.grids.ground.mrf`: :func:`segment_ground_mrf` (the default);
* :mod:`~dynocc.grids.ground.surface`: its per-cell numba kernels (binning, envelope,
  plane fits, point labelling);
* :mod:`~dynocc.grids.ground.rings`: :func:`segment_ground_rings`;
* :mod:`~dynocc.grids.ground.points`: input checks, :func:`finite_rows` and :func:`height_filter`.
"""

# The private helpers are re-exported too, so that every name of the former single module
# ``dynocc.grids.ground`` stays importable from it.
# ruff: noqa: F401

from __future__ import annotations

import numpy as np

from dynocc.grids.ground.mrf import (
    _UNARY_CLIP,
    _icm,
    _mrf_on_grid,
    _segment_mrf,
    segment_ground_mrf,
)
from dynocc.grids.ground.points import _as_points, finite_rows, height_filter
from dynocc.grids.ground.rings import _max_abs_xy, _rings_kernel, segment_ground_rings
from dynocc.grids.ground.surface import (
    _bin_points,
    _cell_planes,
    _fit_planes,
    _label_points,
    _lower_envelope,
    _second_lowest_around,
)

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


__all__ = [
    "finite_rows",
    "height_filter",
    "remove_ground",
    "segment_ground_mrf",
    "segment_ground_rings",
]
