"""Occupancy prediction: the Lightning module that trains and evaluates every predictor family.

The module owns what is common (the two training modes' plumbing, the optimiser, NaN guard,
logging, example figures); a family (:mod:`dynocc.lit.families`, picked by ``family_name``)
provides the network, its mode-1 and mode-2 losses and ``predict_future``. The data are
:class:`dynocc.lit.predictor_data.SequenceDataset` windows.

Training modes (``docs/method.md``, "Double-prong prediction")
    * Mode 1 (t+1): teacher forcing over all ``T`` frames.
    * Mode 2 (recursive fine-tune from mode 1): ``observed`` frames, then the model's own
      predictions are fed back.

Evaluation (``val`` / ``test``): :meth:`PredictorModule.predict_future` runs free after
``observed`` frames; logged ``{stage}/loss`` (the mode's loss), ``{stage}/mse`` and
``{stage}/dynamic_mse`` (:class:`dynocc.lit.evaluation.ForecastModule`); on ``test`` with
the forecast's flow (:meth:`PredictorModule.forecast_with_flow`) for the motion metrics.

Non-finite losses raise ``FloatingPointError`` so that a run stops with a clear message (a
checkpoint callback keeps the last good checkpoint).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dynocc.ego_motion import PREDICTION_ERRORS
from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M
from dynocc.lit.ego_frame import (
    EGO_MOTION_MODES,
    FOOTPRINT_MODES,
    FUTURE_POSE_SOURCES,
    LOSS_CELLS,
    OUTSIDE_FILLS,
    PREDICTOR_OUTPUTS,
    ResidualMassHead,
    from_reference_frame,
    future_poses,
    into_frame,
    relative_se2,
    warp,
    window_in_reference_frame,
)
from dynocc.lit.evaluation import ForecastModule
from dynocc.lit.families import PredictorFamily, family_class, family_names


class PredictorModule(ForecastModule):
    """Occupancy predictor of any registered family with the two training modes of the module
    doc. Batches are :class:`dynocc.lit.predictor_data.SequenceDataset` dicts.

    Args:
        family_name: a family registered under ``("family", name)``: ``"double_prong"``,
            ``"prednet"``, ``"predrnnpp"``, ``"mim"`` or a plug-in.
        network_kwargs: keyword arguments of the family's network.
        mode: 1 (t+1, teacher forcing) or 2 (recursive after ``observed``).
        observed: observed frames (paper: 5 of 20).
        lr: Adam learning rate (paper: 1e-4 in mode 1, 1e-5 in mode 2; chosen by the stage).
        dynamic_weight: weight of the dynamic prong's layer-0 error in mode 1 (paper 10).
        full_weight: weight of the fused-mass MAE in mode 2 (paper 10; the dynamic MAE has 1).
        prediction_error: the error of the double prong's and PredNet's losses on predicted
            masses (mode 2, and the residual head's in mode 1): ``"abs"`` (the paper's
            MAE) or ``"square"`` (the squared error, what the evaluation's MSE scores and
            what the RNN baselines train on).
        occupied_weight: weight of the cells whose target is occupied in the losses on
            predicted masses (mode 2 of every family, mode 1 of the RNN baselines and of the
            residual head); 1: the paper's unweighted losses.
        ss_start, ss_steps: scheduled sampling of the RNN baselines in mode 2 (``ss_steps``
            None: decay to 0 over the whole mode-2 run, ``Trainer.estimated_stepping_batches``).
        seed: seed of the family's own random draws (scheduled sampling).
        log_figures: log an example prediction figure (last observed frame, truth and
            prediction at 0.1 / 0.5 / 1.0 / 1.5 s ahead) per validation epoch to an
            ``MLFlowLogger`` (rank zero only).
        mask_source: the mask source the model was trained with (``gt``, ``predicted``,
            ``none``; None for a family that reads no mask): recorded so that evaluation
            feeds the same.
        ego_motion: ``"implicit"`` (the paper: every frame in its own vehicle frame) or
            ``"compensated"`` (:mod:`dynocc.lit.ego_frame`: the family's network sees and
            predicts the window in the vehicle frame of the last observed frame, through a
            zero-initialised :class:`ResidualMassHead`, and the predictions are warped into
            each future vehicle frame).
        future_poses: where a compensated model takes the future poses from when it
            predicts: ``"constant_velocity"`` (the observed poses only) or ``"recorded"``
            (the window's poses: a planner's motion). :attr:`future_pose_source` changes it
            without retraining.
        outside_fill: what a compensated model's future frames hold where its fixed frame's
            grid does not reach (the ego drives into space it has not seen):
            ``"vacuous"`` (unknown; checkpoints from before this option) or ``"border"``
            (the fixed-frame prediction's border cells extended outward;
            :data:`dynocc.ego_motion.OUTSIDE_FILLS`). A rule of the output warp, not
            learned: the losses are computed in the fixed frame.
        loss_cells: where a compensated model's losses count in its fixed frame:
            ``"covered"`` (the cells each target frame's grid covers,
            :func:`dynocc.lit.ego_frame.reference_coverage`; outside, a warped target is
            vacuous only because that frame never looked there) or ``"all"`` (every cell;
            models trained before this option). Implicit models count every cell. Each
            target frame's own ego footprint is left out under ``covered`` (never scored).
        footprint: a compensated model's cells of the ego footprint at the last observed
            frame, which the ego leaves as it drives on: ``"vacuous"`` (forced unknown
            before the output warp, as the ``*_border`` baselines do; models trained before this
            option) or ``"learned"`` (the residual base of frame ``t`` on frame ``t - 1``'s
            footprint is ``vacated_masses``, and the network's prediction there moves out
            with the rest).
        vacated_masses: ``(m_O, m_F)`` of that base under ``footprint="learned"``; the
            stage estimates it from the training windows
            (:meth:`dynocc.lit.predictor_data.SequenceDataset.vacated_footprint_masses`).
            None: ``(0, 0)``, vacuous, which makes an untrained model the ``*_border``
            baseline; with the estimate it is the ``*_border_vacated`` one.
        resolution_m, ego_x_m, ego_y_m: the grid resolution (metres per cell) and the ego
            footprint (vehicle frame, metres) of the compensated warps.
        window: frames per training window (observed + predicted); recorded so that an
            online forecaster (:mod:`dynocc.runtime`) predicts as many frames. None: unknown.
        representation: the grid store's representation parameters the model was trained
            on (``dataclasses.asdict`` of :class:`dynocc.representations.RepresentationParams`),
            recorded for :mod:`dynocc.runtime`; None: not recorded.

    Gradient clipping is the Trainer's (``gradient_clip_val``).
    """

    def __init__(
        self,
        family_name: str = "double_prong",
        network_kwargs: dict | None = None,
        mode: int = 1,
        observed: int = 5,
        lr: float = 1e-4,
        dynamic_weight: float = 10.0,
        full_weight: float = 10.0,
        prediction_error: str = "abs",
        occupied_weight: float = 1.0,
        ss_start: float = 1.0,
        ss_steps: int | None = 50000,
        seed: int = 0,
        log_figures: bool = True,
        mask_source: str | None = None,
        ego_motion: str = "implicit",
        future_poses: str = "constant_velocity",
        outside_fill: str = "vacuous",
        loss_cells: str = "all",
        footprint: str = "vacuous",
        vacated_masses: tuple[float, float] | None = None,
        resolution_m: float = 1.0 / 3.0,
        ego_x_m: tuple[float, float] = EGO_FOOTPRINT_X_M,
        ego_y_m: tuple[float, float] = EGO_FOOTPRINT_Y_M,
        output: str = "direct",
        window: int | None = None,
        representation: dict | None = None,
    ):
        super().__init__()
        #: Validation and test steps also score the mode's training loss (``evaluate``: off).
        self.score_training_loss = True
        if family_name not in family_names():
            raise ValueError(f"family_name must be one of {family_names()}, got {family_name!r}")
        if mode not in (1, 2):
            raise ValueError(f"mode must be 1 or 2, got {mode}")
        if observed < 1:
            raise ValueError(f"observed must be >= 1, got {observed}")
        if ego_motion not in EGO_MOTION_MODES:
            raise ValueError(f"ego_motion must be one of {EGO_MOTION_MODES}, got {ego_motion!r}")
        if future_poses not in FUTURE_POSE_SOURCES:
            raise ValueError(
                f"future_poses must be one of {FUTURE_POSE_SOURCES}, got {future_poses!r}"
            )
        if output not in PREDICTOR_OUTPUTS:
            raise ValueError(f"output must be one of {PREDICTOR_OUTPUTS}, got {output!r}")
        if outside_fill not in OUTSIDE_FILLS:
            raise ValueError(f"outside_fill must be one of {OUTSIDE_FILLS}, got {outside_fill!r}")
        if loss_cells not in LOSS_CELLS:
            raise ValueError(f"loss_cells must be one of {LOSS_CELLS}, got {loss_cells!r}")
        if footprint not in FOOTPRINT_MODES:
            raise ValueError(f"footprint must be one of {FOOTPRINT_MODES}, got {footprint!r}")
        if prediction_error not in PREDICTION_ERRORS:
            raise ValueError(
                f"prediction_error must be one of {PREDICTION_ERRORS}, got {prediction_error!r}"
            )
        network_kwargs = dict(network_kwargs or {})
        self.save_hyperparameters()
        self.hparams["network_kwargs"] = network_kwargs
        self.family: PredictorFamily = family_class(family_name)(self.hparams)
        self.model = self.family.build_network(**network_kwargs)
        residual = output == "residual" or ego_motion == "compensated"
        self.residual_head = ResidualMassHead() if residual else None
        self.future_pose_source = future_poses
        self._ego_masks: dict[int, torch.Tensor] = {}
        self._example: dict[str, np.ndarray] | None = None

    @property
    def compensated(self) -> bool:
        """Whether the model predicts in the fixed frame of the last observed frame."""
        return self.hparams.ego_motion == "compensated"

    @property
    def residual(self) -> bool:
        """Whether the output is a residual over the latest real frame (``output="residual"``)."""
        return self.residual_head is not None

    @property
    def parameter_count(self) -> int:
        """Trainable parameters of the network (and of the residual head, if any)."""
        head = 0
        if self.residual_head is not None:
            head = sum(p.numel() for p in self.residual_head.parameters() if p.requires_grad)
        return self.family.parameter_count(self.model) + head

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["parameter_count"] = self.parameter_count

    def load_model_weights(self, source: dict | Path | str) -> None:
        """Initialise the network from a state dict of the network, or from a
        ``PredictorModule`` checkpoint (e.g. mode 2 from mode 1)."""
        if not isinstance(source, dict):
            from dynocc.lit.checkpoints import read_checkpoint

            checkpoint = read_checkpoint(source)
            state = checkpoint["state_dict"]
            source = {
                k.removeprefix("model."): v for k, v in state.items() if k.startswith("model.")
            }
            head = {
                k.removeprefix("residual_head."): v
                for k, v in state.items()
                if k.startswith("residual_head.")
            }
            if self.residual_head is not None and head:
                self.residual_head.load_state_dict(head)
        self.model.load_state_dict(source)

    # -- forward

    @property
    def learned_footprint(self) -> bool:
        """Whether a compensated model learns what its vacated footprint cells become."""
        return self.compensated and self.hparams.get("footprint", "vacuous") == "learned"

    def network_batch(self, batch: dict, for_loss: bool = False) -> dict:
        """The batch the family's network sees: ``batch`` itself (implicit), or its masses
        and masks warped into the vehicle frame of frame ``observed - 1`` with the recorded
        poses (compensated; the dataset's ``fixed_*`` tensors when it made them, which it
        does before cropping), with ``footprint (B, T, 1, H, W)`` bool, each frame's ego
        footprint there (``footprint="learned"``). ``for_loss`` under
        ``loss_cells="covered"``: with ``valid (B, T, 1, H, W)`` bool, the cells the losses
        count (the dataset's ``fixed_valid``; :func:`window_in_reference_frame` of the
        poses for a batch without ``fixed_masses``)."""
        if not self.compensated:
            return batch
        reference, res = int(self.hparams.observed) - 1, float(self.hparams.resolution_m)
        poses = batch["poses"]
        ego = self._ego_mask(batch["masses"].shape[-1]).to(poses.device)
        if "fixed_masses" in batch:
            fixed = {key: batch[f"fixed_{key}"] for key in ("masses", "mask", "true_mask")}
        else:
            masks = {key: batch[key] for key in ("mask", "true_mask")}
            made = window_in_reference_frame(batch["masses"], masks, poses, reference, res, ego)
            batch = {**batch, **{f"fixed_{key}": value for key, value in made.items()}}
            fixed = {key: made[key] for key in ("masses", "mask", "true_mask")}

        def fixed_tensor(key: str) -> torch.Tensor:
            # a batch that brings fixed_masses (the dataset's, maybe cropped; the runtime's)
            # must bring these too: computed here they would assume a whole, centred grid
            if f"fixed_{key}" not in batch:
                raise KeyError(f"a compensated batch with fixed_masses needs fixed_{key}")
            return batch[f"fixed_{key}"]

        if self.learned_footprint:
            fixed["footprint"] = fixed_tensor("footprint")
        if for_loss and self.hparams.get("loss_cells", "all") == "covered":
            fixed["valid"] = fixed_tensor("valid")
        return {**batch, **fixed}

    def residual_output(
        self, predicted: torch.Tensor, batch: dict, first: int, observed: int
    ) -> torch.Tensor:
        """A family's raw prediction ``(B, F, 2, H, W)`` of frames ``first .. first+F-1`` as
        the model's output: unchanged (``output="direct"``), or through the residual head over the
        latest real frame the network has seen, ``masses[min(t - 1, observed - 1)]`` of the
        network batch (``output="residual"``), ``vacated_masses`` on that frame's ego
        footprint with ``footprint="learned"``."""
        if self.residual_head is None:
            return predicted
        frames = torch.arange(first, first + predicted.shape[1], device=predicted.device)
        source = (frames - 1).clamp(max=observed - 1)
        base = batch["masses"][:, source]
        if self.learned_footprint:
            vacated = torch.tensor(self.hparams.get("vacated_masses") or (0.0, 0.0))
            vacated = vacated.to(device=base.device, dtype=base.dtype).view(2, 1, 1)
            base = torch.where(batch["footprint"][:, source], vacated, base)
        return self.residual_head(predicted, base)

    def _ego_mask(self, size: int) -> torch.Tensor:
        if size not in self._ego_masks:
            from dynocc.grids import GridSpec
            from dynocc.grids.raytrace import ego_footprint_mask

            spec = GridSpec(size=size, resolution_m=float(self.hparams.resolution_m))
            mask = ego_footprint_mask(
                spec, tuple(self.hparams.ego_x_m), tuple(self.hparams.ego_y_m)
            )
            self._ego_masks[size] = torch.from_numpy(mask)
        return self._ego_masks[size]

    def predict_future(self, batch: dict) -> torch.Tensor:
        """``(B, T - observed, 2, H, W)`` predicted masses of frames ``observed .. T-1`` in
        their own vehicle frames, free-running after ``observed`` frames (frames
        ``>= observed`` and, with ``future_pose_source="constant_velocity"``, their poses
        are never read)."""
        return self.forecast(batch, in_current_frame=False)[0]

    def forecast(
        self,
        batch: dict,
        in_current_frame: bool = True,
        pose_source: str | None = None,
        in_own_frames: bool = True,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor]:
        """``(own, current, poses)``: ``own`` ``(B, T - observed, 2, H, W)``, the predictions
        of :meth:`predict_future` (None unless ``in_own_frames``; :meth:`own_frames` makes it
        later); ``current``, the same frames in the vehicle frame of the last observed
        frame ``observed - 1`` (None unless ``in_current_frame``): a compensated model's own
        fixed-frame output (where the ego's future footprint is not marked: ``own`` fills
        each future footprint with the last observed masses), an implicit model's
        predictions warped back with the future poses; and ``poses`` ``(B, T, 4, 4)``, the
        world-from-vehicle poses of the window with the future ones from ``pose_source``
        (default :attr:`future_pose_source`), what an online forecaster reports. An
        implicit model always computes ``own``."""
        k = int(self.hparams.observed)
        poses = future_poses(batch["poses"], k, pose_source or self.future_pose_source)
        if not self.compensated:
            own = self.family.predict_future(self, batch)
            current = (
                into_frame(own, poses[:, k:], poses[:, k - 1], float(self.hparams.resolution_m))
                if in_current_frame
                else None
            )
            return own, current, poses
        predicted = self.family.predict_future(self, self.network_batch(batch))
        last_observed = batch["masses"][:, k - 1]
        own = self.own_frames(predicted, last_observed, poses) if in_own_frames else None
        return own, predicted if in_current_frame else None, poses

    def forecast_with_flow(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor | None]:
        """:meth:`predict_future`'s masses (bit for bit) and the family's backward flow
        (:meth:`PredictorFamily.predict_future_with_flow`; None for a family that forecasts
        no motion) in each future frame's own vehicle axes: a compensated model's through
        :meth:`own_flow` with the poses its masses are warped with."""
        if not self.compensated:
            return self.family.predict_future_with_flow(self, batch)
        k = int(self.hparams.observed)
        poses = future_poses(batch["poses"], k, self.future_pose_source)
        predicted, flow = self.family.predict_future_with_flow(self, self.network_batch(batch))
        own = self.own_frames(predicted, batch["masses"][:, k - 1], poses)
        return own, None if flow is None else self.own_flow(flow, poses)

    def own_flow(self, flow: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """A compensated model's flow ``(B, T - observed, 2, H, W)`` (metres per frame along
        the fixed frame's axes) in each future frame's vehicle frame (``poses`` as in
        :meth:`own_frames`): every cell takes the vector of the fixed-frame cell holding its
        centre (nearest, 0 off the grid: a bilinear mix with the zeros beside an object
        would shorten its vectors), rotated into that frame's axes, 0 on the ego footprint;
        the rule of :mod:`dynocc.object_baselines`. Float32."""
        k, (batch, steps) = int(self.hparams.observed), flow.shape[:2]
        reference = poses[:, k - 1 : k].expand(-1, steps, -1, -1)
        transforms = relative_se2(reference, poses[:, k:]).reshape(batch * steps, 3, 3)
        res = float(self.hparams.resolution_m)
        moved = warp(flow.float().flatten(0, 1), transforms, res, "nearest").double()
        turned = torch.einsum("nij,njhw->nihw", transforms[:, :2, :2], moved)
        turned = turned.float().reshape(flow.shape)
        ego = self._ego_mask(flow.shape[-1]).to(flow.device)
        return torch.where(ego, torch.zeros((), dtype=turned.dtype), turned)

    def own_frames(
        self, predicted: torch.Tensor, last_observed: torch.Tensor, poses: torch.Tensor
    ) -> torch.Tensor:
        """A compensated model's ``predicted`` ``(B, T - observed, 2, H, W)`` (in the vehicle
        frame of frame ``observed - 1``) in each future frame's own vehicle frame: the
        ``own`` of :meth:`forecast`, from the window's ``last_observed`` ``(B, 2, H, W)``
        masses (``masses[:, observed - 1]``, the future footprints' fill) and the ``poses``
        ``(B, T, 4, 4)`` it returned."""
        return from_reference_frame(
            predicted,
            poses,
            int(self.hparams.observed),
            float(self.hparams.resolution_m),
            self._ego_mask(predicted.shape[-1]),
            last_observed,
            outside=str(self.hparams.outside_fill),
            vacate_footprint=not self.learned_footprint,
        )

    def compute_loss(self, batch: dict, training: bool = False) -> tuple[torch.Tensor, dict]:
        """``(loss, parts)`` of the mode (the family's, on :meth:`network_batch`: in the
        fixed frame for a compensated model). ``training``: a family may use scheduled
        sampling in mode 2; otherwise it never teacher-forces."""
        batch = self.network_batch(batch, for_loss=True)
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
        # the training loss on held-out windows (val/loss, test/loss); `evaluate` scores the
        # forecast only and turns it off (score_training_loss), which saves a forward pass
        extra = {}
        if self.score_training_loss:
            extra["loss"] = self.compute_loss(batch, training=False)[0]
        k = int(self.hparams.observed)
        if stage == "test":  # the test split also scores the forecast's motion (flow_epe)
            future, flow = self.forecast_with_flow(batch)
        else:
            future, flow = self.predict_future(batch), None
        if stage == "val" and self._example is None:
            self._example = {
                "observed": batch["masses"][0, k - 1].detach().float().cpu().numpy(),
                "truth": batch["masses"][0, k:].detach().float().cpu().numpy(),
                "predicted": future[0].detach().float().cpu().numpy(),
            }
        return self._forecast_metrics(batch, future, stage, extra=extra, flow=flow)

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
                self.hparams.family_name,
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
