"""Moving MSE: the squared error of the occupancy probability over the moving road users,
where they are and where a copy leaves their ghost.

Per predicted frame ``k``, over ``R_k = D_k ∪ G_k``
(:class:`dynocc.metrics.context.MetricContext`):

    moving_mse_k = (1 / |R_k|) Σ_R (p_pred − p_true)²

NaN (not applicable) when ``R_k`` is empty. Unlike the paper's dynamic MSE (the true
moving cells only, averaged over every cell), it counts the ghost as well as the miss. See
``docs/method.md``, "Metrics".
"""

from __future__ import annotations

from dynocc.metrics.prediction._base import ContextMetric
from dynocc.registry import register


@register("metric", "moving_mse")
class MovingMeanSquaredError(ContextMetric):
    """MSE of the occupancy probability over the true moving cells and the ghost."""

    label = "moving MSE"
    description = "MSE on moving cells and ghosts"
    table_label = "moving MSE ×1e-2"
    short_name = "mmse"
    scale = 1e2
    digits = 3
    order = 60

    def context_values(self, pred_p, target_p, context):
        from dynocc.metrics.context import region_mean

        return region_mean((pred_p - target_p) ** 2, context.moving_region())


__all__ = ["MovingMeanSquaredError"]
