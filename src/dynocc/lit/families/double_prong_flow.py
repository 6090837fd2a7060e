"""Double prong with explicit motion (:mod:`dynocc.models.double_prong_flow`): a predicted
velocity field moves the dynamic layer forward, the static prong is a residual over the
static layer, Dempster's rule fuses them. See ``docs/method.md``, "Double prong with
explicit motion". Compensated ego motion only (the motion is predicted in the fixed frame).

Prongs, for each future step ``s = 1 .. F`` (fixed frame of the last observed frame k - 1):
    * dynamic: the network's ``dynamic[s]``, the layer ``D = masses[k-1] * M[k-1]`` (``M``
      the mask grown through occupied cells, :meth:`DoubleProngFlowFamily.dynamic_mask`) moved
      by ``s v`` and refined;
    * static: ``S' = ResidualMassHead(D, S)`` (the module's head, with its learned footprint;
      once per window) over the static layer ``S = masses[k-1] * (1 - M[k-1])``; then, with
      ``a_s`` the occupied mass the move brings into a cell and ``e_s = max(D_O - a_s, 0)``
      what it takes away, the static evidence is discounted where the dynamic layer arrives
      (``S' * (1 - a_s)``) and the cells it leaves get free mass ``e_s``.
    * fused: ``dempster_fuse(static, dynamic)``. With a zero velocity ``a_s = D_O`` and
      ``e_s = 0``, so the untrained model is the last observed frame exactly.

Forecast motion (``flow_epe``): on the cells step ``s``'s move reaches, the backward flow
``-v * resolution_m`` (metres per frame, the fixed frame's axes), 0 elsewhere
(:meth:`DoubleProngFlowFamily.predict_future_with_flow`); the module turns it into each
future frame's axes (:meth:`dynocc.lit.predictor.PredictorModule.own_flow`).

Mask source ``none`` (the data's masks are all static): every occupied cell of a frame
(``p >= OCCUPIED_FROM``) is in the dynamic layer; the flow loss keeps the velocity of the
cells that do not move at zero.

Losses (both modes; ``F`` future frames):
    * ``flow``: SmoothL1 (beta 1 cell per frame) between ``v`` and the true velocity of the
      last observed frame, ``-flow[k-1] / resolution`` (the store's backward flow, metres
      per frame along the fixed frame's axes), weighted 1 on moving cells, ``STILL_WEIGHT``
      on the cells of the dynamic layer that do not move and ``BACKGROUND_WEIGHT`` elsewhere
      (MotionNet's 0.005); only windows with motion labels and finite flow count.
    * ``occupancy``: binary cross-entropy of the fused occupancy probability against the
      target's over the first ``h`` future frames (``loss_cells``), moving cells (the
      target's true dynamic mask and the dynamic layer) weighted ``1 + dynamic_weight``.
    * ``trust``: the squared error of the prior's trust ``g`` against the prior's best scale
      on each cell (:func:`trust_loss`: 1 where the prior is the true motion), weighted
      ``TRUST_WEIGHT``: without it the gate, which starts at zero, stays near zero within the
      demo's budget while the head fits the velocity on its own.
    * ``loss = flow + TRUST_WEIGHT * trust + full_weight * occupancy``; with ``full_weight``
      0 (and flow in the batch) only the velocity is computed, not the moved frames. Mode 1: ``h`` grows from 1 to ``F`` over
      the mode's optimiser steps (a curriculum); mode 2: ``h = F``.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from dynocc.lit.families._base import Batch, LossParts, PredictorFamily, loss_cells
from dynocc.metrics.occupancy import OCCUPIED_FROM, occupancy_probability
from dynocc.models import build
from dynocc.models.double_prong import dempster_fuse, valid_masses
from dynocc.models.double_prong_flow import carried_velocity, grow_mask
from dynocc.motion_prior import registered_velocity_prior, tracker_prior_and_objects
from dynocc.registry import register

#: Weight of the flow loss on the dynamic layer's cells whose true flow is zero.
STILL_WEIGHT = 0.05
#: Weight of the flow loss on every other cell (MotionNet's background weight).
BACKGROUND_WEIGHT = 0.005
#: True flow (metres per frame) above which a cell counts as moving.
MOVING_FROM_M = 1e-3
#: Weight of the trust loss (:func:`trust_loss`) beside the flow loss.
TRUST_WEIGHT = 1.0
#: Prior speed (cells per frame) from which a cell's trust is supervised.
PRIOR_FROM_CELLS = 0.25


def occupied_cells(masses: torch.Tensor) -> torch.Tensor:
    """``(..., 1, H, W)`` float 0/1: the cells of ``masses (..., 2, H, W)`` with ``p >=
    OCCUPIED_FROM`` (the dynamic layer's cells under mask source ``none``)."""
    return (occupancy_probability(masses) >= OCCUPIED_FROM).unsqueeze(-3).to(masses.dtype)


def flow_loss(
    velocity: torch.Tensor,
    flow: torch.Tensor,
    labelled: torch.Tensor,
    layer_cells: torch.Tensor,
    resolution_m: float,
) -> torch.Tensor:
    """Weighted SmoothL1 of ``velocity (B, 2, H, W)`` (cells per frame) against the true
    velocity ``-flow / resolution_m`` of ``flow (B, 2, H, W)`` (backward flow, metres, NaN
    unknown); ``labelled (B,)`` bool, ``layer_cells (B, 1, H, W)`` the dynamic layer. Zero
    (with a graph) where nothing is labelled."""
    known = torch.isfinite(flow).all(dim=1, keepdim=True) & labelled.view(-1, 1, 1, 1)
    flow = torch.where(known, flow, torch.zeros((), dtype=flow.dtype))
    target = -flow / float(resolution_m)
    moving = flow.norm(dim=1, keepdim=True) > MOVING_FROM_M
    weight = torch.full_like(target[:, :1], BACKGROUND_WEIGHT)
    weight = torch.where(layer_cells > 0.5, torch.full_like(weight, STILL_WEIGHT), weight)
    weight = torch.where(moving, torch.ones_like(weight), weight) * known
    error = F.smooth_l1_loss(velocity.float(), target, reduction="none", beta=1.0).sum(1, True)
    return (error * weight).sum() / weight.sum().clamp(min=1.0)


def trust_loss(
    trust: torch.Tensor,
    prior: torch.Tensor,
    flow: torch.Tensor,
    labelled: torch.Tensor,
    resolution_m: float,
) -> torch.Tensor:
    """Mean squared error of the trust ``g`` in the prior, ``trust (B, 1, H, W)``, against
    the best scale of the prior on each cell, ``clamp(<P, t> / |P|^2, 0, 1)`` with ``P =
    prior (B, 2, H, W)`` and ``t = -flow / resolution_m`` the true velocity (cells per
    frame; ``flow (B, 2, H, W)`` backward flow in metres, NaN unknown), over the cells of
    labelled windows (``labelled (B,)``) with a known flow and a prior of at least
    :data:`PRIOR_FROM_CELLS`: 1 where the prior is the motion, 0 where the cell is still.
    Zero (with a graph) where no cell counts."""
    known = torch.isfinite(flow).all(dim=1, keepdim=True) & labelled.view(-1, 1, 1, 1)
    target = -torch.where(known, flow, torch.zeros((), dtype=flow.dtype)) / float(resolution_m)
    prior = prior.float()
    power = (prior * prior).sum(dim=1, keepdim=True)
    counted = known & (power >= PRIOR_FROM_CELLS**2)
    best = ((prior * target.float()).sum(dim=1, keepdim=True) / power.clamp(min=1e-12)).clamp(0, 1)
    error = (trust.float() - best) ** 2 * counted
    return error.sum() / counted.sum().clamp(min=1)


@register("family", "double_prong_flow")
class DoubleProngFlowFamily(PredictorFamily):
    """Reads the dynamic masks; trains on the store's ground-truth flow (``needs_motion``)."""

    network = "double_prong_flow"
    reads_masks = True
    #: The training windows carry ``flow``, ``object_id`` and ``motion_labels``.
    needs_motion = True

    def __init__(self, hparams: Any) -> None:
        super().__init__(hparams)
        if hparams.get("ego_motion", "implicit") != "compensated":
            raise ValueError(
                "family double_prong_flow predicts in the fixed frame: "
                "ego_motion must be 'compensated'"
            )

    def build_network(self, **kwargs: Any):
        return build(
            "predictor_network", self.network, observed=int(self.hparams.observed), **kwargs
        )

    def dynamic_mask(self, batch: Batch, network) -> torch.Tensor:
        """``(B, T, 1, H, W)``: the batch's mask, grown through occupied cells by the
        ``network``'s ``mask_growth_cells`` (:func:`dynocc.models.double_prong_flow.grow_mask`),
        or its occupied cells under ``none``; never the ego's own footprint
        (``batch["footprint"]`` where the batch has it: those cells are the learned
        footprint's, and the output warp moves the ego), which neither seeds nor relays
        the growth."""
        occupied = occupied_cells(batch["masses"])
        outside_ego = None
        if batch.get("footprint") is not None:
            outside_ego = (~batch["footprint"]).to(occupied.dtype)
            occupied = occupied * outside_ego
        if self.hparams.get("mask_source") == "none":
            return occupied
        mask = batch["mask"].to(batch["masses"].dtype)
        if outside_ego is not None:
            mask = mask * outside_ego
        return grow_mask(mask, occupied, int(network.mask_growth_cells))

    def velocity_prior(
        self, batch: Batch, mask: torch.Tensor, network
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(prior (B, 2, H, W), objects (B, H, W))``: each cell's track number (0: none)
        from the object tracker on the observed cells of ``mask``
        (:func:`dynocc.motion_prior.tracker_prior_and_objects`) and, on the last observed
        cells, the velocity (cells per frame) the ``network``'s ``velocity_prior`` names:
        the tracks' centroid velocities (0 off the tracks) or the registered velocities
        (:func:`dynocc.motion_prior.registered_velocity_prior`: each track's on its cells,
        each other occupied cell's of the dynamic layer on it). The network batch's frames are all in the last observed frame's vehicle
        frame, so that frame's pose stands for every frame's."""
        k = int(self.hparams.observed)
        poses = batch["poses"][:, k - 1 : k].expand(-1, k, -1, -1)
        resolution = float(self.hparams.resolution_m)
        prior, objects = tracker_prior_and_objects(batch["masses"], mask, poses, k, resolution)
        if network.velocity_prior == "registered":
            prior = registered_velocity_prior(batch["masses"], mask, objects, k)
        return prior, objects

    def prongs(self, module, batch: Batch, steps: int) -> dict[str, torch.Tensor]:
        """The network's outputs plus ``static``, ``fused (B, steps, 2, H, W)`` and the
        velocity ``prior (B, 2, H, W)`` (:meth:`velocity_prior`)."""
        k = int(self.hparams.observed)
        masses, mask = batch["masses"], self.dynamic_mask(batch, module.model)
        prior, objects = self.velocity_prior(batch, mask, module.model)
        out = module.model(masses, mask, observed=k, steps=steps, prior=prior, objects=objects)
        arrived = out["moved"][:, :, 0]  # (B, F, H, W)
        left = (out["layer"][:, None, 0] - arrived).clamp(min=0.0)
        static_window = masses[:, :k] * (1.0 - mask[:, :k].to(masses.dtype))
        # the head once (its base S is the same for every step); it sees the dynamic layer
        raw = out["layer"][:, None]
        static = module.residual_output(raw, {**batch, "masses": static_window}, k, k)
        keep = 1.0 - arrived.clamp(0.0, 1.0)
        s_o, s_f = valid_masses(static[:, :1, 0] * keep, static[:, :1, 1] * keep + left)
        static = torch.stack([s_o, s_f], dim=2)
        out.update(static=static, fused=dempster_fuse(static, out["dynamic"]), mask=mask)
        out["prior"] = prior
        return out

    def predict_future(self, module, batch: Batch) -> torch.Tensor:
        steps = batch["masses"].shape[1] - int(self.hparams.observed)
        return self.prongs(module, batch, steps)["fused"]

    def predict_future_with_flow(self, module, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """The fused masses of :meth:`predict_future` (the same computation) and the move's
        backward flow ``(B, F, 2, H, W)`` float32 (dx, dy), metres per frame along the fixed
        frame's axes: ``-v * resolution_m`` of what step ``s``'s splat brings into a cell
        (:func:`dynocc.models.double_prong_flow.carried_velocity`, weighted by the layer's
        occupied mass), 0 where nothing moved in; the ego's motion is not in it (the
        store's convention)."""
        steps = batch["masses"].shape[1] - int(self.hparams.observed)
        out = self.prongs(module, batch, steps)
        velocity = carried_velocity(out["layer"][:, 0], out["velocity"], steps)
        return out["fused"], -velocity * float(self.hparams.resolution_m)

    def horizon(self, module, future: int) -> int:
        """Future frames the mode-1 occupancy loss counts at this optimiser step: 1 at the
        first step, ``future`` at the last (``Trainer.estimated_stepping_batches``); all of
        them outside a trainer."""
        if not module.training:  # (a test-only Trainer has no training steps to estimate)
            return future
        trainer = getattr(module, "_trainer", None)
        total = int(getattr(trainer, "estimated_stepping_batches", 0) or 0) if trainer else 0
        if total <= 1:
            return future
        fraction = min(int(module.global_step) / (total - 1), 1.0)
        return 1 + int(round(fraction * (future - 1)))

    def losses(self, module, batch: Batch, horizon: int | None) -> tuple[torch.Tensor, LossParts]:
        k = int(self.hparams.observed)
        masses = batch["masses"]
        future = masses.shape[1] - k
        steps = future if horizon is None else horizon
        weight_occupancy = float(self.hparams.full_weight)
        if weight_occupancy == 0.0 and "flow" in batch:
            # flow only: the velocity is all the loss reads (no move, fusion or occupancy)
            mask = self.dynamic_mask(batch, module.model)
            prior, objects = self.velocity_prior(batch, mask, module.model)
            features, velocity = module.model.motion(masses, mask, k, prior, objects)
            out = {"velocity": velocity, "mask": mask, "prior": prior}
            out["trust"] = module.model.trust(features)
        else:
            out = self.prongs(module, batch, steps)
        parts: LossParts = {}
        if "flow" in batch:
            labelled = batch.get("motion_labels")
            if labelled is None:
                labelled = torch.ones(masses.shape[0], dtype=torch.bool, device=masses.device)
            layer_cells = out["mask"][:, k - 1] * occupied_cells(masses[:, k - 1])
            flow = batch["flow"][:, k - 1].to(masses.device)
            resolution = float(self.hparams.resolution_m)
            parts["flow"] = flow_loss(
                out["velocity"], flow, labelled.bool(), layer_cells, resolution
            )
            parts["trust"] = trust_loss(
                out["trust"], out["prior"], flow, labelled.bool(), resolution
            )
        motion = parts["flow"] + TRUST_WEIGHT * parts["trust"] if "flow" in parts else 0.0
        if "fused" not in out:
            return motion, parts
        target = occupancy_probability(masses[:, k : k + steps]).float().clamp(0.0, 1.0)
        predicted = occupancy_probability(out["fused"]).float().clamp(1e-4, 1.0 - 1e-4)
        moving = batch["true_mask"][:, k : k + steps, 0].float()
        moving = torch.maximum(moving, out["mask"][:, k - 1 : k, 0].float())
        weight = 1.0 + float(self.hparams.dynamic_weight) * moving
        valid = loss_cells(batch)
        if valid is not None:
            weight = weight * valid[:, k - 1 : k - 1 + steps, 0].to(weight.dtype)
        # written out: autocast refuses F.binary_cross_entropy on some devices
        bce = -(target * predicted.log() + (1.0 - target) * (1.0 - predicted).log())
        parts["occupancy"] = (bce * weight).sum() / weight.sum().clamp(min=1.0)
        loss = motion + weight_occupancy * parts["occupancy"]
        return loss, parts

    def mode1_loss(self, module, batch: Batch) -> tuple[torch.Tensor, LossParts]:
        future = batch["masses"].shape[1] - int(self.hparams.observed)
        return self.losses(module, batch, self.horizon(module, future))

    def mode2_loss(self, module, batch: Batch, training: bool) -> tuple[torch.Tensor, LossParts]:
        return self.losses(module, batch, None)

    def training_logs(self, module) -> dict[str, float]:
        if int(self.hparams.mode) != 1:
            return {}
        future = int(self.hparams.get("window") or 20) - int(self.hparams.observed)
        return {"horizon": float(self.horizon(module, future))}


__all__ = ["DoubleProngFlowFamily", "flow_loss", "occupied_cells", "trust_loss"]
