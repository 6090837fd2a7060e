"""Precision and recall of a ground segmentation, overall and by the surface the returns lie on.

The surfaces are :class:`dynocc.data.frame.Surface` values (``ROAD``, ``SIDEWALK`` for
sidewalks and curbs, ``TERRAIN``; ``NONE`` for returns that are not ground). A true ground
return carries its own surface. A false positive (a return called ground that is not) has
none, so it is charged to the surface of the cell it falls in: the surface most of that
cell's true ground returns lie on, on a square grid of ``cell_m`` cells in the grid
convention of :mod:`dynocc.grids`. A false positive in a cell without ground returns (a wall
base with its sidewalk hidden, say) is charged to no surface; it still counts overall.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dynocc.data.frame import Surface

#: Surfaces scored separately, by their names in the metrics.
SCORED_SURFACES = {
    "road": Surface.ROAD,
    "sidewalk_and_curb": Surface.SIDEWALK,
    "terrain": Surface.TERRAIN,
}
_NUM_SURFACES = len(Surface)


@njit(cache=True)
def _confusion_kernel(points, predicted, surface, half_extent_m, cell_m, n, num_surfaces):
    num = points.shape[0]
    cell = np.full(num, -1, np.int64)
    votes = np.zeros((n * n, num_surfaces), np.int64)
    counts = np.zeros((num_surfaces, 3), np.int64)
    inv = 1.0 / cell_m
    for k in range(num):
        x = points[k, 0]
        y = points[k, 1]
        if not (abs(x) < half_extent_m and abs(y) < half_extent_m):
            continue
        c = min(int((half_extent_m - x) * inv), n - 1) * n + min(
            int((half_extent_m - y) * inv), n - 1
        )
        cell[k] = c
        kind = surface[k]
        if kind != 0:
            votes[c, kind] += 1
            counts[kind, 0 if predicted[k] else 2] += 1
    for k in range(num):
        c = cell[k]
        if c >= 0 and surface[k] == 0 and predicted[k]:
            # The prevailing ground surface of the cell (0 = NONE where it has no ground).
            best = 0
            most = 0
            for kind in range(1, num_surfaces):
                if votes[c, kind] > most:
                    most = votes[c, kind]
                    best = kind
            counts[best, 1] += 1
    return counts


def surface_confusion(
    points: np.ndarray,
    predicted: np.ndarray,
    surface: np.ndarray,
    half_extent_m: float,
    cell_m: float = 1.0 / 3.0,
) -> np.ndarray:
    """Counts ``(len(Surface), 3)`` int64 of true positives, false positives and false
    negatives per surface (row = :class:`Surface` value; row ``NONE`` holds the false
    positives charged to no surface, see the module doc), over the returns with
    ``|x|, |y| < half_extent_m``.

    Args:
        points: ``(N, 3)`` vehicle-frame returns, metres.
        predicted: ``(N,)`` bool, the segmentation's ground flags.
        surface: ``(N,)`` int, :class:`Surface` of each return (``NONE`` = not ground).
        half_extent_m, cell_m: the scored square and the cell that attributes false
            positives, metres.
    """
    surface = np.asarray(surface)
    if surface.size and (surface.min() < 0 or surface.max() >= _NUM_SURFACES):
        raise ValueError(f"surface values must be Surface values 0..{_NUM_SURFACES - 1}")
    n = int(np.ceil(2.0 * half_extent_m / cell_m - 1e-9))
    return _confusion_kernel(
        np.ascontiguousarray(points, np.float32),
        np.ascontiguousarray(predicted, np.bool_),
        np.ascontiguousarray(surface, np.int8),
        float(half_extent_m),
        float(cell_m),
        n,
        _NUM_SURFACES,
    )


def precision_recall_by_surface(counts: np.ndarray) -> dict:
    """Metrics of :func:`surface_confusion` counts (summed over frames): per scored surface
    ``precision``, ``recall`` (None without predictions / ground returns) and ``returns``
    (its true ground returns), and ``unattributed_false_positives``."""
    counts = np.asarray(counts, np.int64)
    scores: dict = {}
    for name, value in SCORED_SURFACES.items():
        tp, fp, fn = (int(v) for v in counts[value])
        scores[name] = {
            "precision": round(tp / (tp + fp), 5) if tp + fp else None,
            "recall": round(tp / (tp + fn), 5) if tp + fn else None,
            "returns": tp + fn,
        }
    scores["unattributed_false_positives"] = int(counts[Surface.NONE, 1])
    return scores
