"""Image Similarity (Birk & Carpin's picture distance) of the thresholded maps, in cells,
lower is better: see :func:`dynocc.metrics.occupancy.image_similarity` and
:mod:`dynocc.metrics.similarity` (its kernels and missing-class rules). Computed on the CPU
in numpy (the slow part of the evaluation)."""

from __future__ import annotations

from dynocc.metrics.occupancy import FREE_BELOW, OCCUPIED_FROM, image_similarity_per_step
from dynocc.metrics.prediction._base import PredictionMetric
from dynocc.metrics.similarity import MISSING_RULES
from dynocc.registry import register


@register("metric", "image_similarity")
class ImageSimilarity(PredictionMetric):
    """Image Similarity of every predicted frame against its truth.

    Options (``evaluate.metrics.image_similarity``):
        missing_rule: ``"reference"`` (the public code behind the paper's numbers: ``H + W``
            for each direction of a class that either map lacks) or ``"once"`` (``H + W``
            once for a class present in one map only); see :data:`MISSING_RULES`.
        free_below, occupied_from: the thresholds of ``p`` (free below, occupied from).
        missing_penalty: replaces ``H + W`` (cells); None keeps ``H + W``.
    """

    label = "Image Similarity (cells)"
    description = "Image Similarity"
    table_label = "IS (cells)"
    short_name = "is"
    scale = 1.0
    digits = 2
    log_scale = True  # missing-class penalties (H + W) dwarf the rest
    order = 30

    def __init__(
        self,
        missing_rule: str = "reference",
        free_below: float = FREE_BELOW,
        occupied_from: float = OCCUPIED_FROM,
        missing_penalty: float | None = None,
    ):
        if missing_rule not in MISSING_RULES:
            raise ValueError(f"missing_rule must be one of {MISSING_RULES}, got {missing_rule!r}")
        self.missing_rule = missing_rule
        self.free_below = float(free_below)
        self.occupied_from = float(occupied_from)
        self.missing_penalty = missing_penalty

    def per_step(self, pred_p, target_p, dynamic_mask):
        return image_similarity_per_step(
            pred_p,
            target_p,
            self.free_below,
            self.occupied_from,
            self.missing_penalty,
            self.missing_rule,
        )


__all__ = ["ImageSimilarity"]
