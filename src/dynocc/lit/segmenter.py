"""Static/dynamic segmentation of sensor grids: the Lightning module (losses, optimiser,
schedule, metrics logging). The data are in :mod:`dynocc.lit.segmenter_data`, the metrics and
the RGM-threshold baseline in :mod:`dynocc.metrics.segmentation`.

Decision: occupied cells only
    The ground truth marks only occupied cells as dynamic (occupied cells hit by points of
    dynamic boxes), so a free, occluded or ego cell is static by construction. The losses are
    computed over occupied cells only (the other cells are ignored), and at prediction time
    every non-occupied cell is forced static. Metrics are reported over occupied cells
    (``iou_dynamic`` ...) and over all cells with that forcing (``iou_dynamic_all_cells`` ...).
    Dynamic IoU is the same in both scopes when the ground truth is occupied-only (the extra
    cells are true negatives); the static IoU and precision/recall of all cells differ.
"""

from __future__ import annotations

import math

import lightning as L
import numpy as np
import torch
from torch import nn

from dynocc.grids import Cell
from dynocc.lit.losses import lovasz_softmax, masked_cross_entropy
from dynocc.lit.segmenter_data import NUM_SGM_CLASSES
from dynocc.metrics.segmentation import ALL_CELLS_SUFFIX, SegmentationScores, best_threshold
from dynocc.models import build_segmenter


def calibrate_threshold(trainer: L.Trainer, module: SegmenterModule, loader) -> tuple[float, float]:
    """Run ``module`` over ``loader`` (dataset dicts, e.g. the validation split) and return
    :func:`best_threshold` over its occupied cells."""
    batches = trainer.predict(module, loader)
    probability = torch.cat([b["probability"] for b in batches]).numpy()
    target = torch.cat([b["target"] for b in batches]).numpy()
    valid = torch.cat([b["valid"] for b in batches]).numpy()
    return best_threshold(probability, target, valid)


class WarmupExponential:
    """LambdaLR factor per optimiser step: linear warm-up from ``1 / warmup_steps`` to 1 over
    ``warmup_epochs`` epochs, then ``decay_per_epoch ** (epochs since warm-up)`` applied
    continuously per step."""

    def __init__(self, steps_per_epoch: float, warmup_epochs: float, decay_per_epoch: float):
        self.steps_per_epoch = float(steps_per_epoch)
        self.warmup_steps = float(warmup_epochs) * self.steps_per_epoch
        self.decay_per_epoch = float(decay_per_epoch)

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        return self.decay_per_epoch ** ((step - self.warmup_steps) / self.steps_per_epoch)


class SegmenterModule(L.LightningModule):
    """Static/dynamic segmenter (SalsaNext by default) with LiDAR-MOS training.

    Batches are :class:`SegmentationDataset` dicts. Loss over occupied cells (``valid``):
    ``ce_weight * weighted CE + lovasz_weight * Lovasz-softmax``. SGD with linear warm-up over
    ``warmup_epochs`` then ``x decay_per_epoch`` per epoch, stepped per optimiser step.

    Logged: ``train/loss``, ``train/ce``, ``train/lovasz``, ``{val,test}/loss`` and, per
    epoch, ``{val,test}/`` + ``METRIC_NAMES`` (occupied cells) and the same + ``_all_cells``
    (all cells, non-occupied predicted static); all with ``sync_dist=True``.

    Args:
        in_channels: 4 + number of RGM offsets.
        width, dropout: network size and dropout (see ``SalsaNext``).
        class_weights: ``[static, dynamic]`` CE weights (e.g.
            ``SegmenterDataModule.class_weights()``); None: unweighted.
        lr, momentum, weight_decay: SGD.
        warmup_epochs, decay_per_epoch: learning-rate schedule.
        ce_weight, lovasz_weight: loss mix.
        per_image_loss: average both losses per image instead of over all occupied cells of the
            batch. With per-image losses (and BatchNorm statistics shared across processes:
            ``Trainer(sync_batchnorm=True)``, GPUs only) a step of N DDP processes with batch b
            equals a step of one process with batch N*b, since DDP averages the processes'
            gradients. The default (False, as LiDAR-MOS) couples all cells of a batch (weighted
            mean CE, Lovasz over the whole batch), which DDP only approximates.
        log_figures: log an SGM / RGM / prediction / truth figure per validation epoch, when
            the logger is an ``MLFlowLogger`` (rank zero only).
        network: segmenter name in ``dynocc.models``.
        channels_last: keep weights and inputs in channels-last memory format (measured on the
            2-core CPU at 128 x 128, batch 8: about 20 % faster training steps).
        decision_threshold: an occupied cell is dynamic where its softmax probability of
            "dynamic" exceeds this (0.5: argmax). ``train_segmenter`` can calibrate it on the
            validation split (:func:`calibrate_threshold`) and stores it in the checkpoint.
        rgm_offsets: the RGM offsets (frames) of the input channels, in order; recorded for
            :mod:`dynocc.runtime`. None: not recorded.
        representation: the grid store's representation parameters (see
            :class:`dynocc.lit.predictor.PredictorModule`); None: not recorded.
    """

    def __init__(
        self,
        in_channels: int,
        width: float = 1.0,
        dropout: float = 0.2,
        class_weights: list[float] | None = None,
        lr: float = 0.01,
        momentum: float = 0.9,
        weight_decay: float = 1e-4,
        warmup_epochs: float = 1.0,
        decay_per_epoch: float = 0.99,
        ce_weight: float = 1.0,
        lovasz_weight: float = 1.0,
        per_image_loss: bool = False,
        log_figures: bool = True,
        network: str = "salsanext",
        channels_last: bool = False,
        decision_threshold: float = 0.5,
        rgm_offsets: list[int] | None = None,
        representation: dict | None = None,
    ):
        super().__init__()
        if not 0.0 < decision_threshold < 1.0:
            raise ValueError(f"decision_threshold must be in (0, 1), got {decision_threshold}")
        if class_weights is not None:
            class_weights = [float(w) for w in class_weights]
        self.save_hyperparameters()
        self.net = build_segmenter(
            network, in_channels=in_channels, num_classes=2, width=width, dropout=dropout
        )
        if channels_last:
            self.net = self.net.to(memory_format=torch.channels_last)
        weights = torch.tensor(class_weights if class_weights is not None else [1.0, 1.0])
        self.register_buffer("class_weights", weights, persistent=False)
        self.metrics = nn.ModuleDict(
            {
                f"{stage}_{scope}": SegmentationScores()
                for stage in ("val", "test")
                for scope in ("occupied", "all")
            }
        )
        self.steps_per_epoch: float | None = None
        self._example: dict[str, np.ndarray] | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` -> ``(B, 2, H, W)`` logits (static, dynamic)."""
        if self.hparams.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.net(x)

    # -- losses

    def _losses(
        self, logits: torch.Tensor, batch: dict
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        target, valid = batch["target"], batch["valid"]
        per_image = self.hparams.per_image_loss
        ce = masked_cross_entropy(logits, target, valid, self.class_weights, per_image=per_image)
        lovasz = lovasz_softmax(logits, target, valid, per_image=per_image)
        loss = self.hparams.ce_weight * ce + self.hparams.lovasz_weight * lovasz
        return loss, ce, lovasz

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        logits = self(batch["input"])
        loss, ce, lovasz = self._losses(logits, batch)
        size = batch["input"].shape[0]
        self.log(
            "train/loss",
            loss,
            on_step=True,
            on_epoch=True,
            prog_bar=True,
            sync_dist=True,
            batch_size=size,
        )
        self.log("train/ce", ce, on_step=False, on_epoch=True, sync_dist=True, batch_size=size)
        self.log(
            "train/lovasz", lovasz, on_step=False, on_epoch=True, sync_dist=True, batch_size=size
        )
        self.log("train/lr", self.optimizers().param_groups[0]["lr"], on_step=True, on_epoch=False)
        return loss

    # -- evaluation

    @staticmethod
    def dynamic_probability(logits: torch.Tensor, occupied: torch.Tensor) -> torch.Tensor:
        """``(B, H, W)`` softmax probability of "dynamic", 0 on non-occupied cells."""
        return logits.softmax(dim=1)[:, 1] * occupied.to(logits.dtype)

    def _evaluate(self, batch: dict, stage: str, batch_idx: int) -> None:
        logits = self(batch["input"])
        loss, _, _ = self._losses(logits, batch)
        size = batch["input"].shape[0]
        self.log(
            f"{stage}/loss", loss, on_step=False, on_epoch=True, sync_dist=True, batch_size=size
        )
        valid = batch["valid"]
        pred = (self.dynamic_probability(logits, valid) > self.hparams.decision_threshold).long()
        target = batch["target"].long()
        self.metrics[f"{stage}_occupied"].update(pred[valid], target[valid])
        self.metrics[f"{stage}_all"].update(pred.flatten(), target.flatten())
        if stage == "val" and batch_idx == 0 and self._example is None:
            self._example = {
                "input": batch["input"][0].detach().cpu().numpy(),
                "pred": pred[0].bool().cpu().numpy(),
                "target": target[0].bool().cpu().numpy(),
            }

    def _log_metrics(self, stage: str) -> dict[str, float]:
        logged = {}
        for scope, suffix in (("occupied", ""), ("all", ALL_CELLS_SUFFIX)):
            scores = self.metrics[f"{stage}_{scope}"]
            for name, value in scores.compute().items():
                self.log(f"{stage}/{name}{suffix}", value, sync_dist=True)
                logged[f"{name}{suffix}"] = float(value)
            scores.reset()
        return logged

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate(batch, "val", batch_idx)

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate(batch, "test", batch_idx)

    def on_validation_epoch_end(self) -> None:
        self._log_metrics("val")
        if not self.trainer.sanity_checking:
            self._log_figure()
        self._example = None

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test")

    def predict_step(
        self, batch: dict, batch_idx: int, dataloader_idx: int = 0
    ) -> dict[str, torch.Tensor]:
        """``{"probability": (B, H, W) float, "mask": (B, H, W) bool}``; non-occupied cells
        get probability 0 and are static; ``mask`` applies ``decision_threshold``.
        ``batch``: a dataset dict (its ``target`` and ``valid`` are passed through) or an
        input tensor."""
        inputs = batch["input"] if isinstance(batch, dict) else batch
        occupied = inputs[:, int(Cell.OCCUPIED)] > 0.5
        probability = self.dynamic_probability(self(inputs), occupied)
        out = {"probability": probability, "mask": probability > self.hparams.decision_threshold}
        if isinstance(batch, dict) and "target" in batch:
            out.update(target=batch["target"], valid=batch["valid"])
        return out

    # -- figures

    def _log_figure(self) -> None:
        from dynocc.lit.artifacts import log_figure, mlflow_figure_logger
        from dynocc.viz.grids import grid_panels, mask_rgb, rgm_rgb, sgm_rgb

        logger = mlflow_figure_logger(self)
        if logger is None or self._example is None:
            return

        example = self._example
        sgm = example["input"][:NUM_SGM_CLASSES].argmax(axis=0).astype(np.uint8)
        panels = [("SGM", sgm_rgb(sgm))]
        for k, channel in zip(self._rgm_offsets_for_figure(), example["input"][NUM_SGM_CLASSES:]):
            panels.append((f"RGM k={k}" if k is not None else "RGM", rgm_rgb(channel)))
        panels += [
            ("prediction", mask_rgb(example["pred"])),
            ("ground truth", mask_rgb(example["target"])),
        ]
        figure = grid_panels(panels, title=f"validation, epoch {self.current_epoch}")
        log_figure(logger, figure, f"segmentation/val_epoch_{self.current_epoch:03d}.png")

    def _rgm_offsets_for_figure(self) -> list[int | None]:
        datamodule = getattr(self.trainer, "datamodule", None)
        offsets = getattr(datamodule, "rgm_offsets", None)
        count = self.hparams.in_channels - NUM_SGM_CLASSES
        return list(offsets) if offsets is not None and len(offsets) == count else [None] * count

    # -- optimisation

    def configure_optimizers(self):
        optimizer = torch.optim.SGD(
            self.parameters(),
            lr=self.hparams.lr,
            momentum=self.hparams.momentum,
            weight_decay=self.hparams.weight_decay,
        )
        self.steps_per_epoch = self._steps_per_epoch()
        schedule = WarmupExponential(
            self.steps_per_epoch, self.hparams.warmup_epochs, self.hparams.decay_per_epoch
        )
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "step"},
        }

    def _steps_per_epoch(self) -> float:
        """Optimiser steps per epoch (per process under DDP).

        ``ceil(num_training_batches / accumulate_grad_batches)``, which is
        ``estimated_stepping_batches / max_epochs`` except that it stays right when
        ``max_steps`` caps the total; that ratio is the fallback for unsized datasets.
        """
        trainer = self.trainer
        total = trainer.estimated_stepping_batches  # also sets up the train dataloader
        batches = trainer.num_training_batches
        if math.isfinite(batches) and batches > 0:
            return float(math.ceil(batches / trainer.accumulate_grad_batches))
        if math.isfinite(total) and trainer.max_epochs and trainer.max_epochs > 0:
            return max(1.0, total / trainer.max_epochs)
        raise ValueError(
            "cannot derive steps per epoch: give the Trainer max_epochs and a sized dataset"
        )


__all__ = [
    "SegmenterModule",
    "WarmupExponential",
    "calibrate_threshold",
]
