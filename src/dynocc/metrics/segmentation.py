"""Static / dynamic segmentation metrics and the non-learned RGM-threshold baseline.

Definitions (accumulated over every cell of a split, not averaged per frame; see
``docs/method.md``, "Segmentation"): with TP, FP, FN, TN of the dynamic class,
``iou_dynamic = TP / (TP + FP + FN)``, ``iou_static = TN / (TN + FN + FP)`` (the static
class's TP is TN, its FP is FN and its FN is FP), ``iou_mean`` their mean,
``precision_dynamic = TP / (TP + FP)``, ``recall_dynamic = TP / (TP + FN)``; 0 where a
denominator is 0.

Scopes: ``<name>`` over the occupied cells, ``<name>_all_cells`` over every cell (a
non-occupied cell predicted static).

One implementation: :func:`metrics_from_counts` turns confusion counts into the metrics, for
the numpy path (:func:`confusion_counts`, the baseline, ``generate_masks``) and for
:class:`SegmentationScores`, the torchmetrics accumulator of the Lightning module (which sums
the counts across processes under DDP).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torchmetrics import Metric

from dynocc.grids import Cell
from dynocc.store.datasets import SegmentCache, frames_with_valid_rgm, split_segments
from dynocc.store.grids import read_segment_grids

METRIC_NAMES = ("iou_static", "iou_dynamic", "iou_mean", "precision_dynamic", "recall_dynamic")
ALL_CELLS_SUFFIX = "_all_cells"


def merge_scopes(occupied: dict[str, float], all_cells: dict[str, float]) -> dict[str, float]:
    """One dict: the occupied-cell metrics, then the all-cell ones with ``ALL_CELLS_SUFFIX``."""
    return {**occupied, **{f"{k}{ALL_CELLS_SUFFIX}": v for k, v in all_cells.items()}}


def confusion_counts(pred, target, valid=None) -> np.ndarray:
    """``[TP, FP, FN, TN]`` (int64) of the dynamic class over the ``valid`` cells.

    ``pred``, ``target``, ``valid``: bool arrays of one shape (numpy or torch).
    """
    pred, target = _as_bool(pred), _as_bool(target)
    if valid is not None:
        valid = _as_bool(valid)
        pred, target = pred[valid], target[valid]
    tp = int(np.count_nonzero(pred & target))
    fp = int(np.count_nonzero(pred & ~target))
    fn = int(np.count_nonzero(~pred & target))
    tn = int(pred.size - tp - fp - fn)
    return np.array([tp, fp, fn, tn], dtype=np.int64)


def metrics_from_counts(counts) -> dict[str, float]:
    """Metric dict (``METRIC_NAMES``) from ``[TP, FP, FN, TN]`` of the dynamic class."""
    tp, fp, fn, tn = (int(v) for v in counts)

    def ratio(num: int, den: int) -> float:
        return num / den if den > 0 else 0.0

    iou_dynamic = ratio(tp, tp + fp + fn)
    iou_static = ratio(tn, tn + fn + fp)  # static TP = TN, static FP = FN, static FN = FP
    return {
        "iou_static": iou_static,
        "iou_dynamic": iou_dynamic,
        "iou_mean": (iou_static + iou_dynamic) / 2.0,
        "precision_dynamic": ratio(tp, tp + fp),
        "recall_dynamic": ratio(tp, tp + fn),
    }


def segmentation_metrics(pred, target, valid=None) -> dict[str, float]:
    """IoU (static, dynamic, mean), dynamic precision and recall over the ``valid`` cells.

    ``pred``: predicted dynamic cells, ``target``: true dynamic cells, ``valid``: cells to
    score (None: all); bool arrays of one shape, e.g. ``(N, H, W)``.
    """
    return metrics_from_counts(confusion_counts(pred, target, valid))


def best_threshold(
    probability, target, valid=None, bins: int = 200, lowest: float = 0.05, highest: float = 0.95
) -> tuple[float, float]:
    """``(threshold, iou_dynamic)``: the decision threshold on the dynamic probability that
    maximises dynamic IoU of ``probability > threshold`` against ``target`` over the ``valid``
    cells, searched on a ``bins``-step grid over ``[lowest, highest]``.

    Vectorised: with the probabilities of positives and negatives sorted, the positives
    above each candidate give TP, the negatives above it FP, the positives at or below it FN.
    Ties go to the lowest threshold. No dynamic cell: ``(0.5, 0.0)``.
    """
    probability = np.asarray(_as_numpy(probability), np.float64)
    target = _as_bool(target)
    if valid is not None:
        keep = _as_bool(valid)
        probability, target = probability[keep], target[keep]
    if not target.any():
        return 0.5, 0.0
    edges = np.linspace(lowest, highest, bins + 1)
    positives = np.sort(probability[target])
    negatives = np.sort(probability[~target])
    tp = positives.size - np.searchsorted(positives, edges, side="right")
    fp = negatives.size - np.searchsorted(negatives, edges, side="right")
    fn = positives.size - tp
    iou = tp / np.maximum(tp + fp + fn, 1)
    best = int(np.argmax(iou))
    return float(edges[best]), float(iou[best])


def _as_bool(array) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().numpy()
    return np.asarray(array).astype(bool, copy=False)


# ----------------------------------------------------------------------------- the RGM-threshold baseline


def dilate(mask: np.ndarray, cells: int) -> np.ndarray:
    """Binary dilation of ``(..., H, W)`` bool by a ``(2 cells + 1)`` square (Chebyshev ball)."""
    mask = np.asarray(mask, dtype=bool)
    if cells <= 0:
        return mask
    for axis in (-2, -1):  # the square structuring element is separable
        pad = [(0, 0)] * mask.ndim
        pad[axis] = (cells, cells)
        padded = np.pad(mask, pad)
        length = mask.shape[axis]
        grown = np.zeros_like(mask)
        for shift in range(2 * cells + 1):
            grown |= np.take(padded, np.arange(shift, shift + length), axis=axis)
        mask = grown
    return mask


def rgm_threshold_masks(sgm, rgm_channels, dilation: int = 0) -> np.ndarray:
    """Non-learned baseline: dynamic = OCCUPIED and any RGM channel is 1 (after dilation).

    Args:
        sgm: ``(..., H, W)`` uint8 ``Cell`` classes.
        rgm_channels: ``(..., K, H, W)`` 0/1 residual maps (K >= 1).
        dilation: grow each RGM by this many cells (square neighbourhood) first.

    Returns:
        ``(..., H, W)`` bool dynamic mask.
    """
    sgm = _as_numpy(sgm)
    changed = _as_numpy(rgm_channels) > 0
    if changed.ndim < 3 or changed.shape[-2:] != sgm.shape[-2:]:
        raise ValueError(f"rgm_channels {changed.shape} must be (..., K, H, W) for sgm {sgm.shape}")
    changed = dilate(changed, dilation).any(axis=-3)
    return changed & (sgm == Cell.OCCUPIED)


def threshold_baseline_metrics(
    store_dir: Path | str,
    split: str,
    rgm_offsets: list[int],
    dilation: int = 0,
    max_frames: int | None = None,
    seed: int = 0,
) -> dict[str, float]:
    """Metrics of :func:`rgm_threshold_masks` over the frames of ``split`` that the segmenter
    sees (the same selection, :func:`dynocc.store.datasets.frames_with_valid_rgm`). Keys:
    ``METRIC_NAMES`` over occupied cells, and the same with ``_all_cells`` over all cells."""
    if not rgm_offsets:
        raise ValueError("the threshold baseline needs at least one RGM offset")
    _, files, _ = split_segments(store_dir, split)
    channels, index = frames_with_valid_rgm(files, [int(k) for k in rgm_offsets], max_frames, seed)
    segments = SegmentCache(lambda segment: read_segment_grids(files[segment]), capacity=1)
    occupied_counts = np.zeros(4, dtype=np.int64)
    all_counts = np.zeros(4, dtype=np.int64)
    for segment, frame in index:  # in file and frame order: one segment in memory at a time
        grids = segments[segment]
        sgm, dynamic = grids.sgm[frame], grids.dynamic_mask[frame]
        pred = rgm_threshold_masks(sgm, grids.rgm[frame, channels[segment]], dilation)
        occupied_counts += confusion_counts(pred, dynamic, sgm == Cell.OCCUPIED)
        all_counts += confusion_counts(pred, dynamic)
    return merge_scopes(metrics_from_counts(occupied_counts), metrics_from_counts(all_counts))


def _as_numpy(array) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        return array.detach().cpu().numpy()
    return np.asarray(array)


class SegmentationScores(Metric):
    """torchmetrics accumulator of the dynamic class's ``[TP, FP, FN, TN]``; ``compute()``
    returns :func:`metrics_from_counts` as float32 tensors on the counts' device. ``update(pred, target)`` takes bool
    (or 0/1) tensors of one shape, already restricted to the scored cells."""

    full_state_update = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("counts", default=torch.zeros(4, dtype=torch.int64), dist_reduce_fx="sum")

    def update(self, pred: torch.Tensor, target: torch.Tensor) -> None:
        pred, target = pred.bool(), target.bool()
        tp = torch.count_nonzero(pred & target)
        fp = torch.count_nonzero(pred & ~target)
        fn = torch.count_nonzero(~pred & target)
        tn = pred.numel() - tp - fp - fn
        self.counts += torch.stack((tp, fp, fn, tn)).to(self.counts)

    def compute(self) -> dict[str, torch.Tensor]:
        values = metrics_from_counts(self.counts.cpu().tolist())
        return {
            k: torch.tensor(v, dtype=torch.float32, device=self.counts.device)
            for k, v in values.items()
        }


__all__ = [
    "ALL_CELLS_SUFFIX",
    "METRIC_NAMES",
    "SegmentationScores",
    "best_threshold",
    "confusion_counts",
    "dilate",
    "merge_scopes",
    "metrics_from_counts",
    "rgm_threshold_masks",
    "segmentation_metrics",
    "threshold_baseline_metrics",
]
