"""Grid kernels: pure functions over arrays (no I/O, no config objects), numba where hot.

Grid convention (decided once, used by every kernel and figure)
----------------------------------------------------------------
A grid is an ``(H, W)`` array around the ego vehicle in its vehicle frame (x forward,
y left, metres), centred on the vehicle-frame origin (ground below the mid rear axle).
With ``H = W = size`` cells of ``res`` metres and ``half = size * res / 2``:

* row ``i`` covers ``x`` in ``(half - (i + 1) * res, half - i * res]``: row 0 is the front;
* column ``j`` covers ``y`` in ``(half - (j + 1) * res, half - j * res]``: column 0 is the left.

So ``i = floor((half - x) / res)``, ``j = floor((half - y) / res)``, and ``imshow(grid)`` with
its default upper origin shows what is ahead at the top and what is left on the left.
Cell centres: ``x = half - (i + 0.5) * res``, ``y = half - (j + 0.5) * res``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

# The ego vehicle's footprint in its own frame (metres): x from the rear bumper to the front
# bumper, y across. The predecessors' grids and the simulated ego both use it.
EGO_FOOTPRINT_X_M = (-0.8, 4.371)
EGO_FOOTPRINT_Y_M = (-1.0, 1.0)

# The paper's dynamic thresholds: a vehicle moving faster than 5 km/h, anything else faster
# than 3 km/h, is dynamic (metres per second).
DYNAMIC_VEHICLE_MPS = 5.0 / 3.6
DYNAMIC_OTHER_MPS = 3.0 / 3.6

# Which returns free space in the SGM (``preprocess.free_space``; see
# :func:`dynocc.grids.raytrace.sensor_grid_map_from_returns`).
FREE_SPACE_OPTIONS = ("all_returns", "nonground_returns", "border_rays")


class Cell(IntEnum):
    """Sensor grid map (SGM) classes, stored as uint8."""

    OCCLUDED = 0
    FREE = 1
    OCCUPIED = 2
    EGO = 3


@dataclass(frozen=True)
class GridSpec:
    """Geometry of the square grid: ``size`` cells of ``resolution_m`` a side."""

    size: int = 128
    resolution_m: float = 1.0 / 3.0

    @property
    def half_extent_m(self) -> float:
        return self.size * self.resolution_m / 2.0

    @property
    def shape(self) -> tuple[int, int]:
        return (self.size, self.size)

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of vehicle-frame points; may fall outside ``[0, size)``."""
        half = self.half_extent_m
        return (
            np.floor((half - np.asarray(x)) / self.resolution_m).astype(np.int64),
            np.floor((half - np.asarray(y)) / self.resolution_m).astype(np.int64),
        )

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """``(H, W)`` arrays of the x and y of every cell centre, metres."""
        half = self.half_extent_m
        offsets = half - (np.arange(self.size) + 0.5) * self.resolution_m
        return np.meshgrid(offsets, offsets, indexing="ij")


__all__ = [
    "DYNAMIC_OTHER_MPS",
    "FREE_SPACE_OPTIONS",
    "DYNAMIC_VEHICLE_MPS",
    "EGO_FOOTPRINT_X_M",
    "EGO_FOOTPRINT_Y_M",
    "Cell",
    "GridSpec",
]
