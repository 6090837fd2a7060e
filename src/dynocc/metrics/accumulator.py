"""A torchmetrics accumulator of the occupancy prediction metrics over test sequences.

:class:`OccupancyPredictionMetrics` keeps one value per sequence (window) and prediction step
for each metric of :mod:`dynocc.metrics.occupancy`, so that ``compute`` can give the means
per step and overall with their standard errors over sequences. Under DDP the per-sequence
values of all processes are concatenated (``dist_reduce_fx="cat"``).
"""

from __future__ import annotations

import numpy as np
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from dynocc.metrics.occupancy import (
    FREE_BELOW,
    METRIC_NAMES,
    OCCUPIED_FROM,
    dynamic_mse_per_step,
    image_similarity_per_step,
    mse_per_step,
    occupancy_probability,
    summarize,
)
from dynocc.metrics.similarity import MISSING_RULES


class OccupancyPredictionMetrics(Metric):
    """MSE, dynamic MSE and Image Similarity per sequence and step, summarised over sequences.

    Args:
        with_image_similarity: compute the Image Similarity (on CPU numpy, the slow part).
        free_below, occupied_from, missing_penalty, missing_rule: see
            :func:`dynocc.metrics.occupancy.image_similarity` (``missing_rule`` may also be
            set on the instance before ``update``).

    ``update(pred_masses, target_masses, true_mask)``:
        * ``pred_masses``, ``target_masses``: ``(B, S, 2, H, W)`` eOGM masses (m_O, m_F) of the
          S predicted frames of B sequences (any float dtype, any device);
        * ``true_mask``: ``(B, S, H, W)`` (or ``(B, S, 1, H, W)``) ground-truth dynamic mask.
        MSE and dynamic MSE are computed on the inputs' device in float64; each sequence of
        the batch is one sequence of the summary.

    ``compute()`` returns float64 tensors, for each name in ``("mse", "dynamic_mse",
    "image_similarity")`` (the last only when ``with_image_similarity``):
        * ``name``: mean over sequences and steps (scalar);
        * ``name + "_se"``: standard error over sequences of the per-sequence step means;
        * ``name + "_per_step"``: ``(S,)`` means over sequences, step 1 .. S;
        * ``name + "_se_per_step"``: ``(S,)`` standard errors over sequences;
    plus ``"num_sequences"``. Standard errors are NaN with a single sequence (see
    :func:`dynocc.metrics.occupancy.standard_error`). :meth:`per_sequence` gives the raw
    ``(N, S)`` values.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(
        self,
        with_image_similarity: bool = True,
        free_below: float = FREE_BELOW,
        occupied_from: float = OCCUPIED_FROM,
        missing_penalty: float | None = None,
        missing_rule: str = "reference",
        **kwargs,
    ):
        super().__init__(**kwargs)
        self.with_image_similarity = bool(with_image_similarity)
        self.free_below = float(free_below)
        self.occupied_from = float(occupied_from)
        self.missing_penalty = missing_penalty
        self.missing_rule = missing_rule

    @property
    def missing_rule(self) -> str:
        """The Image Similarity's missing-class rule (``MISSING_RULES``)."""
        return self._missing_rule

    @missing_rule.setter
    def missing_rule(self, rule: str) -> None:
        if rule not in MISSING_RULES:
            raise ValueError(f"missing_rule must be one of {MISSING_RULES}, got {rule!r}")
        self._missing_rule = rule
        for name in self.names:
            self.add_state(name, default=[], dist_reduce_fx="cat")

    @property
    def names(self) -> tuple[str, ...]:
        """The metrics this instance accumulates."""
        return METRIC_NAMES if self.with_image_similarity else METRIC_NAMES[:2]

    def update(
        self, pred_masses: torch.Tensor, target_masses: torch.Tensor, true_mask: torch.Tensor
    ) -> None:
        if pred_masses.ndim != 5 or pred_masses.shape[2] != 2:
            raise ValueError(f"pred_masses must be (B, S, 2, H, W), got {tuple(pred_masses.shape)}")
        if tuple(target_masses.shape) != tuple(pred_masses.shape):
            raise ValueError(
                f"target_masses {tuple(target_masses.shape)} != pred_masses {tuple(pred_masses.shape)}"
            )
        if true_mask.ndim == 5 and true_mask.shape[2] == 1:
            true_mask = true_mask[:, :, 0]
        batch, steps, _, height, width = pred_masses.shape
        if tuple(true_mask.shape) != (batch, steps, height, width):
            raise ValueError(f"true_mask must be (B, S, H, W), got {tuple(true_mask.shape)}")
        pred_p = occupancy_probability(pred_masses.detach().to(torch.float64))
        target_p = occupancy_probability(target_masses.detach().to(torch.float64))
        mask = true_mask.detach().to(device=pred_p.device, dtype=torch.float64)
        self.mse.append(mse_per_step(pred_p, target_p).to(self.device))
        self.dynamic_mse.append(dynamic_mse_per_step(pred_p, target_p, mask).to(self.device))
        if self.with_image_similarity:
            values = image_similarity_per_step(
                pred_p,
                target_p,
                self.free_below,
                self.occupied_from,
                self.missing_penalty,
                self.missing_rule,
            )
            self.image_similarity.append(torch.from_numpy(values).to(self.device))

    def per_sequence(self) -> dict[str, torch.Tensor]:
        """``{name: (N, S) float64}``: every accumulated sequence's per-step values."""
        out = {}
        for name in self.names:
            state = getattr(self, name)
            if isinstance(state, list) and not state:
                raise RuntimeError(f"{type(self).__name__}: no sequences accumulated (call update)")
            try:
                out[name] = dim_zero_cat(state)
            except RuntimeError as error:
                raise ValueError(
                    f"{type(self).__name__}: updates with different numbers of steps: {error}"
                ) from error
        return out

    def compute(self) -> dict[str, torch.Tensor]:
        result: dict[str, torch.Tensor] = {}
        for name, values in self.per_sequence().items():
            summary = summarize(values.cpu().numpy())
            result[name] = self._tensor(summary["mean"])
            result[f"{name}_se"] = self._tensor(summary["se"])
            result[f"{name}_per_step"] = self._tensor(summary["mean_per_step"])
            result[f"{name}_se_per_step"] = self._tensor(summary["se_per_step"])
            result["num_sequences"] = torch.tensor(summary["n"], device=self.device)
        return result

    def _tensor(self, value) -> torch.Tensor:
        return torch.as_tensor(np.asarray(value, np.float64), device=self.device)


__all__ = ["OccupancyPredictionMetrics"]
