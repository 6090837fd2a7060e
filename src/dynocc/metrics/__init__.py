"""Metrics and baselines.

    occupancy.py      occupancy prediction metrics (MSE, dynamic MSE, Image Similarity,
                      standard errors); see ``docs/method.md``, "Metrics"
    accumulator.py    their torchmetrics accumulator over test windows
    baselines.py      the trivial prediction baselines (last frame, ego-compensated)
    similarity.py         the Image Similarity kernels and its missing-class rules
    segmentation.py   static / dynamic segmentation metrics and the RGM-threshold baseline

Names are imported on first use (PEP 562), so that reading a constant such as
``dynocc.metrics.baselines.BASELINE_KINDS`` (the configuration schema does) imports no torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "OccupancyPredictionMetrics": "accumulator",
    "BASELINE_KINDS": "baselines",
    "ego_compensated_last_frame": "baselines",
    "constant_velocity_last_frame": "baselines",
    "constant_velocity_poses": "baselines",
    "last_frame": "baselines",
    "MISSING_RULES": "similarity",
    **{
        name: "occupancy"
        for name in (
            "CLASSES",
            "FRAME_PERIOD_S",
            "FREE",
            "FREE_BELOW",
            "METRIC_NAMES",
            "OCCUPIED",
            "OCCUPIED_FROM",
            "UNKNOWN",
            "classify_occupancy",
            "dynamic_mse_per_step",
            "horizon_seconds",
            "image_similarity",
            "image_similarity_per_step",
            "manhattan_distance_transform",
            "mse_per_step",
            "occupancy_probability",
            "sequence_metrics",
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
