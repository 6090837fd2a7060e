"""The occupancy-prediction metrics as plug-ins: one file per metric, registered under
``("metric", name)`` in :mod:`dynocc.registry`, every one of them computed by the evaluation.

    mse.py                MSE of the occupancy probability (``mse``)
    dynamic_mse.py        the same on the truly dynamic cells (``dynamic_mse``)
    image_similarity.py   Birk & Carpin's Image Similarity, in cells (``image_similarity``)

and the motion group (:class:`ContextMetric`, reading a
:class:`dynocc.metrics.context.MetricContext`; NaN where they do not apply):

    moving_soft_iou.py      soft-IoU of the true movers over movers and ghost (``moving_soft_iou``)
    moving_soft_iou_1s.py   the same 1.0 s ahead (``moving_soft_iou_1s``)
    moving_mse.py           MSE over movers and ghost (``moving_mse``)
    occupancy_auc.py        PR-AUC of the observed occupancy (``occupancy_auc``)
    occupancy_soft_iou.py   soft-IoU of the observed occupancy (``occupancy_soft_iou``)
    flow_epe.py             end-point error of the forecast flow on movers (``flow_epe``)

Adding a metric is one new file here: a :class:`PredictionMetric` subclass (or a
:class:`CellMeanMetric`, for a mean over cells) with ``@register("metric", "<name>")``, plus,
if its constructor takes options, their values under ``evaluate.metrics.<name>`` in
``conf/evaluate/default.yaml``. The test accumulator, ``metrics/eval.json``, the per-horizon
files and plots, the report's table and MLflow then include it; see ``docs/extending.md``,
"A metric".
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from dynocc.metrics.occupancy import is_torch, occupancy_probability, to_numpy
from dynocc.metrics.prediction._base import CellMeanMetric, ContextMetric, PredictionMetric
from dynocc.registry import available, build


def prediction_metrics(
    options: Mapping[str, Mapping[str, Any]] | None = None,
) -> tuple[PredictionMetric, ...]:
    """Every registered metric, built with its options, in table order.

    Args:
        options: ``{metric name: {option: value}}`` (the configuration's
            ``evaluate.metrics``); a metric not named gets its defaults.

    Returns a tuple of :class:`PredictionMetric` instances sorted by ``order``, then name
    (``mse``, ``dynamic_mse``, ``image_similarity``, the motion metrics, then any others); each
    instance's
    ``name`` is its registered name (and the default of ``label`` and ``short_name``).
    ValueError names an unknown metric or option.
    """
    options = dict(options or {})
    names = available("metric")
    unknown = sorted(set(options) - set(names))
    if unknown:
        raise ValueError(f"no metric named {unknown} (registered: {', '.join(names)})")
    metrics = []
    for name in names:
        kwargs = dict(options.get(name) or {})
        try:
            metric = build("metric", name, **kwargs)
        except TypeError as error:
            raise ValueError(f"metric {name!r}: bad options {sorted(kwargs)}: {error}") from error
        if not isinstance(metric, PredictionMetric):
            raise TypeError(f"metric {name!r} is a {type(metric).__name__}, not a PredictionMetric")
        metric.name = name
        metric.label = metric.label or name
        metric.description = metric.description or metric.label
        metric.table_label = metric.table_label or metric.label
        metric.short_name = metric.short_name or name
        metrics.append(metric)
    return tuple(sorted(metrics, key=lambda m: (m.order, m.name)))


def metric_names() -> tuple[str, ...]:
    """The registered metrics' names, in table order (:func:`prediction_metrics`)."""
    return tuple(m.name for m in prediction_metrics())


def headline_fields() -> dict[str, str]:
    """``{short name: metric name}``: the keys of ``evaluate.headline`` for each metric
    (``PredictionMetric.short_name``, default the name)."""
    return {m.short_name: m.name for m in prediction_metrics()}


def sequence_metrics(pred_masses, target_masses, dynamic_mask, metrics=None, context=None) -> dict:
    """Every metric per step of predicted against true eOGM masses, without accumulating.

    Args:
        pred_masses, target_masses: ``(..., S, 2, H, W)`` masses (m_O, m_F) of the predicted
            frames, e.g. ``(S, 2, H, W)`` or ``(B, S, 2, H, W)``; numpy or torch.
        dynamic_mask: ``(..., S, H, W)`` ground-truth dynamic mask of the same frames (a
            ``(..., S, 1, H, W)`` mask is accepted and squeezed).
        metrics: :class:`PredictionMetric` instances, or options for
            :func:`prediction_metrics`; None: every registered metric with its defaults.
        context: the :class:`dynocc.metrics.context.MetricContext` of the same frames, for
            the metrics that need one (None: those are NaN).

    The masses are cast to float64 first, as :class:`dynocc.metrics.OccupancyPredictionMetrics`
    does. Returns ``{metric name: (..., S) float64 numpy}``.
    """
    if metrics is None or isinstance(metrics, Mapping):
        metrics = prediction_metrics(metrics)
    pred_p = occupancy_probability(_float64(pred_masses))
    target_p = occupancy_probability(_float64(target_masses))
    mask = dynamic_mask
    if mask.ndim == pred_p.ndim + 1 and mask.shape[-3] == 1:
        mask = mask[..., 0, :, :]
    mask = _float64(mask)
    return {
        m.name: np.asarray(to_numpy(m.evaluate(pred_p, target_p, mask, context)), np.float64)
        for m in metrics
    }


def _float64(x):
    if is_torch(x):
        import torch

        return x.detach().to(torch.float64)
    return np.asarray(x, np.float64)


__all__ = [
    "CellMeanMetric",
    "ContextMetric",
    "PredictionMetric",
    "headline_fields",
    "metric_names",
    "prediction_metrics",
    "sequence_metrics",
]
