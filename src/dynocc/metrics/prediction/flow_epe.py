"""Flow end-point error: how far, in metres, the forecast's per-step motion of the moving
road users is from their true motion.

Per predicted frame ``k``, over the cells ``M_k`` that are truly moving (``D_k``), belong to a
labelled object (``object_id >= 0``) and have a known true flow
(:class:`dynocc.metrics.context.MetricContext`):

    flow_epe_k = (1 / |M_k|) Σ_M ‖f_pred − f_true‖₂

with ``f`` the backward flow ``(dx, dy)`` (metres, frame ``k``'s vehicle axes, from where the
point is at ``k`` to where it was at ``k − 1``). NaN (not applicable) when the forecast has
no flow (it moves nothing but the ego), the window's store has no motion labels, or ``M_k``
is empty. See ``docs/method.md``, "Metrics".
"""

from __future__ import annotations

from dynocc.metrics.prediction._base import ContextMetric
from dynocc.registry import register


@register("metric", "flow_epe")
class FlowEndPointError(ContextMetric):
    """End-point error of the forecast backward flow on the labelled moving cells."""

    label = "flow EPE (m)"
    description = "flow end-point error"
    table_label = "flow EPE (m)"
    short_name = "epe"
    digits = 3
    order = 90

    def context_values(self, pred_p, target_p, context):
        import torch

        from dynocc.metrics.context import region_mean

        if context.pred_flow is None or context.true_flow is None or context.object_id is None:
            return torch.full(
                pred_p.shape[:-2], torch.nan, dtype=torch.float64, device=pred_p.device
            )
        known = torch.isfinite(context.true_flow).all(dim=-3)
        cells = (context.moving > 0.5) & (context.object_id >= 0) & known
        error = torch.linalg.vector_norm(context.pred_flow - context.true_flow, dim=-3)
        values = region_mean(error, cells)
        labelled = context.motion_labels.to(device=values.device, dtype=torch.bool)
        return torch.where(labelled[:, None], values, torch.nan)


__all__ = ["FlowEndPointError"]
