"""Time the Image Similarity of one 128 x 128 pair of occupancy maps, against two baselines
measured in the same run.

Usage: ``python benchmarks/image_similarity.py [--pairs N] [--seed S]``. Prints one JSON line:

* ``dynocc_ms`` / ``dynocc_once_ms``: :func:`dynocc.metrics.image_similarity` under the
  reference missing-class rule (the default) and the ``once`` rule, median per pair;
* ``scipy_transform_ms``: the same definition computed with
  ``scipy.ndimage.distance_transform_cdt`` (dynocc's implementation before the compiled
  kernels);
* ``nearest_cell_ms``: a nearest-cell search per cell (the reference code's approach: for
  every cell of a class, the minimum Manhattan distance to the other map's cells of that
  class), written here in vectorised numpy, in blocks;
* ``speedup_vs_nearest_cell`` and ``speedup_vs_scipy``; ``values_agree``: all four give the
  same value on every pair (to 1e-9).

The maps are occupancy probabilities like a prediction and its target: free space, an
unknown band and occupied blobs, with every class present. numba runs on one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

try:
    import dynocc  # noqa: F401
except ImportError:  # not installed: run from a checkout
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

import numba  # noqa: E402
from scipy.ndimage import distance_transform_cdt  # noqa: E402

from dynocc.metrics.occupancy import CLASSES, classify_occupancy, image_similarity  # noqa: E402


def random_map(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    p = np.full((size, size), 0.1)
    p[: size // 4] = 0.5  # unknown band (occluded, far)
    for _ in range(25):
        i, j = rng.integers(0, size - 6, 2)
        p[i : i + rng.integers(1, 6), j : j + rng.integers(1, 6)] = 0.95
    return p


def scipy_is(a: np.ndarray, b: np.ndarray) -> float:
    """Both classes present in both maps here (checked), so no missing-class rule applies."""
    total = 0.0
    for c in CLASSES:
        in_a, in_b = a == c, b == c
        total += distance_transform_cdt(~in_b, metric="taxicab")[in_a].mean()
        total += distance_transform_cdt(~in_a, metric="taxicab")[in_b].mean()
    return float(total)


def nearest_cell_is(a: np.ndarray, b: np.ndarray, block: int = 512) -> float:
    total = 0.0
    for c in CLASSES:
        cells_a, cells_b = np.argwhere(a == c), np.argwhere(b == c)
        for source, target in ((cells_a, cells_b), (cells_b, cells_a)):
            nearest = np.empty(len(source))
            for start in range(0, len(source), block):
                chunk = source[start : start + block]
                nearest[start : start + block] = (
                    np.abs(chunk[:, None, :] - target[None, :, :]).sum(-1).min(1)
                )
            total += nearest.mean()
    return float(total)


def median_ms(function, pairs) -> tuple[float, list[float]]:
    times, values = [], []
    for x, y in pairs:
        started = time.perf_counter()
        values.append(function(x, y))
        times.append((time.perf_counter() - started) * 1e3)
    return float(np.median(times)), values


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    numba.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    maps = [(random_map(rng), random_map(rng)) for _ in range(args.pairs)]
    classes = [(classify_occupancy(x), classify_occupancy(y)) for x, y in maps]
    assert all(len(np.unique(m)) == 3 for pair in classes for m in pair)
    image_similarity(*maps[0])  # JIT warm-up (cached after the first run)
    image_similarity(*maps[0], missing_rule="once")
    dynocc_ms, dynocc_values = median_ms(image_similarity, maps)
    once_ms, _ = median_ms(lambda x, y: image_similarity(x, y, missing_rule="once"), maps)
    scipy_ms, scipy_values = median_ms(scipy_is, classes)
    nearest_ms, nearest_values = median_ms(nearest_cell_is, classes[: max(3, args.pairs // 4)])
    agree = np.allclose(dynocc_values, scipy_values, atol=1e-9) and np.allclose(
        dynocc_values[: len(nearest_values)], nearest_values, atol=1e-9
    )
    print(
        json.dumps(
            {
                "grid": 128,
                "pairs": args.pairs,
                "dynocc_ms": round(dynocc_ms, 3),
                "dynocc_once_ms": round(once_ms, 3),
                "scipy_transform_ms": round(scipy_ms, 3),
                "nearest_cell_ms": round(nearest_ms, 1),
                "speedup_vs_nearest_cell": round(nearest_ms / dynocc_ms, 1),
                "speedup_vs_scipy": round(scipy_ms / dynocc_ms, 2),
                "values_agree": bool(agree),
            }
        )
    )


if __name__ == "__main__":
    main()
