"""What the motion metrics need beyond the occupancy probabilities: the regions of the true
movers and of a copy's ghost, the cells each target frame observed, and the flow fields.

Notation for the predicted (future) frame ``k`` of a window whose first ``k0`` frames are
observed (``k = k0 .. T - 1``, step ``s = k - k0 + 1`` = 1 .. S):

* ``D_k`` (``moving``): the store's ground-truth dynamic mask of frame ``k`` (the
  OCCUPIED cells holding a dynamic return, ``true_mask`` of the window).
* ``G_k`` (``ghost``): ``D_{k0-1}``, the last observed frame's moving cells, carried into
  frame ``k`` by the ego's **recorded** motion only (nearest cell, the rule of
  :func:`dynocc.grids.warp.warp_classes`; cells with no source are 0): where a copy of
  the last observed frame leaves its ghost. It always uses the recorded poses, whatever
  poses the forecast itself used.
* ``R_k = D_k ∪ G_k``: the region of the moving-object metrics.
* ``observed``: the target frame's SGM cells that are FREE or OCCUPIED; ``occupied``: its
  SGM cells that are OCCUPIED.
* ``true_flow``: the stored backward flow of frame ``k``, ``(dx, dy)`` metres along frame
  ``k``'s vehicle x (forward) and y (left), from where a labelled object's point is at
  ``k`` to where it was at ``k - 1``, ego motion removed; NaN where unknown, 0 off
  labelled objects. ``object_id``: the cell's labelled track id, -1 none.
* ``pred_flow``: the forecast's flow of the same definition per predicted step, or None
  when the forecast moves nothing but the ego.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from dynocc.grids import Cell


@dataclass
class MetricContext:
    """The motion inputs of the metrics for a batch of ``B`` windows and ``S`` predicted
    steps (module doc). ``moving``, ``ghost``, ``observed`` and ``occupied`` are 0 / 1
    float64; every field is a torch tensor on the inputs' device (numpy is accepted and
    converted by :meth:`to`).

    Attributes:
        moving: ``(B, S, H, W)`` ``D_k``, the true moving cells.
        ghost: ``(B, S, H, W)`` ``G_k``, the last observed frame's moving cells carried
            into frame ``k`` by the recorded ego poses.
        observed: ``(B, S, H, W)`` the target SGM is FREE or OCCUPIED.
        occupied: ``(B, S, H, W)`` the target SGM is OCCUPIED.
        true_flow: ``(B, S, 2, H, W)`` float64 metres, NaN unknown; None when the store
            has no motion labels.
        object_id: ``(B, S, H, W)`` integer track ids, -1 none; None with ``true_flow``.
        pred_flow: ``(B, S, 2, H, W)`` float64 metres, the forecast's backward flow; None
            when the forecast has none.
        motion_labels: ``(B,)`` bool, whether each window's segment has motion labels.
    """

    moving: torch.Tensor
    ghost: torch.Tensor
    observed: torch.Tensor
    occupied: torch.Tensor
    true_flow: torch.Tensor | None
    object_id: torch.Tensor | None
    pred_flow: torch.Tensor | None
    motion_labels: torch.Tensor

    @property
    def steps(self) -> int:
        """``S``, the number of predicted steps."""
        return int(self.moving.shape[1])

    def moving_region(self) -> torch.Tensor:
        """``(B, S, H, W)`` bool ``R_k = D_k ∪ G_k``."""
        return (self.moving > 0.5) | (self.ghost > 0.5)

    def to(self, device=None) -> MetricContext:
        """A copy whose fields are torch tensors on ``device`` (None: where they are; numpy
        fields go to the CPU), the 0 / 1 masks and flows as float64, ids as int64, the
        labels flag as bool."""
        kinds = {
            "object_id": torch.int64,
            "motion_labels": torch.bool,
        }
        values = {}
        for field in fields(self):
            value = getattr(self, field.name)
            if value is not None:
                value = torch.as_tensor(np.asarray(value) if _is_numpy(value) else value)
                value = value.to(device=device, dtype=kinds.get(field.name, torch.float64))
            values[field.name] = value
        return MetricContext(**values)


def motion_context(
    batch: dict,
    observed: int,
    resolution_m: float,
    pred_flow: torch.Tensor | None = None,
) -> MetricContext:
    """The :class:`MetricContext` of a batch of windows of the evaluation.

    Args:
        batch: a collated batch of :class:`dynocc.lit.predictor_data.SequenceDataset` items
            read with ``motion=True``: ``true_mask (B, T, 1, H, W)``, ``poses (B, T, 4, 4)``
            (world from vehicle, metres), ``sgm (B, T, H, W)`` uint8; ``flow
            (B, T, 2, H, W)``, ``object_id (B, T, H, W)`` and ``motion_labels (B,)`` where
            the store has them. Whole grids (``H == W``), not crops.
        observed: ``k0``, the observed frames; the targets are frames ``k0 .. T - 1``.
        resolution_m: the grid's cell size, metres.
        pred_flow: ``(B, S, 2, H, W)`` the forecast's backward flow (metres, each predicted
            frame's vehicle axes), or None.

    Returns the context on the device of ``true_mask``. ``true_flow`` and ``object_id``
    are None when the batch has no ``flow`` or no window has motion labels.
    """
    for key in ("true_mask", "poses", "sgm"):
        if key not in batch:
            raise KeyError(f"motion_context needs batch[{key!r}] (a dataset with motion=True)")
    true_mask = batch["true_mask"]
    if true_mask.ndim == 5:
        true_mask = true_mask[:, :, 0]
    batch_size, frames, height, width = true_mask.shape
    if not 0 < observed < frames:
        raise ValueError(f"observed must be in [1, {frames}), got {observed}")
    if height != width:
        raise ValueError(f"motion_context needs whole square grids, got {height} x {width}")
    device = true_mask.device
    moving = (true_mask > 0.5).to(torch.float64)
    ghost = ghost_masks(moving[:, observed - 1], batch["poses"], observed, resolution_m)
    sgm = torch.as_tensor(batch["sgm"], device=device)[:, observed:]
    occupied = sgm == int(Cell.OCCUPIED)
    seen = occupied | (sgm == int(Cell.FREE))
    labels = batch.get("motion_labels")
    labels = (
        torch.zeros(batch_size, dtype=torch.bool, device=device)
        if labels is None
        else torch.as_tensor(labels, device=device).to(torch.bool).reshape(batch_size)
    )
    true_flow = object_id = None
    if batch.get("flow") is not None and bool(labels.any()):
        true_flow = batch["flow"][:, observed:].to(device=device, dtype=torch.float64)
        object_id = batch["object_id"][:, observed:].to(device=device, dtype=torch.int64)
    steps = frames - observed
    if pred_flow is not None:
        pred_flow = torch.as_tensor(pred_flow).to(device=device, dtype=torch.float64)
        if tuple(pred_flow.shape) != (batch_size, steps, 2, height, width):
            raise ValueError(
                f"pred_flow must be (B, S, 2, H, W) = {(batch_size, steps, 2, height, width)}, "
                f"got {tuple(pred_flow.shape)}"
            )
    return MetricContext(
        moving=moving[:, observed:],
        ghost=ghost,
        observed=seen.to(torch.float64),
        occupied=occupied.to(torch.float64),
        true_flow=true_flow,
        object_id=object_id,
        pred_flow=pred_flow,
        motion_labels=labels,
    )


def ghost_masks(
    last_moving: torch.Tensor, poses: torch.Tensor, observed: int, resolution_m: float
) -> torch.Tensor:
    """``G_k``: the moving cells of frame ``k0 - 1`` carried into every frame ``k >= k0`` by
    the recorded ego motion, ``(B, S, H, W)`` float64 0 / 1 on ``last_moving``'s device.

    Args:
        last_moving: ``(B, H, W)`` 0 / 1 moving cells of frame ``k0 - 1`` (square grids).
        poses: ``(B, T, 4, 4)`` world-from-vehicle poses of the window's frames, metres.
        observed: ``k0``.
        resolution_m: cell size, metres.

    The batched form of :func:`dynocc.grids.warp.warp_classes` with
    :func:`dynocc.grids.warp.relative_se2`: every target cell takes the value of the source
    cell that contains the source point of its centre, 0 where that falls off the grid.
    """
    batch_size, height, width = last_moving.shape
    device = last_moving.device
    poses = torch.as_tensor(poses).to(device="cpu", dtype=torch.float64)
    rows = _inverse_rows(poses[:, observed - 1 : observed], poses[:, observed:])  # (B,S,2,3)
    half = height * resolution_m / 2.0
    centres = half - (torch.arange(height, dtype=torch.float64) + 0.5) * resolution_m
    x, y = centres[:, None], centres[None, :]  # rows: x, columns: y
    x_source = rows[..., 0, 0, None, None] * x + rows[..., 0, 1, None, None] * y
    y_source = rows[..., 1, 0, None, None] * x + rows[..., 1, 1, None, None] * y
    x_source = x_source + rows[..., 0, 2, None, None]
    y_source = y_source + rows[..., 1, 2, None, None]
    source_row = torch.floor((half - x_source) / resolution_m)
    source_col = torch.floor((half - y_source) / resolution_m)
    inside = (source_row >= 0) & (source_row < height) & (source_col >= 0) & (source_col < width)
    flat = torch.where(inside, source_row * width + source_col, torch.zeros_like(source_row))
    steps = flat.shape[1]
    flat = flat.to(device=device, dtype=torch.int64).reshape(batch_size, -1)
    values = torch.gather(last_moving.to(torch.float64).reshape(batch_size, -1), 1, flat)
    values = values.reshape(batch_size, steps, height, width)
    return values * inside.to(device=device, dtype=torch.float64)


def _inverse_rows(pose_from: torch.Tensor, pose_to: torch.Tensor) -> torch.Tensor:
    """The top two rows of the inverse of :func:`dynocc.grids.warp.relative_se2`, batched:
    ``(..., 4, 4)`` poses -> ``(..., 2, 3)`` (target vehicle frame to source, metres)."""
    rotation_to = pose_to[..., :3, :3].transpose(-1, -2)
    relative_rotation = rotation_to @ pose_from[..., :3, :3]
    translation = (rotation_to @ (pose_from[..., :3, 3:] - pose_to[..., :3, 3:]))[..., :2, 0]
    r = relative_rotation
    yaw = torch.atan2(r[..., 1, 0] - r[..., 0, 1], r[..., 0, 0] + r[..., 1, 1])
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    inverse = torch.stack([torch.stack([cos, sin], -1), torch.stack([-sin, cos], -1)], -2)
    offset = -(inverse @ translation[..., None])
    return torch.cat([inverse, offset], dim=-1)


def soft_iou(pred_p: torch.Tensor, truth: torch.Tensor, region: torch.Tensor) -> torch.Tensor:
    """Soft-IoU over ``region`` per map: ``Σ p y / (Σ p + Σ y − Σ p y)``, sums over the
    region's cells, ``(..., H, W) -> (...)`` float64. NaN where the region is empty; 0
    where it is not but neither ``p`` nor ``y`` has any mass there (0 / 0, the limit of
    any small prediction on a region without truth)."""
    weight = region.to(torch.float64)
    p, y = pred_p * weight, truth * weight
    intersection = (p * y).sum(dim=(-2, -1))
    union = p.sum(dim=(-2, -1)) + y.sum(dim=(-2, -1)) - intersection
    value = torch.where(union > 0, intersection / union.clamp_min(1e-300), 0.0)
    return torch.where(weight.sum(dim=(-2, -1)) > 0, value, torch.nan)


def region_mean(values: torch.Tensor, region: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over the ``region`` cells per map, ``(..., H, W) -> (...)``; NaN
    where the region is empty. Cells outside the region never enter (a NaN there is
    ignored)."""
    count = region.sum(dim=(-2, -1))
    total = torch.where(region, values, 0.0).sum(dim=(-2, -1))
    return torch.where(count > 0, total / count.clamp_min(1), torch.nan)


def _is_numpy(value) -> bool:
    return isinstance(value, (np.ndarray, np.generic, bool, int, float))


__all__ = ["MetricContext", "ghost_masks", "motion_context", "region_mean", "soft_iou"]
