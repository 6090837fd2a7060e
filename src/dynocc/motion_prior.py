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
#: about 200 KiB each on a 128 x 128 grid.
TRACK_MEMO_WINDOWS = 1024
_track_memo: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()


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


__all__ = ["tracker_prior_and_objects", "tracker_velocity_prior"]
