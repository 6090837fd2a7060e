"""Ego motion made explicit for the predictors (``predictor.ego_motion: compensated``).

In the paper's setting (``implicit``) every eOGM of a window is seen in its own vehicle
frame, so a network must learn the ego's motion from the data. ``compensated`` instead:

1. warps every frame of the window into the vehicle frame of the last observed frame
   ``k - 1`` (:func:`to_reference_frame`, recorded poses: they are known for observed frames,
   and training may use them for the targets too);
2. lets the network predict in that fixed frame, as a residual over the last observed grid
   (:class:`ResidualMassHead`, zero-initialised: an untrained model is the static world;
   with ``predictor.footprint: learned`` the cells the ego leaves start from masses the
   stage estimates from the training windows instead);
3. warps each predicted frame ``t`` into its own future vehicle frame
   (:func:`from_reference_frame`) with future poses from :func:`future_poses`:
   ``constant_velocity`` (extrapolated from the observed poses only; the fair setting) or
   ``recorded`` (the dataset's poses, standing for a planner's intended motion). Future
   cells the fixed frame's grid does not reach take its border cells (``outside="border"``,
   ``predictor.outside_fill``'s default) or stay vacuous.

The warps are differentiable (``torch.nn.functional.grid_sample``) and follow
:mod:`dynocc.grids.warp` exactly: vehicle frame x forward, y left, metres; row
``u = (half - x) / res``, column ``v = (half - y) / res``; inverse mapping of the target
cell centres; bilinear between source cell centres, or nearest cell for masks; outside the
grid vacuous (zero) mass by default (the observed frames' warp into the fixed frame always:
an input holds only what was observed), or the border cells. Tests compare them with ``grids.warp.warp_masses``.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dynocc.baselines import constant_velocity_poses
from dynocc.ego_motion import (
    EGO_MOTION_MODES,
    FOOTPRINT_MODES,
    FUTURE_POSE_SOURCES,
    LOSS_CELLS,
    OUTSIDE_FILLS,
    PREDICTOR_OUTPUTS,
)
from dynocc.grids.warp import relative_se2 as relative_se2_numpy


def relative_se2(pose_from: torch.Tensor, pose_to: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` float64 SE(2) transforms taking vehicle-frame points of ``pose_from``
    to ``pose_to`` (both ``(..., 4, 4)`` world-from-vehicle, metres):
    :func:`dynocc.grids.warp.relative_se2` per pair (poses carry no gradient; a window has
    a few dozen)."""
    shape = torch.broadcast_shapes(pose_from.shape, pose_to.shape)
    source = pose_from.expand(shape).reshape(-1, 4, 4).detach().cpu().numpy()
    target = pose_to.expand(shape).reshape(-1, 4, 4).detach().cpu().numpy()
    out = (
        np.stack([relative_se2_numpy(a, b) for a, b in zip(source, target)])
        if len(source)
        else np.zeros((0, 3, 3))
    )
    return torch.from_numpy(out).reshape(*shape[:-2], 3, 3).to(pose_from.device)


def warp(
    grids: torch.Tensor,
    transform_to_from: torch.Tensor,
    resolution_m: float,
    mode: str = "bilinear",
    outside: str = "vacuous",
) -> torch.Tensor:
    """Warp ``grids (N, C, H, W)`` (square, :mod:`dynocc.grids` convention) by the SE(2)
    ``transform_to_from (N, 3, 3)`` (source vehicle frame to target, metres) into the target
    frame; ``(N, C, H, W)`` of the input's dtype.

    ``mode="bilinear"``: :func:`dynocc.grids.warp.warp_masses` (bilinear; with
    ``outside="vacuous"``, zero outside); ``"nearest"``: the source cell containing each
    target centre (for 0/1 masks; 0 outside). ``outside="border"``: sources beyond the grid
    take its border cells instead
    (``warp_masses(..., outside="border")``; ``grid_sample``'s border padding).
    """
    if outside not in OUTSIDE_FILLS:
        raise ValueError(f"outside must be one of {OUTSIDE_FILLS}, got {outside!r}")
    if grids.ndim != 4 or grids.shape[-1] != grids.shape[-2]:
        raise ValueError(f"grids must be (N, C, H, H), got {tuple(grids.shape)}")
    if transform_to_from.shape != (grids.shape[0], 3, 3):
        raise ValueError(
            f"transform_to_from must be ({grids.shape[0]}, 3, 3), got {tuple(transform_to_from.shape)}"
        )
    size = grids.shape[-1]
    half = size * resolution_m / 2.0
    # In grid_sample's normalised coordinates (align_corners=False) a target cell centre is
    # (xn, yn) = (-y / half, -x / half), and the source point of the inverse mapping
    # p_s = R^-1 p - R^-1 t is affine in it: one theta per frame for affine_grid, in
    # float64 (cell centres stay exact, so the identity is exact in float32 too).
    t = transform_to_from.to(device=grids.device, dtype=torch.float64)
    rotation_inv = t[:, :2, :2].transpose(-1, -2)
    offset = -(rotation_inv @ t[:, :2, 2:3])[..., 0]  # (N, 2), metres
    theta = torch.stack(
        [
            torch.stack([rotation_inv[:, 1, 1], rotation_inv[:, 1, 0], -offset[:, 1] / half], -1),
            torch.stack([rotation_inv[:, 0, 1], rotation_inv[:, 0, 0], -offset[:, 0] / half], -1),
        ],
        dim=1,
    )  # (N, 2, 3)
    shape = [grids.shape[0], 1, size, size]
    sample = F.affine_grid(theta, shape, align_corners=False)  # (N, H, W, 2), float64
    if mode == "nearest":  # the floor rule of GridSpec.cell_of, not grid_sample's rounding
        cells = (sample + 1.0) * (size / 2.0)  # continuous (column, row): cell k spans [k, k + 1)
        sample = (torch.floor(cells) + 0.5) * (2.0 / size) - 1.0
    out = F.grid_sample(
        grids,
        sample.to(grids.dtype),
        mode="bilinear" if mode == "bilinear" else "nearest",
        padding_mode="zeros" if outside == "vacuous" else "border",
        align_corners=False,
    )
    return out


def _frames_warp(
    frames: torch.Tensor,
    transforms: torch.Tensor,
    resolution_m: float,
    mode: str,
    outside: str = "vacuous",
):
    batch, length = frames.shape[:2]
    flat = warp(
        frames.reshape(batch * length, *frames.shape[2:]),
        transforms.reshape(batch * length, 3, 3),
        resolution_m,
        mode,
        outside,
    )
    return flat.reshape(frames.shape)


def to_reference_frame(
    frames: torch.Tensor,
    poses: torch.Tensor,
    reference: int,
    resolution_m: float,
    mode: str = "bilinear",
) -> torch.Tensor:
    """``frames (B, T, C, H, W)`` of a window, each in its own vehicle frame, warped into the
    vehicle frame of frame ``reference`` with ``poses (B, T, 4, 4)``; same shape."""
    transforms = relative_se2(poses, poses[:, reference : reference + 1].expand_as(poses))
    return _frames_warp(frames, transforms, resolution_m, mode)


#: A fixed-frame cell is covered by a frame when the bilinear weights of its sources inside
#: that frame's grid sum to 1 (up to float32 rounding).
COVERED_FROM = 1.0 - 1e-5


def reference_coverage(
    poses: torch.Tensor,
    reference: int,
    size: int,
    resolution_m: float,
    ego_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(B, T, 1, H, W)`` bool: the cells of frame ``reference``'s vehicle frame that frame
    ``t``'s grid covers (every bilinear source of :func:`to_reference_frame` inside it), from
    ``poses (B, T, 4, 4)``. Outside, a warped frame is vacuous because that frame never
    looked there, not because the world is unknown: a loss in the fixed frame leaves those
    cells out (``predictor.loss_cells: covered``). ``ego_mask (H, W)`` given: frame ``t``'s
    own ego footprint there (:func:`reference_footprints`) is left out too, since every
    future footprint is the ego and is never scored."""
    batch, frames = poses.shape[:2]
    ones = torch.ones((batch, frames, 1, size, size), device=poses.device)
    covered = to_reference_frame(ones, poses, reference, resolution_m) >= COVERED_FROM
    if ego_mask is not None:
        covered = covered & ~reference_footprints(poses, reference, ego_mask, resolution_m)
    return covered


def window_in_reference_frame(
    masses: torch.Tensor,
    masks: dict[str, torch.Tensor],
    poses: torch.Tensor,
    reference: int,
    resolution_m: float,
    ego_mask: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """A window in the vehicle frame of its frame ``reference``, in two warps: ``masses``
    ``(B, T, 2, H, W)`` (bilinear) and each of ``masks`` ``(B, T, 1, H, W)`` (nearest) as
    :func:`to_reference_frame`, ``"footprint"`` as :func:`reference_footprints` and
    ``"valid"`` as :func:`reference_coverage` with ``ego_mask``; masses and masks of the
    masses' floating dtype."""
    dtype = masses.dtype if masses.is_floating_point() else torch.float32
    shape = (*masses.shape[:2], 1, *masses.shape[-2:])
    ones = torch.ones(shape, dtype=dtype, device=masses.device)
    smooth = to_reference_frame(
        torch.cat([masses.to(dtype), ones], dim=2), poses, reference, resolution_m
    )
    footprint = torch.as_tensor(ego_mask, device=masses.device).to(dtype)
    names = list(masks)
    stacked = torch.cat(
        [masks[name].to(dtype) for name in names] + [footprint.expand(shape)], dim=2
    )
    nearest = to_reference_frame(stacked, poses, reference, resolution_m, "nearest")
    out = {"masses": smooth[:, :, :2]}
    out.update({name: nearest[:, :, i : i + 1] for i, name in enumerate(names)})
    out["footprint"] = nearest[:, :, -1:] > 0.5
    out["valid"] = (smooth[:, :, 2:] >= COVERED_FROM) & ~out["footprint"]
    return out


def reference_footprints(
    poses: torch.Tensor, reference: int, ego_mask: torch.Tensor, resolution_m: float
) -> torch.Tensor:
    """``(B, T, 1, H, W)`` bool: the ego footprint ``ego_mask (H, W)`` of each frame ``t`` of
    a window, in the vehicle frame of frame ``reference`` (nearest cell; frame
    ``reference``'s own is ``ego_mask``), from ``poses (B, T, 4, 4)``."""
    batch, frames = poses.shape[:2]
    mask = torch.as_tensor(ego_mask, device=poses.device).to(torch.float64)
    marker = mask.expand(batch, frames, 1, *mask.shape).contiguous()
    return to_reference_frame(marker, poses, reference, resolution_m, "nearest") > 0.5


def future_poses(poses: torch.Tensor, observed: int, source: str) -> torch.Tensor:
    """``(B, T, 4, 4)`` float64 poses of a window whose future ones come from ``source``:
    ``"recorded"``, the window's own poses; ``"constant_velocity"``,
    :func:`dynocc.baselines.constant_velocity_poses` (the motion between the last two
    observed frames repeated; only the first ``observed`` poses are read)."""
    if source not in FUTURE_POSE_SOURCES:
        raise ValueError(f"future pose source must be one of {FUTURE_POSE_SOURCES}, got {source!r}")
    poses = poses.to(torch.float64)
    if source == "recorded":
        return poses
    extrapolated = constant_velocity_poses(poses.detach().cpu().numpy(), int(observed))
    return torch.from_numpy(extrapolated).to(poses.device)


def from_reference_frame(
    predicted: torch.Tensor,
    poses: torch.Tensor,
    observed: int,
    resolution_m: float,
    ego_mask: torch.Tensor | None = None,
    last_observed: torch.Tensor | None = None,
    outside: str = "vacuous",
    vacate_footprint: bool = True,
) -> torch.Tensor:
    """Predictions ``(B, T - observed, C, H, W)`` in the vehicle frame of frame
    ``observed - 1`` warped into the vehicle frame of each future frame ``observed .. T-1``
    with ``poses (B, T, 4, 4)`` (e.g. :func:`future_poses`).

    ``outside``: what future cells beyond the fixed frame's grid get, ``"vacuous"`` or
    ``"border"`` (its border cells extended; :data:`dynocc.ego_motion.OUTSIDE_FILLS`).

    ``ego_mask (H, W)`` bool and ``last_observed (B, C, H, W)`` given: every future
    frame's footprint takes the last observed frame's masses (the ego is always there), and
    with ``vacate_footprint`` (default) the footprint cells of ``predicted`` are vacuous
    before the warp (where the ego was is no observation), as
    :func:`dynocc.baselines.ego_compensated_last_frame` does; without it, what
    ``predicted`` holds there moves out with the rest (``predictor.footprint: learned``).
    """
    k = int(observed)
    reference = poses[:, k - 1 : k].expand(-1, predicted.shape[1], -1, -1)
    transforms = relative_se2(reference, poses[:, k:])
    mask = None if ego_mask is None or last_observed is None else ego_mask.to(predicted.device)
    if mask is not None and vacate_footprint:
        predicted = torch.where(mask, torch.zeros((), dtype=predicted.dtype), predicted)
    out = _frames_warp(predicted, transforms, resolution_m, "bilinear", outside)
    if mask is not None:
        out = torch.where(mask, last_observed[:, None].to(out.dtype), out)
    return out


def into_frame(
    frames: torch.Tensor, poses: torch.Tensor, target_pose: torch.Tensor, resolution_m: float
) -> torch.Tensor:
    """``frames (B, F, C, H, W)``, each in the vehicle frame of its pose ``poses (B, F, 4, 4)``,
    warped (bilinear, vacuous outside) into the vehicle frame of ``target_pose (B, 4, 4)``
    (all world-from-vehicle, metres); same shape. E.g. an implicit model's future frames
    brought back into the current vehicle frame."""
    target = target_pose[:, None].expand(-1, frames.shape[1], -1, -1)
    return _frames_warp(frames, relative_se2(poses, target), resolution_m, "bilinear")


def valid_masses(masses: torch.Tensor, channel_dim: int = -3) -> torch.Tensor:
    """Project ``(..., 2, H, W)`` masses onto the valid set (each in [0, 1], ``m_O + m_F <=
    1``): clamp, then scale a pair whose sum exceeds 1 down onto the simplex face."""
    clamped = masses.clamp(0.0, 1.0)
    total = clamped.sum(dim=channel_dim, keepdim=True)
    return clamped / total.clamp(min=1.0)


class ResidualMassHead(nn.Module):
    """The output layer of a compensated predictor: ``valid_masses(base + conv([raw, base]))``.

    ``raw (B, F, 2, H, W)`` the family network's prediction, ``base`` the static-world
    prediction of the same frames (the latest real frame the network has seen, in the fixed
    frame). A 3 x 3 convolution over both gives the residual; its weights and bias start at
    zero, so an untrained model returns ``base``: the static-world baseline.
    """

    def __init__(self, channels: int = 2, kernel_size: int = 3) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2 * channels, channels, kernel_size, padding=kernel_size // 2)
        nn.init.zeros_(self.conv.weight)
        nn.init.zeros_(self.conv.bias)

    def forward(self, raw: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
        batch, frames = raw.shape[:2]
        features = torch.cat([raw, base.to(raw.dtype)], dim=2).flatten(0, 1)
        residual = self.conv(features).reshape(raw.shape)
        return valid_masses(base.to(residual.dtype) + residual)


__all__ = [
    "COVERED_FROM",
    "EGO_MOTION_MODES",
    "FOOTPRINT_MODES",
    "FUTURE_POSE_SOURCES",
    "LOSS_CELLS",
    "OUTSIDE_FILLS",
    "PREDICTOR_OUTPUTS",
    "ResidualMassHead",
    "from_reference_frame",
    "future_poses",
    "into_frame",
    "reference_coverage",
    "reference_footprints",
    "window_in_reference_frame",
    "relative_se2",
    "to_reference_frame",
    "valid_masses",
    "warp",
]
