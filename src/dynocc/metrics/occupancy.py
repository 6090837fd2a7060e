"""Occupancy prediction metrics' shared parts: the occupancy probability, the Image
Similarity, standard errors and summaries over sequences.

The metrics themselves are plug-ins, one file each in :mod:`dynocc.metrics.prediction`
(definitions in ``docs/method.md``, "Metrics"), all over the predicted frames (15 of the
non-overlapping 20-frame test windows):

* ``p = 0.5 m_O + 0.5 (1 - m_F)``, the occupancy probability of eOGM masses
  (:func:`occupancy_probability`, which calls the project's numpy / torch versions).
* **MSE**: ``mean over cells of (p_pred - p_true)^2``, per predicted frame (step); the
  headline number averages it over steps and sequences (paper: x 1e-2).
* **Dynamic MSE**: the ground-truth dynamic mask ``D`` (1 dynamic, 0 else) multiplies the
  difference, then the MSE over *all* cells: ``mean((D (p_pred - p_true))^2)`` (paper: x 1e-3).
* **Image Similarity** (Birk & Carpin), in cells, lower is better: see
  :func:`image_similarity`.

Shapes: a probability map is ``(H, W)``; a sequence of predicted frames is ``(S, H, W)``
(S steps, step ``s`` = 1 .. S is ``s * 0.1`` s ahead at 10 Hz, :func:`horizon_seconds`); a
batch is ``(B, S, H, W)``. The ``*_per_step`` functions reduce the last two (cell) axes
and keep every leading axis, so ``(B, S, H, W) -> (B, S)``: one value per sequence and step.
A "sequence" is one evaluation window; standard errors are over sequences
(:func:`standard_error`, :func:`summarize`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dynocc.grids.evidential import occupancy_probability as _occupancy_probability_numpy
from dynocc.metrics.similarity import (
    image_similarity_of_classes,
    l1_distance_transform,
)

#: Class codes of :func:`classify_occupancy`.
FREE, UNKNOWN, OCCUPIED = 0, 1, 2
CLASSES = (FREE, UNKNOWN, OCCUPIED)
#: ``p < FREE_BELOW`` is free, ``p >= OCCUPIED_FROM`` occupied, the rest unknown.
FREE_BELOW = 0.20
OCCUPIED_FROM = 0.85
#: Seconds between frames (10 Hz LiDAR).
FRAME_PERIOD_S = 0.1


def is_torch(x: Any) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch)."""
    return type(x).__module__.startswith("torch")


def occupancy_probability(masses):
    """``p = 0.5 m_O + 0.5 (1 - m_F)`` of masses ``(..., 2, H, W)`` -> ``(..., H, W)``.

    numpy input goes to :func:`dynocc.grids.evidential.occupancy_probability` (channel axis
    ``-3``); a torch tensor keeps its device and dtype (the same formula, differentiable).
    """
    if is_torch(masses):
        if masses.ndim < 3 or masses.shape[-3] != 2:
            raise ValueError(f"masses must be (..., 2, H, W), got {tuple(masses.shape)}")
        return 0.5 * masses[..., 0, :, :] + 0.5 * (1.0 - masses[..., 1, :, :])
    return _occupancy_probability_numpy(np.asarray(masses), axis=-3)


def check_same_shape(*arrays) -> None:
    """ValueError unless every array has the same shape ``(..., H, W)`` (at least 2-D)."""
    shapes = [tuple(a.shape) for a in arrays]
    if any(s != shapes[0] for s in shapes) or len(shapes[0]) < 2:
        raise ValueError(f"expected equal shapes (..., H, W), got {shapes}")


def classify_occupancy(
    p, free_below: float = FREE_BELOW, occupied_from: float = OCCUPIED_FROM
) -> np.ndarray:
    """Threshold probabilities ``(..., H, W)`` into uint8 classes of the same shape:
    :data:`OCCUPIED` (2) where ``p >= occupied_from``, :data:`FREE` (0) where
    ``p < free_below``, :data:`UNKNOWN` (1) otherwise. Torch input is moved to CPU numpy."""
    if not free_below <= occupied_from:
        raise ValueError(f"free_below {free_below} must be <= occupied_from {occupied_from}")
    p = to_numpy(p)
    classes = np.full(p.shape, UNKNOWN, np.uint8)
    classes[p < free_below] = FREE
    classes[p >= occupied_from] = OCCUPIED
    return classes


def manhattan_distance_transform(features: np.ndarray) -> np.ndarray:
    """Exact L1 (taxicab) distance, in cells, from every cell to the nearest feature cell.

    Args:
        features: ``(H, W)`` bool, True on the feature cells.

    Returns ``(H, W)`` float64: ``min over features (k, l) of |i - k| + |j - l|`` (0 on the
    features); ``inf`` everywhere when there is no feature. Two compiled raster passes
    (:func:`dynocc.metrics.similarity.l1_distance_transform`); checked against brute
    force in the tests.
    """
    return l1_distance_transform(features)


def image_similarity(
    pred_p,
    target_p,
    free_below: float = FREE_BELOW,
    occupied_from: float = OCCUPIED_FROM,
    missing_penalty: float | None = None,
    missing_rule: str = "reference",
) -> float:
    """Image Similarity (Birk & Carpin's picture distance) of two ``(H, W)`` probability
    maps, in cells: both are thresholded by :func:`classify_occupancy`, then scored by
    :func:`dynocc.metrics.similarity.image_similarity_of_classes`.

    ``missing_rule``: ``"reference"`` (default, the public code behind the paper's numbers:
    ``H + W`` for each direction of a class that either map lacks) or ``"once"`` (``H + W``
    once for a class present in one map only, 0 for a class absent from both); see
    :mod:`dynocc.metrics.similarity`. ``missing_penalty`` replaces ``H + W``. Torch
    input is moved to CPU numpy.
    """
    a = classify_occupancy(pred_p, free_below, occupied_from)
    b = classify_occupancy(target_p, free_below, occupied_from)
    return image_similarity_of_classes(a, b, missing_rule, missing_penalty)


def image_similarity_per_step(
    pred_p,
    target_p,
    free_below: float = FREE_BELOW,
    occupied_from: float = OCCUPIED_FROM,
    missing_penalty: float | None = None,
    missing_rule: str = "reference",
) -> np.ndarray:
    """:func:`image_similarity` of every map pair: ``(..., H, W) -> (...)`` float64 numpy
    (e.g. ``(B, S, H, W) -> (B, S)``). Torch input is moved to CPU numpy."""
    check_same_shape(pred_p, target_p)
    pred = to_numpy(pred_p)
    target = to_numpy(target_p)
    lead = pred.shape[:-2]
    pred = pred.reshape(-1, *pred.shape[-2:])
    target = target.reshape(-1, *target.shape[-2:])
    values = [
        image_similarity(x, y, free_below, occupied_from, missing_penalty, missing_rule)
        for x, y in zip(pred, target)
    ]
    return np.asarray(values, np.float64).reshape(lead)


def standard_error(values, axis: int = 0) -> np.ndarray | float:
    """Standard error of the mean along ``axis``: ``std(ddof=1) / sqrt(n)``.

    NaN values (not applicable) are left out: ``n`` counts the others, per position of the
    remaining axes. With ``n = 1`` (or 0) sample the standard error is undefined and NaN is
    returned (not 0, which would claim a certain estimate); writers of JSON should map NaN
    to null. Returns a float for 1-D input, else an array without ``axis``.
    """
    values = np.asarray(to_numpy(values), np.float64)
    if np.isnan(values).any():
        result = _nan_standard_error(values, axis)
    elif values.shape[axis] < 2:
        result = np.full(np.delete(values.shape, axis), np.nan) if values.ndim > 1 else np.nan
    else:
        result = np.std(values, axis=axis, ddof=1) / np.sqrt(values.shape[axis])
    return float(result) if np.ndim(result) == 0 else result


def _nan_standard_error(values: np.ndarray, axis: int) -> np.ndarray:
    """:func:`standard_error` over the finite (non-NaN) values only."""
    present = ~np.isnan(values)
    n = present.sum(axis=axis)
    mean = _nan_mean(values, axis)
    deviations = np.where(present, values - np.expand_dims(mean, axis), 0.0)
    variance = (deviations**2).sum(axis=axis) / np.maximum(n - 1, 1)
    return np.where(n >= 2, np.sqrt(variance) / np.sqrt(np.maximum(n, 1)), np.nan)


def _nan_mean(values: np.ndarray, axis: int) -> np.ndarray:
    """Mean over the non-NaN values along ``axis``; NaN where there is none (no warning)."""
    present = ~np.isnan(values)
    n = present.sum(axis=axis)
    total = np.where(present, values, 0.0).sum(axis=axis)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def summarize(per_sequence) -> dict[str, Any]:
    """Means and standard errors over sequences of per-sequence, per-step values.

    Args:
        per_sequence: ``(N, S)`` values of one metric, one row per sequence (window), one
            column per prediction step; NaN where the metric does not apply.

    Returns a dict of:
        ``mean``: float, the mean over sequences of each sequence's mean over steps (equal
            to the mean over sequences and steps when no value is NaN);
        ``se``: float, the standard error over sequences of the per-sequence step means;
        ``mean_per_step``, ``se_per_step``: ``(S,)`` float64 arrays, over sequences;
        ``n``: the number of sequences N.
    NaN values are left out: a sequence's mean is over its other steps, ``mean`` and ``se``
    are over the sequences with a mean, each step's over the sequences with a value there,
    and a mean of no value is NaN. Empty input (N = 0) gives NaN means; fewer than two
    values give NaN standard errors. Without NaN the numbers are those of plain means.
    """
    values = np.asarray(to_numpy(per_sequence), np.float64)
    if values.ndim != 2:
        raise ValueError(f"per_sequence must be (N, S), got {values.shape}")
    n, steps = values.shape
    if np.isnan(values).any():
        sequence_means = _nan_mean(values, axis=1)
        return {
            "mean": float(_nan_mean(sequence_means, axis=0)),
            "se": standard_error(sequence_means),
            "mean_per_step": _nan_mean(values, axis=0),
            "se_per_step": standard_error(values, axis=0),
            "n": int(n),
        }
    sequence_means = values.mean(axis=1) if steps else np.full(n, np.nan)
    return {
        "mean": float(sequence_means.mean()) if n else float("nan"),
        "se": standard_error(sequence_means),
        "mean_per_step": values.mean(axis=0) if n else np.full(steps, np.nan),
        "se_per_step": standard_error(values, axis=0),
        "n": int(n),
    }


def horizon_seconds(num_steps: int, frame_period_s: float = FRAME_PERIOD_S) -> np.ndarray:
    """``(num_steps,)`` seconds ahead of prediction steps 1 .. num_steps (``step * 0.1``)."""
    return np.arange(1, num_steps + 1) * frame_period_s


def to_numpy(x) -> np.ndarray:
    """numpy of ``x``; a torch tensor is detached and moved to the CPU (float16 / bfloat16
    as float32, which numpy has)."""
    if is_torch(x):
        x = x.detach().cpu()
        if x.is_floating_point() and x.element_size() < 4:
            x = x.float()  # float16 / bfloat16: numpy has no bfloat16
        return x.numpy()
    return np.asarray(x)


__all__ = [
    "CLASSES",
    "FREE",
    "FREE_BELOW",
    "FRAME_PERIOD_S",
    "OCCUPIED",
    "OCCUPIED_FROM",
    "UNKNOWN",
    "check_same_shape",
    "classify_occupancy",
    "horizon_seconds",
    "image_similarity",
    "image_similarity_per_step",
    "is_torch",
    "manhattan_distance_transform",
    "occupancy_probability",
    "standard_error",
    "summarize",
    "to_numpy",
]
