"""PredNet (Lotter et al.) as a baseline family: one prong on the whole eOGM, no masks.

Mode 1: Lotter's layer-0 error loss with time weights ``w_0 = 0``, ``w_t = 1 / (T - 1)``
(:func:`weighted_layer0_loss`), plus ``full_weight`` x the residual head's one-step MAE for a
compensated model (:meth:`ForecasterFamily.head_loss`). Mode 2: MAE of the recursive predictions against the target
masses over frames ``1 .. T-1``. See ``docs/method.md``, "Double-prong prediction".
"""

from __future__ import annotations

import torch

from dynocc.lit.forecasters._family import Batch, ForecasterFamily, LossParts
from dynocc.registry import register


def time_weights(length: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """``(T,)`` Lotter's layer-0 time weights: 0 at ``t = 0``, ``1 / (T - 1)`` after."""
    weights = torch.full((length,), 1.0 / (length - 1), device=device, dtype=dtype)
    weights[0] = 0.0
    return weights


def weighted_layer0_loss(errors: torch.Tensor) -> torch.Tensor:
    """Batch mean of ``sum_t w_t E0(t)`` from PredNet ``errors (B, T, L)`` (``E0`` the mean
    layer-0 error of :class:`dynocc.models.prednet.PredNet`)."""
    layer0 = errors[..., 0]
    return (layer0 * time_weights(layer0.shape[1], layer0.device, layer0.dtype)).sum(dim=1).mean()


@register("forecaster", "prednet")
class PredNetFamily(ForecasterFamily):
    """Single PredNet on all masses."""

    network = "prednet"

    def predict_future(self, module, batch: Batch) -> torch.Tensor:
        k = int(self.hparams.observed)
        predictions = module.model(batch["masses"], observed=k)["predictions"][:, k:]
        return module.residual_output(predictions, batch, k, k)

    def mode1_loss(self, module, batch: Batch) -> tuple[torch.Tensor, LossParts]:
        out = module.model(batch["masses"], observed=None)
        parts = self.head_loss(module, out["predictions"], batch)
        loss = weighted_layer0_loss(out["errors"])
        return loss + self.hparams.full_weight * parts.get("head", 0.0), parts

    def mode2_loss(self, module, batch: Batch, training: bool) -> tuple[torch.Tensor, LossParts]:
        masses, k = batch["masses"], int(self.hparams.observed)
        predictions = module.model(masses, observed=k)["predictions"][:, 1:]
        predictions = module.residual_output(predictions, batch, 1, k)
        return self.error(predictions, masses[:, 1:], "abs"), {}


__all__ = ["PredNetFamily", "time_weights", "weighted_layer0_loss"]
