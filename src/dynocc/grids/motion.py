"""Ground-truth motion of labelled objects on the grid: backward flow and cell-to-object ids.

Frames and grids follow :mod:`dynocc.grids` (vehicle frame x forward, y left, metres; row 0
the front, column 0 the left). Boxes are in their frame's vehicle frame
(:class:`dynocc.data.frame.Boxes`); ``pose`` maps a vehicle frame to the segment's world.

Method (``docs/method.md``, "Motion labels"):

* Ownership: a cell belongs to the box whose footprint, enlarged by ``enlarge_m`` in length
  and width, holds the cell centre (:func:`dynocc.grids.labels.points_in_boxes`, the rule of
  the dynamic mask: an un-enlarged box wins, then the nearest centre; height is ignored).
* Backward flow of an owned cell with centre ``p`` (frame ``t``): the box moves rigidly. In
  the box's own frame the point is ``l = R(-h_t) (p - c_t)``; the same track's box at
  ``t - 1`` puts it at ``q = c_{t-1} + R(h_{t-1}) l`` in frame ``t - 1``'s vehicle frame, and
  the ego motion (:func:`dynocc.grids.warp.relative_se2`) brings ``q`` into frame ``t``:
  ``flow = T_{t <- t-1} q - p``. So the flow is the displacement over ground from where the
  point is at ``t`` to where it was at ``t - 1``, in frame ``t``'s axes.
* A box without a predecessor (first frame, first appearance): ``-v_xy * dt`` from its
  velocity label (over ground, vehicle axes), NaN where the velocity is not finite.
* Cells that no box owns: flow 0, id -1.
"""

from __future__ import annotations

import functools

import numpy as np

from dynocc.data.frame import Boxes, Frame
from dynocc.grids import GridSpec
from dynocc.grids.labels import BOX_ENLARGE_M, points_in_boxes
from dynocc.grids.warp import relative_se2

NO_OBJECT = -1
# Object ids are stored as int32: a track id keeps its low 31 bits (the id itself for every
# id in [0, 2**31), e.g. the simulator's; hashed 63-bit ids are folded).
OBJECT_ID_BITS = 0x7FFF_FFFF
DEFAULT_FRAME_PERIOD_S = 0.1


def object_ids(track_id: np.ndarray) -> np.ndarray:
    """``(M,)`` int32 non-negative object ids of ``(M,)`` int64 track ids (low 31 bits)."""
    return (np.asarray(track_id, np.int64) & OBJECT_ID_BITS).astype(np.int32)


@functools.lru_cache(maxsize=8)
def _cell_centre_points(spec: GridSpec) -> np.ndarray:
    """``(H * W, 3)`` float64 cell centres at z = 0, row-major, metres (vehicle frame); shared,
    never written to."""
    x, y = spec.cell_centers()
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def box_cell_owner(boxes: Boxes, spec: GridSpec, enlarge_m: float = BOX_ENLARGE_M) -> np.ndarray:
    """``(H, W)`` int64 index of the box owning each cell (its centre lies in the box
    enlarged by ``enlarge_m`` in length and width, any height), -1 for none."""
    if len(boxes) == 0:
        return np.full(spec.shape, NO_OBJECT, np.int64)
    owner = points_in_boxes(_cell_centre_points(spec), boxes, enlarge_m, height_margin_m=1e6)
    return owner.reshape(spec.shape)


def _box_poses(boxes: Boxes) -> np.ndarray:
    """``(M, 3, 3)`` SE(2) vehicle-from-box transforms (centre x, y and heading)."""
    cos, sin = np.cos(boxes.heading), np.sin(boxes.heading)
    poses = np.zeros((len(boxes), 3, 3))
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 0, 2] = cos, -sin, boxes.center[:, 0]
    poses[:, 1, 0], poses[:, 1, 1], poses[:, 1, 2] = sin, cos, boxes.center[:, 1]
    poses[:, 2, 2] = 1.0
    return poses


def _inverse_se2(transforms: np.ndarray) -> np.ndarray:
    """Inverse of ``(M, 3, 3)`` SE(2) transforms."""
    rotation_t = np.swapaxes(transforms[:, :2, :2], 1, 2)
    inverse = np.zeros_like(transforms)
    inverse[:, :2, :2] = rotation_t
    inverse[:, :2, 2] = -np.einsum("mij,mj->mi", rotation_t, transforms[:, :2, 2])
    inverse[:, 2, 2] = 1.0
    return inverse


def predecessor_index(boxes_t: Boxes, boxes_prev: Boxes | None) -> np.ndarray:
    """``(M_t,)`` int64 index into ``boxes_prev`` of the box with the same ``track_id`` (its
    first occurrence), -1 where there is none."""
    found = np.full(len(boxes_t), -1, np.int64)
    if boxes_prev is None or len(boxes_prev) == 0 or len(boxes_t) == 0:
        return found
    unique_ids, first = np.unique(np.asarray(boxes_prev.track_id, np.int64), return_index=True)
    ids = np.asarray(boxes_t.track_id, np.int64)
    position = np.clip(np.searchsorted(unique_ids, ids), 0, unique_ids.size - 1)
    matched = unique_ids[position] == ids
    found[matched] = first[position[matched]]
    return found


def backward_flow(
    boxes_t: Boxes,
    pose_t: np.ndarray,
    boxes_prev: Boxes | None,
    pose_prev: np.ndarray | None,
    owner: np.ndarray,
    spec: GridSpec,
    dt_s: float,
) -> np.ndarray:
    """``(2, H, W)`` float32 backward flow (dx, dy) of frame ``t``, metres, frame ``t``'s axes.

    Args:
        boxes_t, pose_t: frame ``t``'s boxes and ``(4, 4)`` world-from-vehicle pose.
        boxes_prev, pose_prev: frame ``t - 1``'s (None: no previous frame).
        owner: ``(H, W)`` box index into ``boxes_t`` per cell (:func:`box_cell_owner`).
        spec: the grid geometry.
        dt_s: time from ``t - 1`` to ``t``, seconds, for the velocity fallback.

    Returns:
        Per owned cell, where the point of the object at the cell centre was at ``t - 1``
        minus where it is at ``t`` (rigid motion of the same track's box, ego motion
        removed); ``-velocity_xy * dt_s`` for a box without predecessor (NaN where its
        velocity is not finite); 0 on cells no box owns.
    """
    flow = np.zeros((2, *spec.shape), np.float32)
    cells = np.flatnonzero(owner.ravel() >= 0)
    if cells.size == 0:
        return flow
    m = len(boxes_t)
    # Per box, the affine map (2, 3) of a frame-t point to the same point of the box at
    # t - 1, in frame t, minus the identity: the flow is then that map applied to the point.
    displacement_maps = np.zeros((m, 2, 3))
    fallback = -np.asarray(boxes_t.velocity, np.float64)[:, :2] * float(dt_s)
    fallback[~np.isfinite(fallback).all(axis=1)] = np.nan
    displacement_maps[:, :, 2] = fallback
    partner = predecessor_index(boxes_t, boxes_prev)
    matched = partner >= 0
    if matched.any():
        ego = relative_se2(pose_prev, pose_t)
        box_prev = _box_poses(boxes_prev)[partner[matched]]
        box_t_inverse = _inverse_se2(_box_poses(boxes_t)[matched])
        rigid = ego @ box_prev @ box_t_inverse
        rigid[:, :2, :2] -= np.eye(2)
        displacement_maps[matched] = rigid[:, :2, :]
    box = owner.ravel()[cells]
    centres = _cell_centre_points(spec)[cells]
    maps = displacement_maps[box]  # (N, 2, 3)
    cell_flow = maps[:, :, 0] * centres[:, 0:1] + maps[:, :, 1] * centres[:, 1:2] + maps[:, :, 2]
    flow.reshape(2, -1)[:, cells] = cell_flow.T
    return flow


def frame_motion_labels(
    frame: Frame,
    previous: Frame | None,
    spec: GridSpec,
    enlarge_m: float = BOX_ENLARGE_M,
    dt_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Motion labels of one frame: ``(flow (2, H, W) float32, object_id (H, W) int32)``.

    ``flow`` is :func:`backward_flow` against ``previous`` (None: the segment's first frame,
    every box falls back to its velocity); ``object_id`` the owning box's
    :func:`object_ids` (-1 for none). ``dt_s``: the frame period of the velocity fallback;
    None: from the timestamps of ``previous`` and ``frame``, else 0.1 s.
    """
    if dt_s is None:
        dt_s = (
            (frame.timestamp_us - previous.timestamp_us) * 1e-6
            if previous is not None
            else DEFAULT_FRAME_PERIOD_S
        )
    boxes = frame.boxes
    owner = box_cell_owner(boxes, spec, enlarge_m)
    flow = backward_flow(
        boxes,
        frame.pose,
        None if previous is None else previous.boxes,
        None if previous is None else previous.pose,
        owner,
        spec,
        dt_s,
    )
    # The last entry answers owner -1.
    ids = np.append(object_ids(boxes.track_id), np.int32(NO_OBJECT))
    return flow, ids[owner]


def no_motion_labels(num_frames: int, spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """What a segment without labelled boxes stores: ``flow (T, 2, H, W)`` float16 all NaN
    and ``object_id (T, H, W)`` int32 all -1."""
    return (
        np.full((num_frames, 2, *spec.shape), np.nan, np.float16),
        np.full((num_frames, *spec.shape), NO_OBJECT, np.int32),
    )


__all__ = [
    "NO_OBJECT",
    "OBJECT_ID_BITS",
    "backward_flow",
    "box_cell_owner",
    "frame_motion_labels",
    "no_motion_labels",
    "object_ids",
    "predecessor_index",
]
