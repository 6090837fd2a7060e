"""Image Similarity (Birk & Carpin's picture distance) of occupancy maps, in cells.

Both maps are thresholded into free / unknown / occupied (``classify_occupancy`` in
:mod:`dynocc.metrics.occupancy`). For a class ``c`` with non-empty cell sets ``A_c`` and
``B_c`` in the two maps::

    d(A, B, c) = mean over a in A_c of  min over b in B_c of |a - b|_1
    IS         = sum over the three classes of  d(A, B, c) + d(B, A, c)

Lower is better; the value is symmetric in the two maps. What a missing class costs is a
rule (``missing_rule``); see ``docs/method.md``, "Metrics":

* ``"reference"`` (the default; the public Occupancy-Grid-Metrics code behind the paper's
  numbers): each direction's term of a class is ``H + W`` whenever *either* map has no cell
  of that class. A class missing from one map costs ``2 (H + W)``, and so does a class
  missing from both. Identical maps score 0 only when they hold all three classes.
* ``"once"`` (dynocc's earlier rule, kept as an option): a class present in exactly one map
  costs ``H + W`` once (for both directions together); a class absent from both costs 0.

The two rules agree whenever every class is present in both maps. The nearest-cell
distances come from exact L1 distance transforms (two raster passes, compiled with numba),
six per pair of maps, with no per-cell Python loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

MISSING_RULES = ("reference", "once")
_REFERENCE, _ONCE = 0, 1


@njit(cache=True)
def _l1_distance_transform(features: np.ndarray) -> np.ndarray:
    """Exact L1 distance to the nearest True cell of ``features (H, W)``: a forward pass
    (from the north and west neighbours) and a backward pass (south and east). Any monotone
    shortest path can be ordered so that each pass adds its part, so two passes are exact.
    ``H + W`` (larger than any distance) where there is no feature."""
    height, width = features.shape
    far = float(height + width)
    out = np.empty((height, width), np.float64)
    for i in range(height):
        for j in range(width):
            if features[i, j]:
                out[i, j] = 0.0
                continue
            value = far
            if i > 0 and out[i - 1, j] + 1.0 < value:
                value = out[i - 1, j] + 1.0
            if j > 0 and out[i, j - 1] + 1.0 < value:
                value = out[i, j - 1] + 1.0
            out[i, j] = value
    for i in range(height - 1, -1, -1):
        for j in range(width - 1, -1, -1):
            value = out[i, j]
            if i < height - 1 and out[i + 1, j] + 1.0 < value:
                value = out[i + 1, j] + 1.0
            if j < width - 1 and out[i, j + 1] + 1.0 < value:
                value = out[i, j + 1] + 1.0
            out[i, j] = value
    return out


@njit(cache=True)
def _image_similarity_classes(a: np.ndarray, b: np.ndarray, penalty: float, rule: int) -> float:
    """IS of two ``(H, W)`` uint8 class maps (codes 0, 1, 2)."""
    total = 0.0
    for c in range(3):
        in_a = a == c
        in_b = b == c
        count_a = np.count_nonzero(in_a)
        count_b = np.count_nonzero(in_b)
        if count_a == 0 or count_b == 0:
            if rule == _REFERENCE:
                total += 2.0 * penalty
            elif count_a != count_b:
                total += penalty
            continue
        to_b = _l1_distance_transform(in_b)
        to_a = _l1_distance_transform(in_a)
        sum_a = 0.0
        sum_b = 0.0
        for i in range(a.shape[0]):
            for j in range(a.shape[1]):
                if in_a[i, j]:
                    sum_a += to_b[i, j]
                if in_b[i, j]:
                    sum_b += to_a[i, j]
        total += sum_a / count_a + sum_b / count_b
    return total


def l1_distance_transform(features: np.ndarray) -> np.ndarray:
    """Exact L1 (taxicab) distance, in cells, from every cell of ``features (H, W)`` bool to
    the nearest True cell; ``(H, W)`` float64, 0 on the features, ``inf`` everywhere when
    there is none."""
    features = np.ascontiguousarray(features, dtype=bool)
    if features.ndim != 2:
        raise ValueError(f"features must be (H, W), got {features.shape}")
    if not features.any():
        return np.full(features.shape, np.inf)
    return _l1_distance_transform(features)


def image_similarity_of_classes(
    a: np.ndarray,
    b: np.ndarray,
    missing_rule: str = "reference",
    missing_penalty: float | None = None,
) -> float:
    """IS of two ``(H, W)`` class maps (``FREE``, ``UNKNOWN``, ``OCCUPIED`` codes) under
    ``missing_rule``; ``missing_penalty`` (default ``H + W``) is the cost of one missing
    class-direction (``"reference"``) or of one class present in one map only (``"once"``)."""
    if missing_rule not in MISSING_RULES:
        raise ValueError(f"missing_rule must be one of {MISSING_RULES}, got {missing_rule!r}")
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim != 2 or a.shape != b.shape:
        raise ValueError(f"expected two (H, W) maps of equal shape, got {a.shape}, {b.shape}")
    for name, classes in (("a", a), ("b", b)):
        if classes.size and not (
            np.issubdtype(classes.dtype, np.integer) and classes.min() >= 0 and classes.max() <= 2
        ):
            raise ValueError(
                f"{name} must hold the class codes 0, 1, 2 (integers), got {classes.dtype}"
            )
    a = np.ascontiguousarray(a, dtype=np.uint8)
    b = np.ascontiguousarray(b, dtype=np.uint8)
    penalty = float(sum(a.shape)) if missing_penalty is None else float(missing_penalty)
    rule = _REFERENCE if missing_rule == "reference" else _ONCE
    return float(_image_similarity_classes(a, b, penalty, rule))


__all__ = ["MISSING_RULES", "image_similarity_of_classes", "l1_distance_transform"]
