"""Occupancy prediction metrics (MSE, dynamic MSE, Image Similarity, standard errors), their
torchmetrics accumulator and the trivial baselines; see :mod:`dynocc.metrics.occupancy`."""

from dynocc.metrics.accumulator import OccupancyPredictionMetrics
from dynocc.metrics.baselines import ego_compensated_last_frame, last_frame
from dynocc.metrics.occupancy import (
    CLASSES,
    FRAME_PERIOD_S,
    FREE,
    FREE_BELOW,
    METRIC_NAMES,
    OCCUPIED,
    OCCUPIED_FROM,
    UNKNOWN,
    classify_occupancy,
    dynamic_mse_per_step,
    horizon_seconds,
    image_similarity,
    image_similarity_per_step,
    manhattan_distance_transform,
    mse_per_step,
    occupancy_probability,
    sequence_metrics,
    standard_error,
    summarize,
)

__all__ = [
    "CLASSES",
    "FRAME_PERIOD_S",
    "FREE",
    "FREE_BELOW",
    "METRIC_NAMES",
    "OCCUPIED",
    "OCCUPIED_FROM",
    "UNKNOWN",
    "OccupancyPredictionMetrics",
    "classify_occupancy",
    "dynamic_mse_per_step",
    "ego_compensated_last_frame",
    "horizon_seconds",
    "image_similarity",
    "image_similarity_per_step",
    "last_frame",
    "manhattan_distance_transform",
    "mse_per_step",
    "occupancy_probability",
    "sequence_metrics",
    "standard_error",
    "summarize",
]
