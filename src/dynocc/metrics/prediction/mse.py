"""MSE of the occupancy probability: ``mean over cells of (p_pred - p_true)^2`` per
predicted frame; the headline number averages it over steps and sequences (the paper
shows it x 1e-2). See ``docs/method.md``, "Metrics"."""

from __future__ import annotations

from dynocc.metrics.prediction._base import CellMeanMetric
from dynocc.registry import register


@register("metric", "mse")
class MeanSquaredError(CellMeanMetric):
    """Squared error of the occupancy probability over every cell. The validation MSE
    (``val/mse``, its batch mean in the training dtype) picks the predictors' checkpoints."""

    label = "MSE"
    description = "MSE of the occupancy probability"
    table_label = "MSE ×1e-2"
    short_name = "mse"
    scale = 1e2
    digits = 3
    order = 10

    def cell_values(self, pred_p, target_p, dynamic_mask=None):
        return (pred_p - target_p) ** 2


def mse_per_step(pred_p, target_p):
    """Mean over the cells (last two axes) of ``(pred_p - target_p)^2``.

    Args:
        pred_p, target_p: ``(..., H, W)`` occupancy probabilities (numpy or torch, same type).

    Returns ``(...)``: e.g. ``(B, S, H, W) -> (B, S)``; numpy float64, or a torch tensor of
    the inputs' dtype and device.
    """
    return MeanSquaredError().per_step(pred_p, target_p, None)


__all__ = ["MeanSquaredError", "mse_per_step"]
