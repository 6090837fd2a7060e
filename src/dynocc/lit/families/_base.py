"""The contract of a predictor family: what :class:`dynocc.lit.predictor.PredictorModule`
delegates to. One file per family in this package registers its class with
``@register("family", "<name>")``; the name is what ``predictor.family`` selects."""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import nn

from dynocc.metrics.occupancy import OCCUPIED_FROM, occupancy_probability
from dynocc.models import build, count_parameters

Batch = dict[str, Any]
LossParts = dict[str, torch.Tensor]


def target_weighted_mean(
    error: torch.Tensor,
    target: torch.Tensor,
    occupied_weight: float,
    valid: torch.Tensor | None = None,
):
    """Mean of ``error (B, T, 2, H, W)`` with every cell whose ``target`` masses are
    occupied (``p >= OCCUPIED_FROM``, the Image Similarity's occupied class) weighted
    ``occupied_weight`` and the others 1 (the weights normalised to mean 1 over the batch).
    ``occupied_weight = 1``: the plain mean. Occupied cells are about 2 % of a grid, so an
    unweighted loss can erase them at little cost. ``valid (B, T, 1, H, W)`` bool: only
    these cells count (None: all); zero, with a graph, when none is valid."""
    if occupied_weight == 1.0 and valid is None:
        return error.mean()
    weights = torch.ones_like(error[:, :, :1])
    if occupied_weight != 1.0:
        occupied = occupancy_probability(target.detach()) >= OCCUPIED_FROM  # (B, T, H, W)
        weights = weights + (float(occupied_weight) - 1.0) * occupied[:, :, None].to(error.dtype)
    if valid is not None:
        weights = weights * valid.to(error.dtype)
    weights = weights.expand_as(error)
    total = weights.sum()
    return (error * weights).sum() / total.clamp(min=1.0)


def loss_cells(batch: Batch) -> torch.Tensor | None:
    """``(B, T - 1, 1, H, W)`` bool, the cells of frames ``1 .. T-1`` the losses count: the
    network batch's ``valid`` (a compensated model with ``predictor.loss_cells: covered``,
    the cells each frame's grid covers in the fixed frame); None (every cell) without it."""
    valid = batch.get("valid")
    return None if valid is None else valid[:, 1:]


class PredictorFamily:
    """Base class of a predictor family (see ``docs/method.md``, "Double-prong prediction",
    for the two training modes).

    Class attributes:
        network: name of the ``nn.Module`` registered as ``"predictor_network"``
            (:mod:`dynocc.models`); its keyword arguments are ``predictor.networks.<family>``.
        reads_masks: whether the family reads the ``mask`` of a batch (the dynamic mask that
            splits its inputs). A family that does not is trained and evaluated with mask
            source None (the data then carry an all-static mask that it never reads).

    An instance lives inside one module and sees its ``hparams`` (``observed``, ``mode``,
    loss weights, ``seed`` ...). Every method gets the module, so that it may read the
    network (``module.model``), the optimiser step (``module.global_step``) or the trainer.
    Batches are :class:`dynocc.lit.predictor_data.SequenceDataset` dicts: ``masses (B, T, 2,
    H, W)``, ``mask`` / ``true_mask (B, T, 1, H, W)``, ``poses (B, T, 4, 4)``.
    """

    network: ClassVar[str]
    reads_masks: ClassVar[bool] = False

    def __init__(self, hparams: Any) -> None:
        self.hparams = hparams

    def build_network(self, **kwargs: Any) -> nn.Module:
        """The family's network, ``build("predictor_network", network, **kwargs)``."""
        return build("predictor_network", self.network, **kwargs)

    def parameter_count(self, model: nn.Module) -> int:
        """Trainable parameters of the family's network."""
        return count_parameters(model)

    def predict_future(self, module: Any, batch: Batch) -> torch.Tensor:
        """``(B, T - observed, 2, H, W)`` masses of frames ``observed .. T-1``, free-running
        after ``observed`` frames (frames ``>= observed`` of the batch are never read).

        A family passes every prediction it returns or scores through
        ``module.residual_output(predicted, batch, first, observed)`` (identity for the
        paper's direct output; the residual head of ``output: residual``)."""
        raise NotImplementedError

    def predict_future_with_flow(
        self, module: Any, batch: Batch
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(masses, flow)``: the :meth:`predict_future` masses (bit for bit) and, for a
        family that forecasts motion, the backward flow ``(B, T - observed, 2, H, W)`` of
        what it moves (dx, dy), metres per frame along the axes of the frame it predicts in
        (a compensated model's fixed frame; the module rotates it into each future frame's),
        ego motion not added, 0 where it moves nothing. None (the default): no motion."""
        return self.predict_future(module, batch), None

    def mode1_loss(self, module: Any, batch: Batch) -> tuple[torch.Tensor, LossParts]:
        """``(loss, parts)`` of mode 1 (t+1, teacher forcing over all frames)."""
        raise NotImplementedError

    def mode2_loss(
        self, module: Any, batch: Batch, training: bool
    ) -> tuple[torch.Tensor, LossParts]:
        """``(loss, parts)`` of mode 2 (recursive after ``observed``); ``training`` is True in
        ``training_step`` (a family may then use scheduled sampling)."""
        raise NotImplementedError

    def head_loss(self, module: Any, predictions: torch.Tensor, batch: Batch) -> LossParts:
        """Mode 1 of a residual model whose loss reads no predictions (Lotter's error
        loss): ``{"head": MAE}`` of its one-step ``predictions (B, T, 2, H, W)`` of frames
        ``1 .. T-1`` through the residual head against those frames, so that the head
        learns in mode 1 too; ``{}`` for the paper's direct output."""
        if not module.residual:
            return {}
        masses = batch["masses"]
        through_head = module.residual_output(predictions[:, 1:], batch, 1, masses.shape[1])
        kind = self.prediction_error
        return {"head": self.error(through_head, masses[:, 1:], kind, loss_cells(batch))}

    @property
    def prediction_error(self) -> str:
        """``"abs"`` or ``"square"``: the error of the losses on predicted masses of the
        families that follow the paper's MAE (``hparams.prediction_error``; ``"abs"`` for
        checkpoints from before the option)."""
        return str(self.hparams.get("prediction_error", "abs"))

    def error(
        self,
        predicted: torch.Tensor,
        target: torch.Tensor,
        kind: str,
        valid: torch.Tensor | None = None,
        occupied_weight: float | None = None,
    ) -> torch.Tensor:
        """The loss of predicted masses against target masses: the mean absolute (``"abs"``)
        or squared (``"square"``) error over the ``valid (B, T, 1, H, W)`` cells (None: all;
        :func:`loss_cells`), occupied target cells weighted ``occupied_weight`` (None:
        ``hparams.occupied_weight``; :func:`target_weighted_mean`)."""
        difference = predicted - target
        error = difference.abs() if kind == "abs" else difference.pow(2)
        if occupied_weight is None:
            occupied_weight = self.hparams.get("occupied_weight", 1.0)
        weight = float(occupied_weight)
        return target_weighted_mean(error, target, weight, valid)

    def training_logs(self, module: Any) -> dict[str, float]:
        """Extra per-step values to log in training (e.g. a scheduled-sampling probability)."""
        return {}


__all__ = ["Batch", "PredictorFamily", "LossParts", "loss_cells", "target_weighted_mean"]
