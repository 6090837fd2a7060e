"""PredNet (Lotter et al.) as a baseline family: one prong on the whole eOGM, no masks.

Mode 1: Lotter's layer-0 error loss with time weights ``w_0 = 0``, ``w_t = 1 / (T - 1)``
(:func:`weighted_layer0_loss`; over the covered cells only for a compensated model with
``loss_cells: covered``, :func:`layer0_errors`), plus ``full_weight`` x the residual head's one-step MAE for a
compensated model (:meth:`PredictorFamily.head_loss`). Mode 2: MAE of the recursive predictions against the target
masses over frames ``1 .. T-1``. See ``docs/method.md``, "Double-prong prediction".
"""

from __future__ import annotations

import torch

from dynocc.lit.families._base import Batch, LossParts, PredictorFamily, loss_cells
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


def layer0_errors(
    predictions: torch.Tensor, inputs: torch.Tensor, valid: torch.Tensor | None
) -> torch.Tensor | None:
    """``(B, T, 1)`` layer-0 errors of a teacher-forced PredNet restricted to the ``valid
    (B, T, 1, H, W)`` cells: the mean of ``[relu(Ahat - A), relu(A - Ahat)]`` over channels
    and valid cells, ``predictions`` and ``inputs`` ``(B, T, C, H, W)``; over every cell it
    is the network's own ``errors[..., :1]``. None when ``valid`` is None (use those)."""
    if valid is None:
        return None
    weights = valid.to(predictions.dtype).expand_as(predictions)
    absolute = (predictions - inputs).abs() * weights
    cells = weights.flatten(2).sum(dim=2).clamp(min=1.0)
    return (0.5 * absolute.flatten(2).sum(dim=2) / cells)[..., None]


@register("family", "prednet")
class PredNetFamily(PredictorFamily):
    """Single PredNet on all masses."""

    network = "prednet"

    def predict_future(self, module, batch: Batch) -> torch.Tensor:
        k = int(self.hparams.observed)
        predictions = module.model(batch["masses"], observed=k)["predictions"][:, k:]
        return module.residual_output(predictions, batch, k, k)

    def mode1_loss(self, module, batch: Batch) -> tuple[torch.Tensor, LossParts]:
        out = module.model(batch["masses"], observed=None)
        parts = self.head_loss(module, out["predictions"], batch)
        covered = layer0_errors(out["predictions"], batch["masses"], batch.get("valid"))
        loss = weighted_layer0_loss(out["errors"] if covered is None else covered)
        return loss + self.hparams.full_weight * parts.get("head", 0.0), parts

    def mode2_loss(self, module, batch: Batch, training: bool) -> tuple[torch.Tensor, LossParts]:
        masses, k = batch["masses"], int(self.hparams.observed)
        predictions = module.model(masses, observed=k)["predictions"][:, 1:]
        predictions = module.residual_output(predictions, batch, 1, k)
        kind = self.prediction_error
        return self.error(predictions, masses[:, 1:], kind, loss_cells(batch)), {}


__all__ = ["PredNetFamily", "layer0_errors", "time_weights", "weighted_layer0_loss"]
