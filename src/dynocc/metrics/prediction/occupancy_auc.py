"""Occupancy PR-AUC: the area under the interpolated precision-recall curve of the
forecast's occupancy probability as a classifier of the target frame's occupied cells, over
the cells the target frame observed.

Per predicted frame ``k``, over the observed cells ``O_k`` (target SGM FREE or OCCUPIED) with
the positives ``y`` = OCCUPIED (:class:`dynocc.metrics.context.MetricContext`), at the 100
thresholds ``τ_i = i / 100``, ``i = 0 .. 99``, a cell predicted positive when ``p ≥ τ_i``:

    recall_i    = TP_i / (TP_i + FN_i)
    precision_i = TP_i / (TP_i + FP_i)              (0 when nothing is predicted positive)
    prec*_i     = max over j with recall_j ≥ recall_i of precision_j      (interpolated)
    occupancy_auc_k = Σ_i (recall_i − recall_{i+1}) · prec*_i,   recall_100 = 0

i.e. the recalls sorted from 0 upwards with each step weighted by its interpolated
precision. NaN (not applicable) when ``O_k`` holds no occupied cell. A perfect classifier
(``p = 1`` on the occupied cells, ``p < 0.01`` elsewhere) scores 1; a constant ``p`` scores
the base rate ``Σ_O y / |O_k|``. Computed with one histogram of ``p`` into the 100 threshold
bins per frame (``O(H W)``). See ``docs/method.md``, "Metrics".
"""

from __future__ import annotations

from dynocc.metrics.prediction._base import ContextMetric
from dynocc.registry import register

#: Thresholds ``τ_i = i / THRESHOLDS``, ``i = 0 .. THRESHOLDS - 1``.
THRESHOLDS = 100


def pr_auc(pred_p, positive, region):
    """Interpolated PR-AUC per map (module doc): ``(..., H, W)`` float64 torch probabilities,
    0 / 1 positives and a bool region -> ``(...)`` float64, NaN where the region has no
    positive."""
    import torch

    lead = pred_p.shape[:-2]
    p = pred_p.reshape(-1, pred_p.shape[-2] * pred_p.shape[-1])
    region = region.reshape(p.shape).to(torch.float64)
    positive = (positive.reshape(p.shape) > 0.5).to(torch.float64) * region
    negative = region - positive
    boundaries = torch.arange(1, THRESHOLDS, dtype=torch.float64, device=p.device) / THRESHOLDS
    # bin b: the number of thresholds τ_1 .. τ_99 at or below p, so p >= τ_i iff b >= i
    bins = torch.bucketize(p.contiguous(), boundaries, right=True)
    counts = p.new_zeros((p.shape[0], THRESHOLDS))
    true_positive = _at_or_above(counts.scatter_add(1, bins, positive))
    false_positive = _at_or_above(counts.scatter_add(1, bins, negative))
    positives = true_positive[:, :1]
    recall = true_positive / positives.clamp_min(1.0)
    predicted = true_positive + false_positive
    precision = torch.where(predicted > 0, true_positive / predicted.clamp_min(1.0), 0.0)
    interpolated = torch.cummax(precision, dim=1).values  # lower τ: higher recall
    width = recall - torch.cat([recall[:, 1:], recall.new_zeros((recall.shape[0], 1))], dim=1)
    area = (width * interpolated).sum(dim=1)
    return torch.where(positives[:, 0] > 0, area, torch.nan).reshape(lead)


def _at_or_above(per_bin):
    """``(N, 100)`` counts per bin -> counts of the bins ``>= i`` (a reverse cumsum)."""
    return per_bin.flip(1).cumsum(1).flip(1)


@register("metric", "occupancy_auc")
class OccupancyAUC(ContextMetric):
    """PR-AUC of the forecast occupancy against the observed occupied cells."""

    label = "occupancy PR-AUC"
    description = "PR-AUC of the observed occupancy"
    short_name = "occ_auc"
    digits = 3
    higher_is_better = True
    order = 70

    def context_values(self, pred_p, target_p, context):
        return pr_auc(pred_p, context.occupied, context.observed > 0.5)


__all__ = ["THRESHOLDS", "OccupancyAUC", "pr_auc"]
