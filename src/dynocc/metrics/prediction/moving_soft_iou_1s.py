"""Moving soft-IoU 1.0 s ahead: :mod:`dynocc.metrics.prediction.moving_soft_iou` at step
``k = 10`` only (10 frames of 0.1 s after the last observed frame),

    moving_soft_iou_1s = Σ_R p·D / (Σ_R p + Σ_R D − Σ_R p·D)   over R_10 = D_10 ∪ G_10,

NaN at every other step (so a window's mean is its value at 1.0 s) and where ``R_10`` is
empty, or when a window predicts fewer than 10 steps. No per-horizon curve. See
``docs/method.md``, "Metrics".
"""

from __future__ import annotations

from dynocc.metrics.occupancy import FRAME_PERIOD_S
from dynocc.metrics.prediction._base import ContextMetric
from dynocc.registry import register

#: The step 1.0 s ahead (1-based).
ONE_SECOND_STEP = round(1.0 / FRAME_PERIOD_S)


@register("metric", "moving_soft_iou_1s")
class MovingSoftIoUOneSecond(ContextMetric):
    """The moving soft-IoU of the frame 1.0 s ahead."""

    label = "moving soft-IoU at 1.0 s"
    description = "soft-IoU of the moving cells at 1.0 s"
    short_name = "msiou_1s"
    digits = 3
    higher_is_better = True
    per_horizon = False
    order = 50

    def context_values(self, pred_p, target_p, context):
        from dynocc.metrics.context import soft_iou

        index = ONE_SECOND_STEP - 1
        values = soft_iou(pred_p, context.moving, context.moving_region())
        keep = values.new_zeros(values.shape[-1], dtype=bool)
        if index < values.shape[-1]:
            keep[index] = True
        return values.where(keep, float("nan"))


__all__ = ["ONE_SECOND_STEP", "MovingSoftIoUOneSecond"]
