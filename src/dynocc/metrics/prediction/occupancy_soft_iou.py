"""Occupancy soft-IoU: the soft-IoU of the forecast against the target frame's occupied
cells, over the cells the target frame observed.

Per predicted frame ``k``, with ``O_k`` the cells whose target SGM is FREE or OCCUPIED and
``y`` the 0 / 1 indicator of OCCUPIED (:class:`dynocc.metrics.context.MetricContext`):

    occupancy_soft_iou_k = Σ_O p·y / (Σ_O p + Σ_O y − Σ_O p·y)

NaN (not applicable) when ``O_k`` is empty; 0 when it holds neither an occupied cell nor
any predicted occupancy (0 / 0). See ``docs/method.md``, "Metrics".
"""

from __future__ import annotations

from dynocc.metrics.prediction._base import ContextMetric
from dynocc.registry import register


@register("metric", "occupancy_soft_iou")
class OccupancySoftIoU(ContextMetric):
    """Soft-IoU of the forecast against the observed occupied cells."""

    label = "occupancy soft-IoU"
    description = "soft-IoU of the observed occupancy"
    short_name = "occ_siou"
    digits = 3
    higher_is_better = True
    order = 80

    def context_values(self, pred_p, target_p, context):
        from dynocc.metrics.context import soft_iou

        return soft_iou(pred_p, context.occupied, context.observed > 0.5)


__all__ = ["OccupancySoftIoU"]
