"""Evaluation shared by every occupancy forecaster, and the trivial baselines as modules.

Evaluation (``val`` / ``test``) runs free after ``observed`` frames. Every prediction metric
(:mod:`dynocc.metrics.prediction`, one file each) is computed on the predicted frames: a
metric that is a mean over cells (MSE, dynamic MSE) is logged after every batch as
``{stage}/{name}`` (its batch mean in the forecast's dtype; ``val/mse`` picks the
checkpoints), and on the test split every metric is accumulated per window and step in
float64 (:class:`dynocc.metrics.OccupancyPredictionMetrics`), the others logged once per
test epoch as ``test/{name}``; see ``docs/method.md``, "Metrics".
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import lightning as L
import numpy as np
import torch

from dynocc.baselines import (
    BASELINE_KINDS,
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

    def _forecast_metrics(
        self, batch: dict, future: torch.Tensor, stage: str, extra: dict | None = None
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
            self.test_metrics.update(future, batch["masses"][:, k:], true_mask)
        size = batch["masses"].shape[0]
        for key, value in values.items():
            self.log(
                f"{stage}/{key}", value, batch_size=size, sync_dist=True, prog_bar=key == "mse"
            )
        return values

    def test_step(self, batch: dict, batch_idx: int) -> dict[str, torch.Tensor]:
        return self._forecast_metrics(batch, self.predict_future(batch), "test")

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
            if not metric.logged_per_batch:
                self.log(
                    f"test/{metric.name}", float(self.test_summary[metric.name]), sync_dist=False
                )


class BaselineModule(ForecastModule):
    """The trivial baselines of every table (:mod:`dynocc.baselines`), as modules
    that ``Trainer.test`` runs like a trained predictor.

    Args:
        kind: ``"last_frame"`` (the last observed eOGM repeated),
            ``"constant_velocity_last_frame"`` (moved by the ego motion extrapolated from the
            observed poses) or ``"ego_compensated_last_frame"`` (moved by the recorded future
            ego motion); a ``"_border"`` suffix extends the last grid's border into the
            cells it does not reach instead of leaving them vacuous, and ``"_border_vacated"``
            also fills the cells the ego leaves with ``vacated_masses``.
        observed: observed frames.
        resolution_m: grid resolution, metres.
        ego_x_m, ego_y_m: the ego footprint (vehicle frame, metres) kept in place by the
            ego-compensated baseline.
        vacated_masses: ``(m_O, m_F)`` of the vacated footprint, for (and only for) the
            ``*_vacated`` kinds: the training windows' mean there
            (:meth:`dynocc.lit.predictor_data.SequenceDataset.vacated_footprint_masses`).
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
    ):
        super().__init__()
        if kind not in self.KINDS:
            raise ValueError(f"kind must be one of {self.KINDS}, got {kind!r}")
        if baseline_settings(kind)[2] != (vacated_masses is not None):
            raise ValueError(
                f"baseline {kind!r}: vacated_masses are needed by the *_vacated kinds and by "
                f"no other, got {vacated_masses}"
            )
        if vacated_masses is not None:
            vacated_masses = check_vacated_masses(vacated_masses)
        self.save_hyperparameters()

    def predict_future(self, batch: dict) -> torch.Tensor:
        masses, k = batch["masses"], int(self.hparams.observed)
        if self.hparams.kind == "last_frame":
            return last_frame(masses, k)
        from dynocc.grids import GridSpec
        from dynocc.grids.raytrace import ego_footprint_mask

        spec = GridSpec(size=masses.shape[-1], resolution_m=self.hparams.resolution_m)
        ego = ego_footprint_mask(spec, tuple(self.hparams.ego_x_m), tuple(self.hparams.ego_y_m))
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
