"""Dynamic MSE: the ground-truth dynamic mask ``D`` (1 dynamic, 0 else) multiplies the
difference, then the MSE over *all* cells: ``mean((D (p_pred - p_true))^2)`` (the paper
shows it x 1e-3). Static cells contribute 0 but count in the mean (the cell count is
``H * W``, as the paper's definition, not the number of dynamic cells). See
``docs/method.md``, "Metrics"."""

from __future__ import annotations

from dynocc.metrics.prediction._base import CellMeanMetric
from dynocc.registry import register


@register("metric", "dynamic_mse")
class DynamicMeanSquaredError(CellMeanMetric):
    """Squared error of the occupancy probability on the truly dynamic cells, averaged
    over every cell."""

    label = "dynamic MSE"
    description = "MSE on dynamic cells"
    table_label = "dynamic MSE ×1e-3"
    short_name = "dyn_mse"
    scale = 1e3
    digits = 3
    order = 20

    def cell_values(self, pred_p, target_p, dynamic_mask):
        return ((pred_p - target_p) * dynamic_mask) ** 2


def dynamic_mse_per_step(pred_p, target_p, dynamic_mask):
    """Dynamic MSE per map: ``mean over all cells of (D (pred_p - target_p))^2``.

    Args:
        pred_p, target_p: ``(..., H, W)`` occupancy probabilities (numpy or torch).
        dynamic_mask: ``(..., H, W)`` ground-truth dynamic mask (bool or 0/1), same shape.

    Returns ``(...)``: numpy float64, or a torch tensor of the inputs' dtype and device.
    """
    return DynamicMeanSquaredError().per_step(pred_p, target_p, dynamic_mask)


__all__ = ["DynamicMeanSquaredError", "dynamic_mse_per_step"]
