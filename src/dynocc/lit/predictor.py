"""Occupancy prediction: the Lightning module that trains and evaluates every predictor family.

The module owns what is common (the two training modes' plumbing, the optimiser, NaN guard,
logging, example figures); a family (:mod:`dynocc.lit.forecasters`, picked by ``model_name``)
provides the network, its mode-1 and mode-2 losses and ``predict_future``. The data are
:class:`dynocc.lit.predictor_data.SequenceDataset` windows.

Training modes (``docs/method.md``, "Double-prong prediction")
    * Mode 1 (t+1): teacher forcing over all ``T`` frames.
    * Mode 2 (recursive fine-tune from mode 1): ``observed`` frames, then the model's own
      predictions are fed back.

Evaluation (``val`` / ``test``): :meth:`PredictorModule.predict_future` runs free after
``observed`` frames; logged ``{stage}/loss`` (the mode's loss), ``{stage}/mse`` and
``{stage}/dynamic_mse`` (:class:`dynocc.lit.forecasting.OccupancyForecaster`).

Non-finite losses raise ``FloatingPointError`` so that a run stops with a clear message (a
checkpoint callback keeps the last good checkpoint).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dynocc.lit.forecasters import ForecasterFamily, family_class, family_names
from dynocc.lit.forecasting import OccupancyForecaster


class PredictorModule(OccupancyForecaster):
    """Occupancy predictor of any registered family with the two training modes of the module
    doc. Batches are :class:`dynocc.lit.predictor_data.SequenceDataset` dicts.

    Args:
        model_name: a family registered under ``("forecaster", name)``: ``"double_prong"``,
            ``"prednet"``, ``"predrnnpp"``, ``"mim"`` or a plug-in.
        model_kwargs: keyword arguments of the family's network.
        mode: 1 (t+1, teacher forcing) or 2 (recursive after ``observed``).
        observed: observed frames (paper: 5 of 20).
        lr: Adam learning rate (paper: 1e-4 in mode 1, 1e-5 in mode 2; chosen by the stage).
        dynamic_weight: weight of the dynamic prong's layer-0 error in mode 1 (paper 10).
        full_weight: weight of the fused-mass MAE in mode 2 (paper 10; the dynamic MAE has 1).
        ss_start, ss_steps: scheduled sampling of the RNN baselines in mode 2 (``ss_steps``
            None: decay to 0 over the whole mode-2 run, ``Trainer.estimated_stepping_batches``).
        seed: seed of the family's own random draws (scheduled sampling).
        log_figures: log an example prediction figure (last observed frame, truth and
            prediction at 0.1 / 0.5 / 1.0 / 1.5 s ahead) per validation epoch to an
            ``MLFlowLogger`` (rank zero only).
        mask_source: the mask source the model was trained with (``gt``, ``predicted``,
            ``none``; None for a family that reads no mask): recorded so that evaluation
            feeds the same.

    Gradient clipping is the Trainer's (``gradient_clip_val``).
    """

    def __init__(
        self,
        model_name: str = "double_prong",
        model_kwargs: dict | None = None,
        mode: int = 1,
        observed: int = 5,
        lr: float = 1e-4,
        dynamic_weight: float = 10.0,
        full_weight: float = 10.0,
        ss_start: float = 1.0,
        ss_steps: int | None = 50000,
        seed: int = 0,
        log_figures: bool = True,
        mask_source: str | None = None,
    ):
        super().__init__()
        if model_name not in family_names():
            raise ValueError(f"model_name must be one of {family_names()}, got {model_name!r}")
        if mode not in (1, 2):
            raise ValueError(f"mode must be 1 or 2, got {mode}")
        if observed < 1:
            raise ValueError(f"observed must be >= 1, got {observed}")
        model_kwargs = dict(model_kwargs or {})
        self.save_hyperparameters()
        self.hparams["model_kwargs"] = model_kwargs
        self.family: ForecasterFamily = family_class(model_name)(self.hparams)
        self.model = self.family.build_network(**model_kwargs)
        self._example: dict[str, np.ndarray] | None = None

    @property
    def parameter_count(self) -> int:
        """Trainable parameters of the network."""
        return self.family.parameter_count(self.model)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["parameter_count"] = self.parameter_count

    def load_model_weights(self, source: dict | Path | str) -> None:
        """Initialise the network from a state dict of the network, or from a
        ``PredictorModule`` checkpoint (e.g. mode 2 from mode 1)."""
        if not isinstance(source, dict):
            checkpoint = torch.load(source, map_location="cpu", weights_only=False)
            source = {
                k.removeprefix("model."): v
                for k, v in checkpoint["state_dict"].items()
                if k.startswith("model.")
            }
        self.model.load_state_dict(source)

    # -- forward

    def predict_future(self, batch: dict) -> torch.Tensor:
        """``(B, T - observed, 2, H, W)`` predicted masses of frames ``observed .. T-1``,
        free-running after ``observed`` frames (frames ``>= observed`` are never read)."""
        return self.family.predict_future(self, batch)

    def compute_loss(self, batch: dict, training: bool = False) -> tuple[torch.Tensor, dict]:
        """``(loss, parts)`` of the mode (the family's). ``training``: a family may use
        scheduled sampling in mode 2; otherwise it never teacher-forces."""
        if self.hparams.mode == 1:
            return self.family.mode1_loss(self, batch)
        return self.family.mode2_loss(self, batch, training)

    def _check_finite(self, loss: torch.Tensor, batch: dict, where: str) -> None:
        if not torch.isfinite(loss).all():
            segments = batch.get("segment")
            starts = batch.get("start")
            raise FloatingPointError(
                f"non-finite loss at step {self.global_step} ({where}, loss {loss.item()}, "
                f"segments {segments}, starts {starts.tolist() if torch.is_tensor(starts) else starts}); "
                "stopping: the last good checkpoint is kept"
            )

    # -- steps

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, parts = self.compute_loss(batch, training=True)
        self._check_finite(loss, batch, f"train batch {batch_idx}")
        size = batch["masses"].shape[0]
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=True, batch_size=size)
        for key, value in parts.items():
            self.log(f"train/{key}", value, on_step=False, on_epoch=True, batch_size=size)
        for key, value in self.family.training_logs(self).items():
            self.log(f"train/{key}", value, batch_size=size)
        return loss

    def _evaluate(self, batch: dict, stage: str) -> dict[str, torch.Tensor]:
        loss, _ = self.compute_loss(batch, training=False)
        k = int(self.hparams.observed)
        future = self.predict_future(batch)
        if stage == "val" and self._example is None:
            self._example = {
                "observed": batch["masses"][0, k - 1].detach().cpu().numpy(),
                "truth": batch["masses"][0, k:].detach().cpu().numpy(),
                "predicted": future[0].detach().cpu().numpy(),
            }
        return self._forecast_metrics(batch, future, stage, extra={"loss": loss})

    def validation_step(self, batch: dict, batch_idx: int) -> dict[str, torch.Tensor]:
        return self._evaluate(batch, "val")

    def test_step(self, batch: dict, batch_idx: int) -> dict[str, torch.Tensor]:
        return self._evaluate(batch, "test")

    def on_validation_epoch_end(self) -> None:
        if not self.trainer.sanity_checking:
            self._log_figure()
        self._example = None

    def _log_figure(self, frame_seconds: float = 0.1) -> None:
        from dynocc.lit.artifacts import log_figure, mlflow_figure_logger
        from dynocc.viz.grids import eogm_rgb, grid_table

        logger = mlflow_figure_logger(self)
        if logger is None or self._example is None:
            return

        example = self._example
        steps = [s for s in (1, 5, 10, 15) if s <= len(example["truth"])]
        titles = ["last observed"] + [f"+{s * frame_seconds:.1f} s" for s in steps]
        rows = [
            (
                "ground truth",
                [eogm_rgb(example["observed"])]
                + [eogm_rgb(example["truth"][s - 1]) for s in steps],
            ),
            (
                self.hparams.model_name,
                [None] + [eogm_rgb(example["predicted"][s - 1]) for s in steps],
            ),
        ]
        figure = grid_table(
            rows, titles, title=f"mode {self.hparams.mode}, validation epoch {self.current_epoch}"
        )
        log_figure(
            logger,
            figure,
            f"prediction/mode{self.hparams.mode}_val_epoch_{self.current_epoch:03d}.png",
        )

    def predict_step(self, batch: dict, batch_idx: int, dataloader_idx: int = 0) -> torch.Tensor:
        return self.predict_future(batch)

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.hparams.lr)


__all__ = ["PredictorModule"]
