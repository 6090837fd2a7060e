"""The paper's double-prong PredNet: a static and a dynamic prong split by the dynamic mask,
fused by Dempster's rule (:mod:`dynocc.models.double_prong`). See ``docs/method.md``,
"Double-prong prediction".

Mode 1: ``loss = sum_t w_t E0_static(t) + dynamic_weight * sum_t w_t E0_dynamic(t)`` (batch
mean; Lotter's time weights, :func:`dynocc.lit.families.prednet.weighted_layer0_loss`),
plus ``full_weight`` x the MAE of the one-step fused predictions through the residual head
for a compensated model (:meth:`PredictorFamily.head_loss`).
Mode 2: ``loss = full_weight * full + 1 * dynamic``; ``full`` the MAE of the fused masses
against the target masses over frames ``1 .. T-1``, ``dynamic`` the MAE of the dynamic
prong's output against ``masses * true_mask`` over the same frames. With
``prediction_error="square"`` every one of these MAEs is a mean squared error instead.
"""

from __future__ import annotations

import torch

from dynocc.lit.families._base import Batch, LossParts, PredictorFamily, loss_cells
from dynocc.lit.families.prednet import layer0_errors, weighted_layer0_loss
from dynocc.registry import register


@register("family", "double_prong")
class DoubleProngFamily(PredictorFamily):
    """Reads the dynamic mask of each frame (``batch["mask"]``, from the configured source)."""

    network = "double_prong"
    reads_masks = True

    def predict_future(self, module, batch: Batch) -> torch.Tensor:
        k = int(self.hparams.observed)
        fused = module.model(batch["masses"], batch["mask"], observed=k)["fused"][:, k:]
        return module.residual_output(fused, batch, k, k)

    def mode1_loss(self, module, batch: Batch) -> tuple[torch.Tensor, LossParts]:
        out = module.model(batch["masses"], batch["mask"], observed=None)
        errors = {"static": out["errors_static"], "dynamic": out["errors_dynamic"]}
        if batch.get("valid") is not None:  # the layer-0 errors over the covered cells
            static_in, dynamic_in = module.model.split(batch["masses"], batch["mask"])
            inputs = {"static": static_in, "dynamic": dynamic_in}
            errors = {k: layer0_errors(out[k], inputs[k], batch["valid"]) for k in errors}
        parts = {
            "static": weighted_layer0_loss(errors["static"]),
            "dynamic": weighted_layer0_loss(errors["dynamic"]),
            **self.head_loss(module, out["fused"], batch),
        }
        loss = parts["static"] + self.hparams.dynamic_weight * parts["dynamic"]
        return loss + self.hparams.full_weight * parts.get("head", 0.0), parts

    def mode2_loss(self, module, batch: Batch, training: bool) -> tuple[torch.Tensor, LossParts]:
        masses, k = batch["masses"], int(self.hparams.observed)
        target = masses[:, 1:]
        out = module.model(masses, batch["mask"], observed=k)
        fused = module.residual_output(out["fused"][:, 1:], batch, 1, k)
        valid = loss_cells(batch)
        kind = self.prediction_error
        parts = {"full": self.error(fused, target, kind, valid)}
        dynamic_target = target * batch["true_mask"][:, 1:]
        # the dynamic prong's term is not weighted by occupancy (the predecessors' loss)
        parts["dynamic"] = self.error(
            out["dynamic"][:, 1:], dynamic_target, kind, valid, occupied_weight=1.0
        )
        return self.hparams.full_weight * parts["full"] + parts["dynamic"], parts


__all__ = ["DoubleProngFamily"]
