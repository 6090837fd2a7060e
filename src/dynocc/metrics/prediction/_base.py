"""The base classes of the occupancy-prediction metrics (:mod:`dynocc.metrics.prediction`).

A metric says how it is computed (:meth:`PredictionMetric.per_step`, and for a mean over
cells :meth:`CellMeanMetric.cell_values`) and how it is shown (the class attributes that
the tables, the figures and ``metrics/headline.json`` read). Inputs are occupancy
probabilities ``p = 0.5 m_O + 0.5 (1 - m_F)`` (:func:`dynocc.metrics.occupancy_probability`)
of ``(..., S, H, W)`` predicted and true frames, with the ground-truth dynamic mask of the
same shape (1 dynamic, 0 else). A metric that also needs the regions of moving objects,
the observed cells or the flow fields (:class:`ContextMetric`) gets them from a
:class:`dynocc.metrics.context.MetricContext`. No torch is imported at module level: torch
tensors are recognised by their type.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from dynocc.metrics.occupancy import check_same_shape, is_torch


class PredictionMetric:
    """One occupancy-prediction metric, registered as ``("metric", name)``.

    Presentation (class attributes; read by the report's tables and figures):
        ``label``: the plot title / axis label (unit included, e.g. ``"... (cells)"``);
        ``description``: a few words for longer titles (default: ``label``);
        ``table_label``: the column heading of the Markdown tables, the scale included
        (default: ``label``); ``short_name``: its key in ``evaluate.headline`` and
        ``metrics/headline.json`` (default: the name); ``scale``, ``digits``: tables show
        ``value * scale`` with ``digits`` decimals; ``log_scale``: plots use a log y axis;
        ``higher_is_better``: the best of a column is the largest (else the smallest);
        ``order``: position in every table, plot and file (then by name); ``group``:
        ``"occupancy"`` or ``"motion"``, the table and the per-horizon figure that show it;
        ``per_horizon``: it has a per-horizon curve (False for a value at one horizon,
        which is NaN at the other steps).

    Computation:
        :meth:`per_step` gives one value per sequence and step, in float64; the test
        accumulator (:class:`dynocc.metrics.OccupancyPredictionMetrics`) summarises them
        over sequences. A metric with ``logged_per_batch`` also gives :meth:`batch_mean`,
        the mean over a whole batch in the inputs' dtype, which the evaluation logs after
        every validation and test batch as ``{stage}/{name}``; the others are logged once
        per test epoch, from the accumulated values, as ``test/{name}``. A metric with
        ``needs_context`` is given by :meth:`per_step_context` instead, which also reads a
        :class:`dynocc.metrics.context.MetricContext`. Callers use :meth:`evaluate`, which
        picks between the two. A value NaN means "not defined for this window and step"
        (e.g. an empty region); the summaries skip it and the files write it as null.

    Options are keyword arguments of the constructor, each with a default (the report builds
    every metric with none); the configuration's ``evaluate.metrics.<name>`` sets them.
    ``name`` is the registered name, set on each instance by
    :func:`dynocc.metrics.prediction_metrics`, which also fills the defaults of ``label``
    (the name), ``description``, ``table_label`` and ``short_name``.
    """

    name: str = ""
    label: str = ""
    description: str = ""
    table_label: str = ""
    short_name: str = ""
    scale: ClassVar[float] = 1.0
    digits: ClassVar[int] = 4
    log_scale: ClassVar[bool] = False
    higher_is_better: ClassVar[bool] = False
    order: ClassVar[int] = 100
    group: ClassVar[str] = "occupancy"
    per_horizon: ClassVar[bool] = True
    logged_per_batch: ClassVar[bool] = False
    needs_context: ClassVar[bool] = False

    def evaluate(self, pred_p, target_p, dynamic_mask, context=None):
        """``(..., S)`` float64 values: :meth:`per_step`, or for a metric that
        ``needs_context`` :meth:`per_step_context`, all NaN (not applicable, never 0) when
        ``context`` is None. Arguments as :meth:`per_step`; ``context`` a
        :class:`dynocc.metrics.context.MetricContext` of the same windows and steps."""
        if not self.needs_context:
            return self.per_step(pred_p, target_p, dynamic_mask)
        if context is None:
            return _nan_like(pred_p)
        return self.per_step_context(pred_p, target_p, dynamic_mask, context)

    def per_step_context(self, pred_p, target_p, dynamic_mask, context):
        """:meth:`per_step` of a metric that ``needs_context``, with the
        :class:`dynocc.metrics.context.MetricContext` of the same ``(B, S)`` windows."""
        raise NotImplementedError

    def per_step(self, pred_p, target_p, dynamic_mask):
        """``(..., S, H, W)`` probabilities and mask -> ``(..., S)`` float64 values.

        Args:
            pred_p, target_p: predicted and true occupancy probabilities, float64 (a torch
                tensor on any device, or numpy).
            dynamic_mask: the ground-truth dynamic mask of the same shape and type (0 / 1).

        Returns a torch tensor (on the inputs' device) or a numpy array, float64.
        """
        raise NotImplementedError

    def batch_mean(self, pred_p, target_p, dynamic_mask):
        """The mean over every sequence, step and cell of a batch, a torch scalar in the
        inputs' dtype (only where ``logged_per_batch``)."""
        raise NotImplementedError(f"{type(self).__name__} is not computed per batch")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class ContextMetric(PredictionMetric):
    """A metric of the motion group that reads a :class:`dynocc.metrics.context.MetricContext`
    (``needs_context``): it gives :meth:`context_values` on torch tensors; numpy inputs
    (tests) are converted there and back. Its value is NaN for every window and step when
    there is no context (:meth:`PredictionMetric.evaluate`)."""

    needs_context: ClassVar[bool] = True
    group: ClassVar[str] = "motion"

    def context_values(self, pred_p, target_p, context):
        """``(B, S)`` float64 torch values of ``(B, S, H, W)`` float64 torch probabilities
        and the context on their device."""
        raise NotImplementedError

    def per_step(self, pred_p, target_p, dynamic_mask):
        """Without a context the metric does not apply: all NaN ``(..., S)``."""
        return _nan_like(pred_p)

    def per_step_context(self, pred_p, target_p, dynamic_mask, context):
        import torch

        if is_torch(pred_p):
            return self.context_values(pred_p, target_p, context.to(pred_p.device))
        pred = torch.as_tensor(np.asarray(pred_p, np.float64))
        target = torch.as_tensor(np.asarray(target_p, np.float64))
        return self.context_values(pred, target, context.to("cpu")).numpy()


class CellMeanMetric(PredictionMetric):
    """A metric that is the mean over the cells of a value per cell (``cell_values``):
    ``per_step`` averages over the last two axes, ``batch_mean`` over all of them."""

    logged_per_batch: ClassVar[bool] = True

    def cell_values(self, pred_p, target_p, dynamic_mask):
        """``(..., H, W)`` per-cell values of probabilities ``(..., H, W)`` (numpy or torch,
        the same expression for both; the result keeps the inputs' type and dtype)."""
        raise NotImplementedError

    def per_step(self, pred_p, target_p, dynamic_mask):
        if dynamic_mask is None:
            check_same_shape(pred_p, target_p)
        else:
            check_same_shape(pred_p, target_p, dynamic_mask)
        if is_torch(pred_p):
            return self.cell_values(pred_p, target_p, dynamic_mask).mean(dim=(-2, -1))
        pred_p = np.asarray(pred_p, np.float64)
        target_p = np.asarray(target_p, np.float64)
        if dynamic_mask is not None:
            dynamic_mask = np.asarray(dynamic_mask, np.float64)
        return np.mean(self.cell_values(pred_p, target_p, dynamic_mask), axis=(-2, -1))

    def batch_mean(self, pred_p, target_p, dynamic_mask):
        return self.cell_values(pred_p, target_p, dynamic_mask).mean()


def _nan_like(pred_p):
    """All-NaN float64 values ``(..., S)`` of probabilities ``(..., S, H, W)``, of the
    inputs' kind (torch on their device, or numpy)."""
    if is_torch(pred_p):
        import torch

        return torch.full(pred_p.shape[:-2], torch.nan, dtype=torch.float64, device=pred_p.device)
    return np.full(np.shape(pred_p)[:-2], np.nan)


__all__ = ["CellMeanMetric", "ContextMetric", "PredictionMetric"]
