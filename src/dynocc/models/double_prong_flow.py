"""Double prong with explicit motion: a velocity field moves the dynamic layer forward.

The network sees the observed frames of a window in the vehicle frame of its last observed
frame ``k - 1`` (a compensated model's network batch, ``docs/method.md``, "Double prong with
explicit motion") and predicts, in one pass, a per-cell velocity ``v (B, 2, H, W)`` in cells
per frame along the vehicle axes (``v_x`` forward, ``v_y`` left). The dynamic layer, the last
observed masses times the dynamic mask ``D = masses[k - 1] * M[k - 1]``, is moved forward by
``s * v`` for each future step ``s = 1 .. F`` with bilinear splatting
(:func:`splat_forward`: scatter-add, mass-conserving, the old cells left empty), then a
zero-initialised refinement adds what a move cannot express (cells that appear or vanish).
The family (:mod:`dynocc.lit.families.double_prong_flow`) makes the static prong and fuses
the two by Dempster's rule.

A velocity prior ``P (B, 2, H, W)`` (same unit and axes; per tracked object its centroid
velocity, :func:`dynocc.motion_prior.tracker_velocity_prior`, or its registered velocity,
:func:`dynocc.motion_prior.registered_velocity_prior`: ``velocity_prior``) is two more input
channels and enters the velocity as ``v = g P + head(features)``, with ``g (B, 1, H, W)`` a
per-cell gate (a 1 x 1 convolution of the features, the trust in the prior). On the
tracker's objects (the
cells each track covers in frame ``k - 1``) the velocity can be averaged over each object so
that it moves rigidly (``rigid_objects``, :func:`object_mean`), as the tracker's own
baseline moves it. With the
velocity head's and the gate's weights and biases at zero ``v = 0`` and every step's splat
is ``D`` itself, so an untrained model returns the last observed frame: the
constant-velocity ego copy.

The forecast's motion (what the flow metric scores) is the velocity the move carries into
each cell, :func:`carried_velocity`: 0 where nothing moved in.

Grid convention (:mod:`dynocc.grids`): row ``u = (half - x) / res``, column ``v = (half -
y) / res``, so a velocity ``(v_x, v_y)`` moves a cell by ``(-v_x, -v_y)`` (rows, columns).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from dynocc.models import register
from dynocc.models.double_prong import valid_masses


def splat_forward(layer: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Move every cell of ``layer (N, C, H, W)`` by ``shift (N, 2, H, W)`` (rows, columns;
    cells, any real value) with bilinear splatting: cell ``(i, j)``'s content lands on the
    four cells around ``(i + shift_row, j + shift_col)`` with the bilinear weights and is
    added there (``scatter_add``). Mass is conserved except what lands outside the grid
    (dropped); the source cells keep only what lands back on them. Differentiable in
    ``layer`` and in ``shift`` (through the weights). Computed in float32; returns
    ``(N, C, H, W)`` float32."""
    if layer.ndim != 4 or shift.shape != (layer.shape[0], 2, *layer.shape[-2:]):
        raise ValueError(
            f"layer must be (N, C, H, W) and shift (N, 2, H, W), got {tuple(layer.shape)} "
            f"and {tuple(shift.shape)}"
        )
    layer, shift = layer.float(), shift.float()
    count, channels, height, width = layer.shape
    rows = torch.arange(height, device=layer.device, dtype=torch.float32).view(1, height, 1)
    cols = torch.arange(width, device=layer.device, dtype=torch.float32).view(1, 1, width)
    target_row = rows + shift[:, 0]  # (N, H, W)
    target_col = cols + shift[:, 1]
    row0, col0 = torch.floor(target_row), torch.floor(target_col)
    frac_row, frac_col = target_row - row0, target_col - col0
    weights, indices = [], []
    for d_row, d_col in ((0, 0), (1, 0), (0, 1), (1, 1)):
        weight_row = frac_row if d_row else 1.0 - frac_row
        weight_col = frac_col if d_col else 1.0 - frac_col
        row, col = row0 + d_row, col0 + d_col
        inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
        weights.append((weight_row * weight_col * inside).reshape(count, 1, height * width))
        index = row.clamp(0, height - 1) * width + col.clamp(0, width - 1)
        indices.append(index.long().reshape(count, 1, height * width))
    flat = layer.reshape(count, channels, 1, height * width)
    values = (flat * torch.stack(weights, dim=2)).reshape(count, channels, 4 * height * width)
    index = torch.cat(indices, dim=2).expand(-1, channels, -1)
    out = torch.zeros(count, channels, height * width, dtype=torch.float32, device=layer.device)
    out = out.scatter_add(2, index, values)
    return out.reshape(count, channels, height, width)


def velocity_to_shift(velocity: torch.Tensor) -> torch.Tensor:
    """``(..., 2, H, W)`` velocity ``(v_x, v_y)`` (cells per frame, vehicle axes) ->
    the ``(rows, columns)`` shift of one frame, ``(-v_x, -v_y)``."""
    return -velocity


#: The velocity priors the family can feed (see :class:`DoubleProngFlow`'s ``velocity_prior``).
VELOCITY_PRIORS = ("centroid", "registered")

#: Occupied mass a step's splat must bring into a cell for the cell to carry a velocity.
ARRIVED_FROM = 1e-6


def carried_velocity(occupied: torch.Tensor, velocity: torch.Tensor, steps: int) -> torch.Tensor:
    """``(B, F, 2, H, W)`` float32: the velocity of what the move of step ``s = 1 .. F``
    brings into each cell, cells per frame along the vehicle axes (:class:`DoubleProngFlow`'s
    ``velocity (B, 2, H, W)``, constant over the steps). The velocity weighted by the
    layer's ``occupied (B, H, W)`` mass (``layer[:, 0]``, ``D_O``) is splatted by ``s v``
    beside that mass (:func:`splat_forward`, the move of the forward pass) and divided by
    it: the weighted mean velocity of a cell's sources, 0 where less than
    :data:`ARRIVED_FROM` arrived. Where only one velocity arrives it is that velocity."""
    batch, height, width = occupied.shape
    occupied = occupied.float()[:, None]
    carried = torch.cat([occupied * velocity.float(), occupied], dim=1)  # (B, 3, H, W)
    step = torch.arange(1, steps + 1, device=velocity.device, dtype=torch.float32)
    shift = step.view(1, steps, 1, 1, 1) * velocity_to_shift(velocity.float())[:, None]
    moved = splat_forward(
        carried[:, None].expand(-1, steps, -1, -1, -1).reshape(batch * steps, 3, height, width),
        shift.reshape(batch * steps, 2, height, width),
    ).reshape(batch, steps, 3, height, width)
    weight = moved[:, :, 2:]
    mean = moved[:, :, :2] / weight.clamp(min=ARRIVED_FROM)
    return torch.where(weight >= ARRIVED_FROM, mean, torch.zeros((), dtype=mean.dtype))


def object_mean(velocity: torch.Tensor, objects: torch.Tensor) -> torch.Tensor:
    """``(B, 2, H, W)`` float32: ``velocity (B, 2, H, W)`` with every object's cells set to
    the mean of ``velocity`` over them (the object moves rigidly); ``objects (B, H, W)``
    int, each cell's object number within its window (> 0), 0 where the cell belongs to
    none (those cells keep their velocity). Differentiable in ``velocity`` (each cell of
    an object gets ``1 / n`` of the object's gradient)."""
    batch, _, height, width = velocity.shape
    if objects.shape != (batch, height, width):
        raise ValueError(
            f"objects must be (B, H, W) = {(batch, height, width)}, got {tuple(objects.shape)}"
        )
    velocity = velocity.float()
    objects = objects.to(velocity.device).long()
    count = int(objects.max()) + 1 if objects.numel() else 1
    # one slot per (window, object); slot 0 of each window collects the cells of no object
    slots = (objects + count * torch.arange(batch, device=objects.device).view(-1, 1, 1)).view(-1)
    per_cell = velocity.permute(0, 2, 3, 1).reshape(-1, 2)
    sums = per_cell.new_zeros(batch * count, 2).index_add(0, slots, per_cell)
    sizes = per_cell.new_zeros(batch * count).index_add(0, slots, per_cell.new_ones(slots.shape))
    means = (sums / sizes.clamp(min=1.0)[:, None])[slots]
    means = means.reshape(batch, height, width, 2).permute(0, 3, 1, 2)
    return torch.where(objects[:, None] > 0, means, velocity)


def grow_mask(mask: torch.Tensor, occupied: torch.Tensor, cells: int) -> torch.Tensor:
    """``mask (..., H, W)`` (0 / 1 or soft) grown ``cells`` times by one cell (8-neighbour
    max) onto ``occupied (..., H, W)`` (0 / 1) cells only, a geodesic dilation: an object
    the segmenter marked in part becomes dynamic up to ``cells`` cells further along its
    own occupied cells. Every marked cell seeds, occupied or not (the segmenter also marks
    an object's partly occupied edge cells), but no unmarked free cell is ever marked, so
    the growth never crosses one. ``cells`` 0 returns ``mask``; grown cells take the
    neighbour's value, so the result is never below ``mask``. Not differentiated."""
    if cells < 0:
        raise ValueError(f"cells must be >= 0, got {cells}")
    if cells == 0:
        return mask
    if mask.shape != occupied.shape:
        raise ValueError(
            f"mask and occupied must have one shape, got {tuple(mask.shape)} and "
            f"{tuple(occupied.shape)}"
        )
    shape = mask.shape
    grown = mask.detach().float().reshape(-1, 1, *shape[-2:])
    inside = occupied.detach().float().reshape(-1, 1, *shape[-2:])
    for _ in range(int(cells)):
        grown = torch.maximum(grown, F.max_pool2d(grown, 3, stride=1, padding=1) * inside)
    return grown.reshape(shape).to(mask.dtype)


def _conv(in_channels: int, out_channels: int, stride: int = 1, dilation: int = 1) -> nn.Module:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, stride, padding=dilation, dilation=dilation),
        nn.ReLU(inplace=True),
    )


def _zero_conv(in_channels: int, out_channels: int) -> nn.Conv2d:
    conv = nn.Conv2d(in_channels, out_channels, 3, padding=1)
    nn.init.zeros_(conv.weight)
    nn.init.zeros_(conv.bias)
    return conv


@register("predictor_network", "double_prong_flow")
class DoubleProngFlow(nn.Module):
    """The motion head and the moved dynamic layer (see the module doc).

    Args:
        observed: observed frames ``k`` the network reads (the input has ``4 k - 1``
            channels: ``m_O, m_F`` of each frame, the ``m_O`` differences of consecutive
            frames, each frame's mask) plus the two of the velocity prior.
        channels: widths ``(full, 1/2, 1/4, 1/8)`` of the encoder: one full-resolution layer,
            three stride-2 convolutions down to 1/8 of the grid.
        dilations: dilations of the 3 x 3 convolutions at 1/8 (each reaches ``8 x dilation``
            cells of the grid per side), after which the features are upsampled (bilinear)
            to the grid and joined with the full-resolution ones.
        refine_channels: full-resolution features of the refinement (a zero-initialised
            2 x 2 mixing of each moved step's masses plus an offset linear in the horizon).
        rigid_objects: every tracked object (``objects`` of :meth:`motion`) moves with one
            velocity, the mean of ``g P + head`` over its cells (:func:`object_mean`);
            other cells keep their own.
        mask_growth_cells: the dynamic mask the family splits the frames with is grown this
            many cells through each frame's occupied cells (:func:`grow_mask`; 0: the mask
            as given), so that an object the segmenter marked in part moves whole.
        velocity_prior: which velocity of each tracked object the family feeds as the prior
            ``P``: ``centroid``, the tracker's least-squares centroid velocity
            (:func:`dynocc.motion_prior.tracker_prior_and_objects`), or ``registered``, the
            velocity that registers the object on its earlier masks
            (:func:`dynocc.motion_prior.registered_velocity_prior`).

    The receptive field of the velocity at 1/8 with dilations (2, 4) spans well over the 12
    cells a 10 m/s car covers across 5 observed frames at 1/3 m: the reach per step is not
    bounded by the kernels.
    """

    def __init__(
        self,
        observed: int = 5,
        channels: Sequence[int] = (16, 24, 32, 32),
        dilations: Sequence[int] = (2, 4),
        refine_channels: int = 8,
        rigid_objects: bool = False,
        mask_growth_cells: int = 0,
        velocity_prior: str = "centroid",
    ):
        super().__init__()
        if observed < 2:
            raise ValueError(f"observed must be >= 2 (motion needs two frames), got {observed}")
        full, half, quarter, eighth = (int(c) for c in channels)
        self.observed = int(observed)
        self.rigid_objects = bool(rigid_objects)
        if int(mask_growth_cells) < 0:
            raise ValueError(f"mask_growth_cells must be >= 0, got {mask_growth_cells}")
        self.mask_growth_cells = int(mask_growth_cells)
        if velocity_prior not in VELOCITY_PRIORS:
            raise ValueError(
                f"velocity_prior must be one of {VELOCITY_PRIORS}, got {velocity_prior!r}"
            )
        self.velocity_prior = str(velocity_prior)
        self.stem = _conv(4 * self.observed + 1, full)
        self.down = nn.Sequential(
            _conv(full, half, stride=2), _conv(half, quarter, stride=2), _conv(quarter, eighth, 2)
        )
        self.context = nn.Sequential(*[_conv(eighth, eighth, dilation=d) for d in dilations])
        self.fuse = _conv(full + eighth, full)
        self.velocity_head = _zero_conv(full, 2)
        # the per-cell trust g in the velocity prior (0 at the start: v = 0)
        self.prior_gate = nn.Conv2d(full, 1, 1)
        nn.init.zeros_(self.prior_gate.weight)
        nn.init.zeros_(self.prior_gate.bias)
        # The refinement of step s: W moved_s + a + (s / F) b (W a 2 x 2 matrix), with
        # (a, b) from the features once per window (linear in the horizon: no per-step maps).
        self.refine_features = nn.Sequential(_conv(full, int(refine_channels)))
        self.refine_offsets = _zero_conv(int(refine_channels), 4)
        # W: an einsum, not a convolution (small-channel convolutions over F frames are slow)
        self.refine_moved = nn.Parameter(torch.zeros(2, 2))

    def inputs(self, masses: torch.Tensor, mask: torch.Tensor, prior: torch.Tensor) -> torch.Tensor:
        """``(B, 4 k + 1, H, W)`` motion-head input from the observed ``masses (B, k, 2, H,
        W)``, ``mask (B, k, 1, H, W)`` (fixed frame) and the velocity ``prior (B, 2, H,
        W)``."""
        occupied = masses[:, :, 0]
        differences = occupied[:, 1:] - occupied[:, :-1]
        prior = prior.to(masses.dtype)
        return torch.cat([masses.flatten(1, 2), differences, mask.flatten(1, 2), prior], dim=1)

    def trust(self, features: torch.Tensor) -> torch.Tensor:
        """The per-cell trust ``g (B, 1, H, W)`` float32 in the velocity prior, from the
        ``features`` of :meth:`motion` (0 for the initial weights)."""
        return self.prior_gate(features).float()

    def motion(
        self,
        masses: torch.Tensor,
        mask: torch.Tensor,
        observed: int,
        prior: torch.Tensor | None = None,
        objects: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(features, velocity)``: the full-resolution features ``(B, channels[0], H, W)``
        and the float32 velocity ``(B, 2, H, W)`` (cells per frame), ``g prior +
        head(features)``, from frames ``0 .. observed - 1`` of ``masses (B, T, 2, H, W)``
        and ``mask (B, T, 1, H, W)`` and the velocity ``prior (B, 2, H, W)`` (cells per
        frame; None: zero); what :meth:`forward` moves the layer with (a flow-only loss
        needs nothing more). ``objects (B, H, W)`` int, the tracker's object number of each
        cell (0: none; None: no objects), is where ``rigid_objects`` applies (see the class
        doc)."""
        k = int(observed)
        if k != self.observed:
            raise ValueError(f"the network was built for {self.observed} observed frames, got {k}")
        seen_masses, seen_mask = masses[:, :k], mask[:, :k].to(masses.dtype)
        height, width = seen_masses.shape[-2:]
        if prior is None:
            prior = seen_masses.new_zeros(seen_masses.shape[0], 2, height, width)
        prior = prior.detach().float()
        stem = self.stem(self.inputs(seen_masses, seen_mask, prior))
        coarse = self.context(self.down(stem))
        coarse = F.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)
        features = self.fuse(torch.cat([stem, coarse], dim=1))
        velocity = self.trust(features) * prior + self.velocity_head(features).float()
        if self.rigid_objects and objects is not None:
            velocity = object_mean(velocity, objects)
        return features, velocity

    def forward(
        self,
        masses: torch.Tensor,
        mask: torch.Tensor,
        observed: int,
        steps: int,
        prior: torch.Tensor | None = None,
        objects: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Predict ``steps`` future frames from frames ``0 .. observed - 1`` of ``masses (B,
        T, 2, H, W)`` and ``mask (B, T, 1, H, W)`` (the mask that selects the dynamic layer;
        frames ``>= observed`` are never read) and the velocity ``prior (B, 2, H, W)``
        (cells per frame; None: zero) with the tracker's ``objects (B, H, W)`` (see
        :meth:`motion`).

        Returns:
            ``velocity (B, 2, H, W)``: float32 ``(v_x, v_y)``, cells per frame.
            ``trust (B, 1, H, W)``: the gate ``g`` on the prior (:meth:`trust`).
            ``moved (B, F, 2, H, W)``: the dynamic layer splatted ``s`` frames ahead.
            ``dynamic (B, F, 2, H, W)``: ``moved`` through the refinement (valid masses).
            ``layer (B, 2, H, W)``: the dynamic layer ``D`` that was moved.
        """
        k = int(observed)
        if k != self.observed:
            raise ValueError(f"the network was built for {self.observed} observed frames, got {k}")
        seen_masses, seen_mask = masses[:, :k], mask[:, :k].to(masses.dtype)
        batch, _, _, height, width = seen_masses.shape
        features, velocity = self.motion(masses, mask, k, prior, objects)
        layer = (seen_masses[:, -1] * seen_mask[:, -1]).float()
        step = torch.arange(1, steps + 1, device=masses.device, dtype=torch.float32)
        shift = step.view(1, steps, 1, 1, 1) * velocity_to_shift(velocity)[:, None]
        moved = splat_forward(
            layer[:, None].expand(-1, steps, -1, -1, -1).reshape(batch * steps, 2, height, width),
            shift.reshape(batch * steps, 2, height, width),
        )
        offsets = self.refine_offsets(self.refine_features(features)).float()  # (B, 4, H, W)
        horizon = (step / steps).view(1, steps, 1, 1, 1)
        moved = moved.reshape(batch, steps, 2, height, width)
        with torch.autocast(masses.device.type, enabled=False):  # per-step work in float32
            residual = torch.einsum("oc,bschw->bsohw", self.refine_moved.float(), moved)
        residual = residual + offsets[:, None, :2] + horizon * offsets[:, None, 2:]
        m_o, m_f = valid_masses(*(moved + residual).unbind(dim=2))
        dynamic = torch.stack([m_o, m_f], dim=2)
        return {
            "velocity": velocity,
            "trust": self.trust(features),
            "moved": moved,
            "dynamic": dynamic,
            "layer": layer,
        }


__all__ = [
    "ARRIVED_FROM",
    "VELOCITY_PRIORS",
    "DoubleProngFlow",
    "carried_velocity",
    "grow_mask",
    "object_mean",
    "splat_forward",
    "velocity_to_shift",
]
