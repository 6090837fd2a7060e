"""A torchmetrics accumulator of the occupancy prediction metrics over test sequences.

:class:`OccupancyPredictionMetrics` keeps one value per sequence (window) and prediction step
for each metric of :mod:`dynocc.metrics.prediction`, so that ``compute`` can give the means
per step and overall with their standard errors over sequences. Under DDP the per-sequence
values of all processes are concatenated (``dist_reduce_fx="cat"``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from dynocc.metrics.context import MetricContext
from dynocc.metrics.occupancy import occupancy_probability, summarize
from dynocc.metrics.prediction import PredictionMetric, prediction_metrics


class OccupancyPredictionMetrics(Metric):
    """Every prediction metric per sequence and step, summarised over sequences.

    Args:
        metrics: :class:`dynocc.metrics.prediction.PredictionMetric` instances, or
            ``{name: options}`` for :func:`dynocc.metrics.prediction_metrics` (the
            configuration's ``evaluate.metrics``); None: every registered metric with its
            defaults.

    ``update(pred_masses, target_masses, true_mask, context=None)``:
        * ``pred_masses``, ``target_masses``: ``(B, S, 2, H, W)`` eOGM masses (m_O, m_F) of the
          S predicted frames of B sequences (any float dtype, any device);
        * ``true_mask``: ``(B, S, H, W)`` (or ``(B, S, 1, H, W)``) ground-truth dynamic mask;
        * ``context``: the :class:`dynocc.metrics.context.MetricContext` of the same
          windows and steps (:func:`dynocc.metrics.context.motion_context`), moved to the
          inputs' device; None: the metrics that need it are NaN (not applicable).
        The occupancy probabilities and the mask are cast to float64 on the inputs' device,
        then each metric's ``evaluate`` gives its ``(B, S)`` values; each sequence of the
        batch is one sequence of the summary.

    ``compute()`` returns float64 tensors, for each metric ``name`` in :attr:`names`:
        * ``name``: mean over sequences and steps (scalar);
        * ``name + "_se"``: standard error over sequences of the per-sequence step means;
        * ``name + "_per_step"``: ``(S,)`` means over sequences, step 1 .. S;
        * ``name + "_se_per_step"``: ``(S,)`` standard errors over sequences;
    plus ``"num_sequences"``. NaN values (a metric not defined for a window and step) are
    left out of the means and standard errors (:func:`dynocc.metrics.occupancy.summarize`);
    a mean of no value is NaN. Standard errors are NaN with fewer than two sequences (see
    :func:`dynocc.metrics.occupancy.standard_error`). :meth:`per_sequence` gives the raw
    ``(N, S)`` values.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(
        self,
        metrics: Sequence[PredictionMetric] | Mapping[str, Mapping[str, Any]] | None = None,
        **kwargs,
    ):
        super().__init__(**kwargs)
        if metrics is None or isinstance(metrics, Mapping):
            metrics = prediction_metrics(metrics)
        self.prediction_metrics: tuple[PredictionMetric, ...] = tuple(metrics)
        names = [m.name for m in self.prediction_metrics]
        if not names or len(set(names)) != len(names) or not all(names):
            raise ValueError(f"metrics must have distinct, non-empty names, got {names}")
        for name in names:
            self.add_state(_state(name), default=[], dist_reduce_fx="cat")

    @property
    def names(self) -> tuple[str, ...]:
        """The metrics this instance accumulates, in table order."""
        return tuple(m.name for m in self.prediction_metrics)

    def update(
        self,
        pred_masses: torch.Tensor,
        target_masses: torch.Tensor,
        true_mask: torch.Tensor,
        context: MetricContext | None = None,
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
        if context is not None:
            context = context.to(pred_p.device)
            if tuple(context.moving.shape) != (batch, steps, height, width):
                raise ValueError(
                    f"context is {tuple(context.moving.shape)}, expected (B, S, H, W) = "
                    f"{(batch, steps, height, width)}"
                )
        for metric in self.prediction_metrics:
            values = metric.evaluate(pred_p, target_p, mask, context)
            values = torch.as_tensor(values, dtype=torch.float64)
            if tuple(values.shape) != (batch, steps):
                raise ValueError(
                    f"metric {metric.name!r} gave {tuple(values.shape)} values, expected "
                    f"(B, S) = {(batch, steps)}"
                )
            getattr(self, _state(metric.name)).append(values.to(self.device))

    def per_sequence(self) -> dict[str, torch.Tensor]:
        """``{name: (N, S) float64}``: every accumulated sequence's per-step values."""
        out = {}
        for name in self.names:
            state = getattr(self, _state(name))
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


def _state(name: str) -> str:
    """The state attribute of metric ``name`` (prefixed, so that no name shadows a method)."""
    return f"per_sequence_{name}"


__all__ = ["OccupancyPredictionMetrics"]
