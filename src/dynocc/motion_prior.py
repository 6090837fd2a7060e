"""The object tracker's velocities as a per-cell prior for a learned motion head.

:func:`tracker_velocity_prior` runs :func:`dynocc.object_tracks.object_tracks_from_masks`
(connected components of the dynamic masks, world centroids associated over the observed
frames, a least-squares velocity per object; the tracker of the ``constant_velocity_objects``
baseline) on each window and paints every track's velocity on the cells it covers in the
last observed frame, in the unit and axes of the motion head's velocity
(:mod:`dynocc.models.double_prong_flow`): cells per frame, ``(v_x, v_y)`` along the last
observed frame's vehicle axes (x forward, y left). Every other cell gets 0. The prior is an
input, never differentiated (numpy per window). :func:`tracker_prior_and_objects` also
returns each cell's track number, what moving a tracked object rigidly needs.

:func:`registered_velocity_prior` replaces each track's centroid velocity by the velocity that
best explains the object's own past: among candidate constant velocities (a lattice of
:data:`REGISTRATION_STEP_CELLS` up to :data:`REGISTRATION_MAX_CELLS` cells per frame along each axis), the
one whose straight path back from the object's last observed cells through the earlier
observed frames lands on the most dynamic occupied mass, summed over the object's cells
(a rigid registration of the object against its past masks; a cell of no track sums over its
3 x 3 neighbourhood). A centroid moves when the visible part of an object changes (the
LiDAR sees another side, the mask marks another part); the registration does not.

A training run reads the same few windows for many epochs, so each window's tracks are
remembered, keyed by a digest of exactly what the tracker reads (the observed frames' mask
cells and poses, the grid, the gate and the frame period): a repeated window gets the same
arrays without tracking again (:data:`TRACK_MEMO_WINDOWS` windows at most).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np
import torch

from dynocc.grids import GridSpec
from dynocc.metrics.occupancy import FRAME_PERIOD_S
from dynocc.object_tracks import ASSOCIATION_GATE_M, object_tracks_from_masks

#: Windows whose ``(prior, objects)`` are remembered (least recently used dropped first):
#: about 200 KiB each on a 128 x 128 grid, and as many registered velocities (128 KiB each).
TRACK_MEMO_WINDOWS = 1024
_track_memo: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()
#: The registered velocities of :func:`registered_velocity_prior`, keyed by a digest of the
#: window's dynamic occupied mass and objects (as many windows as the tracks' memo).
_registration_memo: OrderedDict[bytes, torch.Tensor] = OrderedDict()


def _window_tracks(
    seen: np.ndarray,
    seen_poses: np.ndarray,
    spec: GridSpec,
    gate_m: float,
    frame_period_s: float,
    to_cells: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One window's ``prior (2, H, W)`` float32 and ``objects (H, W)`` int32 (see
    :func:`tracker_prior_and_objects`), from the memo when these exact inputs were seen."""
    digest = hashlib.blake2b(digest_size=16)
    for part in (
        seen,
        seen_poses,
        np.array([spec.size, spec.resolution_m, gate_m, frame_period_s]),
    ):
        digest.update(np.ascontiguousarray(part).tobytes())
    digest.update(str(seen.shape).encode())
    key = digest.digest()
    hit = _track_memo.get(key)
    if hit is not None:
        _track_memo.move_to_end(key)
        return hit
    height, width = seen.shape[-2:]
    prior = np.zeros((2, height, width), dtype=np.float32)
    objects = np.zeros((height, width), dtype=np.int32)
    for number, track in enumerate(
        object_tracks_from_masks(seen, seen_poses, spec, gate_m, frame_period_s), start=1
    ):
        prior[:, track.cells] = (track.velocity_mps * to_cells)[:, None]  # (2, n)
        objects[track.cells] = number
    for remembered in (prior, objects):
        remembered.setflags(write=False)  # the memo's own copy: a caller cannot change it
    _track_memo[key] = (prior, objects)
    while len(_track_memo) > TRACK_MEMO_WINDOWS:
        _track_memo.popitem(last=False)
    return prior, objects


#: Largest speed along each vehicle axis that the registration tries, cells per frame (4 cells
#: of 1/3 m at 10 Hz: 13 m/s, the fastest road users of the demo).
REGISTRATION_MAX_CELLS = 4.0
#: Spacing of the candidate velocities, cells per frame (0.5: 1.7 m/s at 1/3 m, 10 Hz).
REGISTRATION_STEP_CELLS = 0.5


def registration_candidates(
    max_cells: float = REGISTRATION_MAX_CELLS, step_cells: float = REGISTRATION_STEP_CELLS
) -> torch.Tensor:
    """``(N, 2)`` float32 candidate velocities ``(v_x, v_y)``, cells per frame: the square
    lattice ``-max_cells .. max_cells`` by ``step_cells`` (289 for the defaults)."""
    if max_cells <= 0 or step_cells <= 0:
        raise ValueError(f"max_cells and step_cells must be > 0, got {max_cells}, {step_cells}")
    axis = torch.arange(-max_cells, max_cells + step_cells / 2, step_cells, dtype=torch.float32)
    v_x, v_y = torch.meshgrid(axis, axis, indexing="ij")
    return torch.stack([v_x.reshape(-1), v_y.reshape(-1)], dim=1)


def _bilinear_at(image: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """``image (H, W)`` read bilinearly at real ``(rows, cols)`` (any equal shapes); 0
    outside the grid."""
    height, width = image.shape
    row0, col0 = torch.floor(rows), torch.floor(cols)
    value = torch.zeros_like(rows)
    for d_row in (0.0, 1.0):
        for d_col in (0.0, 1.0):
            row, col = row0 + d_row, col0 + d_col
            weight = (1.0 - (rows - row).abs()) * (1.0 - (cols - col).abs())
            inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
            read = image[row.clamp(0, height - 1).long(), col.clamp(0, width - 1).long()]
            value = value + torch.where(inside, weight * read, torch.zeros((), dtype=read.dtype))
    return value


def _slowest_best(scores: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """``(n, 2)``: for each row of ``scores (n, N)`` the candidate of the highest score, the
    slowest of equal ones (ties judged relative to the row's best, so any mass scale ties
    alike)."""
    slowest = candidates.norm(dim=1)[None] * (
        1e-6 * scores.amax(dim=1, keepdim=True).clamp(min=1e-12)
    )
    return candidates[(scores - slowest).argmax(dim=1)]


def registered_velocity(
    occupied: torch.Tensor,
    objects: torch.Tensor | None = None,
    candidates: torch.Tensor | None = None,
) -> torch.Tensor:
    """One window's registered velocity ``(2, H, W)`` float32, cells per frame ``(v_x, v_y)``
    (vehicle axes of the last frame): on every cell of an object, the object's; on the other
    cells with ``occupied[-1] > 0``, their own; 0 elsewhere.

    Args:
        occupied: ``(k, H, W)`` dynamic occupied mass of the observed frames, all in the last
            frame's vehicle frame (``k >= 2``).
        objects: ``(H, W)`` int, each cell's object number (> 0; 0: none). An object's cells
            share one velocity, chosen on the sum of their cells' scores, and every cell of
            the object gets it (also a marked cell without occupied mass, which scores 0);
            a cell of no object is scored over its 3 x 3 neighbourhood (the scores of every
            scored cell there). None: every cell is of no object.
        candidates: ``(N, 2)`` velocities to try (:func:`registration_candidates` if None).

    The score of velocity ``v`` at a cell ``(row, col)`` of the last frame is
    ``occupied[-1][row, col] * sum_j occupied[-1 - j](row + j v_x, col + j v_y)`` over
    ``j = 1 .. k - 1`` (bilinear reads; the grid convention moves a cell of velocity ``v``
    by ``(-v_x, -v_y)`` rows and columns per frame, :mod:`dynocc.models.double_prong_flow`).
    Ties go to the slowest candidate (a still object matches ``v = 0``).
    """
    if occupied.ndim != 3 or occupied.shape[0] < 2:
        raise ValueError(f"occupied must be (k >= 2, H, W), got {tuple(occupied.shape)}")
    frames, height, width = occupied.shape
    if objects is not None and tuple(objects.shape) != (height, width):
        raise ValueError(f"objects must be (H, W) = {(height, width)}, got {tuple(objects.shape)}")
    occupied = occupied.detach().float().cpu()
    candidates = registration_candidates() if candidates is None else candidates.float().cpu()
    velocity = torch.zeros(2, height, width)
    last = occupied[-1]
    cells = (last > 0).nonzero()
    if cells.shape[0] == 0:
        return velocity
    rows, cols = cells[:, 0], cells[:, 1]
    score = torch.zeros(cells.shape[0], candidates.shape[0])
    for back in range(1, frames):
        score += _bilinear_at(
            occupied[frames - 1 - back],
            rows.float()[:, None] + back * candidates[None, :, 0],
            cols.float()[:, None] + back * candidates[None, :, 1],
        )
    score = score * last[rows, cols][:, None]  # (n, N)
    # each cell's 3 x 3 neighbourhood sum, over the scored cells only (the others score 0)
    index = torch.full((height + 2, width + 2), -1, dtype=torch.long)
    index[rows + 1, cols + 1] = torch.arange(cells.shape[0])
    padded = torch.cat([score, score.new_zeros(1, score.shape[1])])  # row -1: no cell
    pooled = torch.zeros_like(score)
    for d_row in (0, 1, 2):
        for d_col in (0, 1, 2):
            pooled += padded[index[rows + d_row, cols + d_col]]
    velocity[:, rows, cols] = _slowest_best(pooled, candidates).T
    if objects is not None:
        numbers = objects.detach().cpu().long()
        sums = score.new_zeros(int(numbers.max()) + 1, candidates.shape[0])
        sums = sums.index_add(0, numbers[rows, cols], score)  # (objects + 1, N)
        on_object = numbers > 0
        velocity[:, on_object] = _slowest_best(sums, candidates)[numbers[on_object]].T
    return velocity


def registered_velocity_prior(
    masses: torch.Tensor, mask: torch.Tensor, objects: torch.Tensor, observed: int
) -> torch.Tensor:
    """``(B, 2, H, W)`` float32 on ``masses``' device, no gradient: :func:`registered_velocity`
    of each window, from the dynamic occupied mass ``masses[:, :k, 0] * mask[:, :k, 0]``
    (``masses (B, T, 2, H, W)``, ``mask (B, T, 1, H, W)``, frames already in the last
    observed frame's vehicle frame) with the tracker's ``objects (B, H, W)``
    (:func:`tracker_prior_and_objects`); cells per frame. Each window's result is remembered
    like the tracks (a training run reads the same windows every epoch)."""
    k = int(observed)
    occupied = (masses[:, :k, 0] * mask[:, :k, 0].to(masses.dtype)).detach().float().cpu()
    objects = objects.detach().cpu()
    priors = []
    for window in range(occupied.shape[0]):
        digest = hashlib.blake2b(digest_size=16)
        for part in (occupied[window], objects[window]):
            digest.update(part.numpy().tobytes())
            digest.update(str(tuple(part.shape)).encode())
        key = digest.digest()
        hit = _registration_memo.get(key)
        if hit is None:
            hit = registered_velocity(occupied[window], objects[window])
            _registration_memo[key] = hit
            while len(_registration_memo) > TRACK_MEMO_WINDOWS:
                _registration_memo.popitem(last=False)
        else:
            _registration_memo.move_to_end(key)
        priors.append(hit)
    return torch.stack(priors).to(masses.device)  # (a new tensor: the memo's stays as it is)


def tracker_velocity_prior(
    masses: torch.Tensor,
    mask: torch.Tensor,
    poses: torch.Tensor,
    observed: int,
    resolution_m: float,
    gate_m: float = ASSOCIATION_GATE_M,
    frame_period_s: float = FRAME_PERIOD_S,
) -> torch.Tensor:
    """The tracked objects' velocities on their last observed cells.

    Args:
        masses: ``(B, T, 2, H, W)`` masses (only the shape, device and the grid are read).
        mask: ``(B, T, 1, H, W)`` dynamic cells (> 0.5) of each frame; frames ``0 ..
            observed - 1`` are tracked, each in the vehicle frame that ``poses`` gives it.
        poses: ``(B, T, 4, 4)`` world-from-vehicle poses of those frames (metres). For
            frames already in the last observed frame's vehicle frame (a compensated
            network batch), that frame's pose for every frame.
        observed: observed frames ``k``; the prior is for frame ``k - 1``.
        resolution_m: cell size, metres.
        gate_m, frame_period_s: as in :func:`object_tracks_from_masks`.

    Returns ``(B, 2, H, W)`` float32 on ``masses``' device, no gradient: ``v * frame_period_s
    / resolution_m`` (cells per frame, ``(v_x, v_y)``) of each track on its cells of frame
    ``k - 1``, 0 elsewhere (cells seen in one frame only, background). See
    :func:`tracker_prior_and_objects` for the tracks' cells as well.
    """
    return tracker_prior_and_objects(
        masses, mask, poses, observed, resolution_m, gate_m, frame_period_s
    )[0]


def tracker_prior_and_objects(
    masses: torch.Tensor,
    mask: torch.Tensor,
    poses: torch.Tensor,
    observed: int,
    resolution_m: float,
    gate_m: float = ASSOCIATION_GATE_M,
    frame_period_s: float = FRAME_PERIOD_S,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(prior, objects)``: the prior of :func:`tracker_velocity_prior` (same arguments)
    and ``objects (B, H, W)`` int64, each cell's track of frame ``k - 1`` numbered ``1 ..
    n`` within its window (the order of the tracker's list), 0 on cells of no track."""
    k = int(observed)
    batch, _, _, height, width = masses.shape
    if height != width:
        raise ValueError(f"the tracker needs square grids, got {height} x {width}")
    spec = GridSpec(size=int(width), resolution_m=float(resolution_m))
    seen = (mask[:, :k, 0].detach().float() > 0.5).cpu().numpy()
    seen_poses = poses[:, :k].detach().cpu().numpy().astype(np.float64)
    prior = np.zeros((batch, 2, height, width), dtype=np.float32)
    objects = np.zeros((batch, height, width), dtype=np.int64)
    to_cells = float(frame_period_s) / float(resolution_m)
    for window in range(batch):
        prior[window], objects[window] = _window_tracks(
            seen[window],
            seen_poses[window],
            spec,
            float(gate_m),
            float(frame_period_s),
            to_cells,
        )
    device = masses.device
    return torch.from_numpy(prior).to(device), torch.from_numpy(objects).to(device)


__all__ = [
    "REGISTRATION_MAX_CELLS",
    "REGISTRATION_STEP_CELLS",
    "registration_candidates",
    "registered_velocity",
    "registered_velocity_prior",
    "tracker_prior_and_objects",
    "tracker_velocity_prior",
]
