"""Moving soft-IoU: how well the forecast puts the moving road users where they are, and
nowhere else they were.

Per predicted frame ``k`` (step ``s = 1 .. S``), over the region ``R_k = D_k ∪ G_k`` (the true
moving cells and the last observed frame's moving cells carried into frame ``k`` by the
recorded ego motion, where a copy leaves its ghost;
:class:`dynocc.metrics.context.MetricContext`):

    moving_soft_iou_k = Σ_R p·D / (Σ_R p + Σ_R D − Σ_R p·D)

with ``p`` the predicted occupancy probability and ``D`` the 0 / 1 indicator of the true
moving cells. NaN (not applicable) when ``R_k`` is empty; 0 when ``R_k`` holds neither a
true mover nor any predicted occupancy (0 / 0). A perfect mover (``p = D``) scores 1; a copy
that stands still scores about the overlap of the old and new positions, since its ghost
cells (``p`` high, ``D`` 0) enlarge the union. The summary averages the frames whose ``R_k``
is not empty. See ``docs/method.md``, "Metrics".
"""

from __future__ import annotations

from dynocc.metrics.prediction._base import ContextMetric
from dynocc.registry import register


@register("metric", "moving_soft_iou")
class MovingSoftIoU(ContextMetric):
    """Soft-IoU of the forecast against the true moving cells, over movers and ghost."""

    label = "moving soft-IoU"
    description = "soft-IoU of the moving cells"
    short_name = "msiou"
    digits = 3
    higher_is_better = True
    order = 40

    def context_values(self, pred_p, target_p, context):
        from dynocc.metrics.context import soft_iou

        return soft_iou(pred_p, context.moving, context.moving_region())


__all__ = ["MovingSoftIoU"]
