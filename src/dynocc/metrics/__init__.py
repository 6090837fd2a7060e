"""Metrics of segmentation and occupancy prediction.

    prediction/       the occupancy prediction metrics as plug-ins, one file each (MSE,
                      dynamic MSE, Image Similarity and the motion metrics), found by the
                      registry (kind ``"metric"``); :func:`prediction_metrics` lists them in
                      table order
    context.py        what the motion metrics read: true movers, a copy's ghost, observed
                      cells, flows (:class:`MetricContext`, :func:`motion_context`)
    occupancy.py      their shared parts: occupancy probability, Image Similarity, standard
                      errors and summaries; see ``docs/method.md``, "Metrics"
    accumulator.py    the torchmetrics accumulator of every prediction metric over test windows
    similarity.py     the Image Similarity kernels and its missing-class rules
    segmentation.py   static / dynamic segmentation metrics and the RGM-threshold baseline

Names are imported on first use (PEP 562), so that reading a constant such as
``dynocc.metrics.MISSING_RULES`` (the configuration schema does) imports no torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "OccupancyPredictionMetrics": "accumulator",
    "MISSING_RULES": "similarity",
    "MetricContext": "context",
    "motion_context": "context",
    "mse_per_step": "prediction.mse",
    "dynamic_mse_per_step": "prediction.dynamic_mse",
    **{
        name: "prediction"
        for name in (
            "CellMeanMetric",
            "ContextMetric",
            "PredictionMetric",
            "headline_fields",
            "metric_names",
            "prediction_metrics",
            "sequence_metrics",
        )
    },
    **{
        name: "occupancy"
        for name in (
            "CLASSES",
            "FRAME_PERIOD_S",
            "FREE",
            "FREE_BELOW",
            "OCCUPIED",
            "OCCUPIED_FROM",
            "UNKNOWN",
            "classify_occupancy",
            "horizon_seconds",
            "image_similarity",
            "image_similarity_per_step",
            "manhattan_distance_transform",
            "occupancy_probability",
            "standard_error",
            "summarize",
        )
    },
}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'dynocc.metrics' has no attribute {name!r}")
    return getattr(importlib.import_module(f"dynocc.metrics.{_HOMES[name]}"), name)


__all__ = sorted(_HOMES)
