"""Evaluation shared by every occupancy forecaster, and the trivial baselines as modules.

Evaluation (``val`` / ``test``) runs free after ``observed`` frames. Every prediction metric
(:mod:`dynocc.metrics.prediction`, one file each) is computed on the predicted frames: a
metric that is a mean over cells (MSE, dynamic MSE) is logged after every batch as
``{stage}/{name}`` (its batch mean in the forecast's dtype; ``val/mse`` picks the
checkpoints), and on the test split every metric is accumulated per window and step in
float64 (:class:`dynocc.metrics.OccupancyPredictionMetrics`), the others logged once per
test epoch as ``test/{name}``; see ``docs/method.md``, "Metrics". A test batch that carries
the motion keys (``sgm``, ``flow``, ``object_id``, ``motion_labels``: a window dataset with
``motion=True``) also feeds the motion metrics their context
(:func:`dynocc.metrics.context.motion_context`), with the forecast's flow where it has one
(:meth:`ForecastModule.forecast_with_flow`); without them those metrics are n/a.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import lightning as L
import numpy as np
import torch

from dynocc.baselines import (
    BASELINE_KINDS,
    OBJECT_BASELINES,
    baseline_settings,
    check_vacated_masses,
    constant_velocity_last_frame,
    ego_compensated_last_frame,
    last_frame,
)
from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M
from dynocc.metrics import OccupancyPredictionMetrics
from dynocc.metrics.occupancy import occupancy_probability


class ForecastModule(L.LightningModule):
    """Evaluation shared by the learned predictors and the trivial baselines.

    Subclasses implement :meth:`predict_future` and set ``hparams.observed``. ``test_step``
    feeds :attr:`test_metrics` (every registered prediction metric per window and step,
    :class:`dynocc.metrics.OccupancyPredictionMetrics`; :meth:`use_metrics` sets their
    options); after ``Trainer.test``, :attr:`test_summary` holds its ``compute()`` as numpy
    arrays and :attr:`test_per_sequence` the ``(N, S)`` values.
    """

    def __init__(self) -> None:
        super().__init__()
        self.test_metrics = OccupancyPredictionMetrics()
        self.test_summary: dict[str, np.ndarray] | None = None
        self.test_per_sequence: dict[str, np.ndarray] | None = None

    def use_metrics(self, options: Mapping[str, Mapping[str, Any]] | None) -> None:
        """Evaluate with every registered metric built with ``options`` (``{name:
        {option: value}}``, the configuration's ``evaluate.metrics``)."""
        self.test_metrics = OccupancyPredictionMetrics(options)

    def predict_future(self, batch: dict) -> torch.Tensor:
        """``(B, T - observed, 2, H, W)`` predicted masses of frames ``observed .. T-1``."""
        raise NotImplementedError

    def forecast_with_flow(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(masses, flow)``: the :meth:`predict_future` masses and the forecast's per-step
        backward flow ``(B, T - observed, 2, H, W)`` (dx, dy), metres per frame in each
        future frame's vehicle axes, or None for a forecaster that forecasts no motion
        (the default)."""
        return self.predict_future(batch), None

    def metric_context(self, batch: dict, flow: torch.Tensor | None = None):
        """The motion metrics' :class:`dynocc.metrics.context.MetricContext` of a batch with
        the motion keys (``"sgm" in batch``), the forecast's ``flow`` included; None
        without them (the motion metrics are then n/a)."""
        if "sgm" not in batch:
            return None
        from dynocc.metrics.context import motion_context

        return motion_context(
            batch, int(self.hparams.observed), float(self.hparams.resolution_m), flow
        )

    def _forecast_metrics(
        self,
        batch: dict,
        future: torch.Tensor,
        stage: str,
        extra: dict | None = None,
        flow: torch.Tensor | None = None,
    ) -> dict:
        k = int(self.hparams.observed)
        predicted = occupancy_probability(future)
        truth = occupancy_probability(batch["masses"][:, k:])
        true_mask = batch["true_mask"][:, k:, 0]
        values = dict(extra or {})
        for metric in self.test_metrics.prediction_metrics:
            if metric.logged_per_batch:
                values[metric.name] = metric.batch_mean(predicted, truth, true_mask)
        if stage == "test":
            context = self.metric_context(batch, flow)
            self.test_metrics.update(future, batch["masses"][:, k:], true_mask, context=context)
        size = batch["masses"].shape[0]
        for key, value in values.items():
            self.log(
                f"{stage}/{key}", value, batch_size=size, sync_dist=True, prog_bar=key == "mse"
            )
        return values

    def test_step(self, batch: dict, batch_idx: int) -> dict[str, torch.Tensor]:
        future, flow = self.forecast_with_flow(batch)
        return self._forecast_metrics(batch, future, "test", flow=flow)

    def on_test_epoch_start(self) -> None:
        self.test_metrics.reset()

    def on_test_epoch_end(self) -> None:
        self.test_summary = {
            k: v.detach().cpu().numpy() for k, v in self.test_metrics.compute().items()
        }
        self.test_per_sequence = {
            k: v.detach().cpu().numpy() for k, v in self.test_metrics.per_sequence().items()
        }
        for metric in self.test_metrics.prediction_metrics:
            value = float(self.test_summary[metric.name])
            # NaN: the metric does not apply here (no motion labels in the batch, no moving
            # cell); it is left out rather than logged as a number
            if not metric.logged_per_batch and math.isfinite(value):
                self.log(f"test/{metric.name}", value, sync_dist=False)


class BaselineModule(ForecastModule):
    """The trivial baselines of every table (:mod:`dynocc.baselines`), as modules
    that ``Trainer.test`` runs like a trained predictor.

    Args:
        kind: ``"last_frame"`` (the last observed eOGM repeated),
            ``"constant_velocity_last_frame"`` (moved by the ego motion extrapolated from the
            observed poses) or ``"ego_compensated_last_frame"`` (moved by the recorded future
            ego motion); a ``"_border"`` suffix extends the last grid's border into the
            cells it does not reach instead of leaving them vacuous, and ``"_border_vacated"``
            also fills the cells the ego leaves with ``vacated_masses``;
            ``"constant_velocity_objects"`` (also moves the objects of the predicted dynamic
            masks, ``batch["mask"]``, at constant velocity),
            ``"constant_velocity_objects_registered"`` (the same objects at their registered
            velocity) and ``"constant_velocity_objects_labelled"`` (the labelled objects of
            the last observed frame with their ground-truth flow, ``batch["object_id"]`` and
            ``batch["flow"]``), all on ``constant_velocity_last_frame_border_vacated``
            (:mod:`dynocc.object_baselines`).
        observed: observed frames.
        resolution_m: grid resolution, metres.
        ego_x_m, ego_y_m: the ego footprint (vehicle frame, metres) kept in place by the
            ego-compensated baseline.
        vacated_masses: ``(m_O, m_F)`` of the vacated footprint, for (and only for) the
            ``*_vacated`` kinds: the training windows' mean there
            (:meth:`dynocc.lit.predictor_data.SequenceDataset.vacated_footprint_masses`);
            the object kinds need them too.
        free_masses: ``(m_O, m_F)`` of the cells a moving object leaves, for (and only for)
            the object kinds: a free measurement, ``(0, preprocess.free_mass)``.
    """

    KINDS = BASELINE_KINDS

    def __init__(
        self,
        kind: str,
        observed: int = 5,
        resolution_m: float = 1.0 / 3.0,
        ego_x_m: tuple[float, float] = EGO_FOOTPRINT_X_M,
        ego_y_m: tuple[float, float] = EGO_FOOTPRINT_Y_M,
        vacated_masses: tuple[float, float] | None = None,
        free_masses: tuple[float, float] | None = None,
    ):
        super().__init__()
        if kind not in self.KINDS:
            raise ValueError(f"kind must be one of {self.KINDS}, got {kind!r}")
        if baseline_settings(kind)[2] != (vacated_masses is not None):
            raise ValueError(
                f"baseline {kind!r}: vacated_masses are needed by the *_vacated kinds and by "
                f"no other, got {vacated_masses}"
            )
        if (kind in OBJECT_BASELINES) != (free_masses is not None):
            raise ValueError(
                f"baseline {kind!r}: free_masses are needed by the object kinds "
                f"{list(OBJECT_BASELINES)} and by no other, got {free_masses}"
            )
        if vacated_masses is not None:
            vacated_masses = check_vacated_masses(vacated_masses)
        if free_masses is not None:
            free_masses = check_vacated_masses(free_masses)
        self.save_hyperparameters()

    @property
    def mask_source(self) -> str | None:
        """The dynamic masks the baseline reads: ``"predicted"`` for
        ``constant_velocity_objects`` and ``constant_velocity_objects_registered``, None
        (none) for the others."""
        return "predicted" if OBJECT_BASELINES.get(self.hparams.kind) == "predicted" else None

    def _ego_mask(self, size: int) -> np.ndarray:
        from dynocc.grids import GridSpec
        from dynocc.grids.raytrace import ego_footprint_mask

        spec = GridSpec(size=size, resolution_m=self.hparams.resolution_m)
        return ego_footprint_mask(spec, tuple(self.hparams.ego_x_m), tuple(self.hparams.ego_y_m))

    def predict_future(self, batch: dict) -> torch.Tensor:
        return self.forecast_with_flow(batch)[0]

    def forecast_with_flow(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor | None]:
        kind = self.hparams.kind
        if kind not in OBJECT_BASELINES:
            return self._ego_only(batch), None
        from dynocc.object_baselines import (
            constant_velocity_objects,
            constant_velocity_objects_labelled,
        )

        masses, k = batch["masses"], int(self.hparams.observed)
        options = dict(
            observed=k,
            resolution_m=self.hparams.resolution_m,
            ego_mask=self._ego_mask(masses.shape[-1]),
            vacated=tuple(self.hparams.vacated_masses),
            free_masses=tuple(self.hparams.free_masses),
        )
        if OBJECT_BASELINES[kind] == "predicted":
            velocity = (
                "registered" if kind == "constant_velocity_objects_registered" else "centroid"
            )
            return constant_velocity_objects(
                masses, batch["poses"], batch["mask"][:, :, 0] > 0.5, velocity=velocity, **options
            )
        missing = [key for key in ("object_id", "flow") if key not in batch]
        if missing:
            raise ValueError(
                f"baseline {kind!r} reads the motion labels {missing}: evaluate on a window "
                "dataset with motion=True and a store with motion labels"
            )
        return constant_velocity_objects_labelled(
            masses, batch["poses"], batch["object_id"], batch["flow"], **options
        )

    def _ego_only(self, batch: dict) -> torch.Tensor:
        masses, k = batch["masses"], int(self.hparams.observed)
        if self.hparams.kind == "last_frame":
            return last_frame(masses, k)
        ego = self._ego_mask(masses.shape[-1])
        motion, outside, _ = baseline_settings(self.hparams.kind)
        move = (
            constant_velocity_last_frame
            if motion == "constant_velocity_last_frame"
            else ego_compensated_last_frame
        )
        vacated = self.hparams.vacated_masses
        return move(
            masses,
            batch["poses"],
            k,
            self.hparams.resolution_m,
            ego_mask=ego,
            outside=outside,
            vacated=None if vacated is None else tuple(vacated),
        )


__all__ = ["ForecastModule", "BaselineModule"]
