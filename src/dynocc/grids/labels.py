"""Dynamic ground truth: which boxes move, which returns they own, which grid cells are dynamic.

Frames (see :mod:`dynocc.data.frame`): boxes and points of a frame are in its vehicle frame
(x forward, y left, z up, metres); ``pose`` maps that frame to the segment's world frame.
Grids follow :mod:`dynocc.grids` (``GridSpec``, ``Cell``).

Method (``docs/method.md``, "Dynamic masks"):

* A box is dynamic when its centre moved, in the world frame (so ego motion is removed),
  faster than its class threshold between consecutive frames: vehicles 5 km/h, everything
  else (pedestrians, cyclists, signs, unknown) 3 km/h.
* Its returns are those inside the box enlarged by 0.4 m in length and width.
* The dynamic mask of a frame: the OCCUPIED cells of its SGM hit by returns of dynamic boxes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dynocc.data.frame import Boxes, Frame, ObjectClass
from dynocc.grids import DYNAMIC_OTHER_MPS, DYNAMIC_VEHICLE_MPS, Cell, GridSpec
from dynocc.grids.ground.points import finite_rows

VEHICLE_THRESHOLD_MPS = DYNAMIC_VEHICLE_MPS
OTHER_THRESHOLD_MPS = DYNAMIC_OTHER_MPS
BOX_ENLARGE_M = 0.4


def _world_centers(boxes: Boxes, pose: np.ndarray) -> np.ndarray:
    """``(M, 3)`` box centres in the world frame."""
    pose = np.asarray(pose, np.float64)
    return np.asarray(boxes.center, np.float64) @ pose[:3, :3].T + pose[:3, 3]


def _match_displacement(
    boxes_from: Boxes, pose_from: np.ndarray, boxes_to: Boxes, pose_to: np.ndarray, of: str
) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal world displacement of each box of ``of`` ("from" or "to") matched by track id
    to the other set: ``(M,)`` metres (NaN where unmatched) and ``(M,)`` bool matched."""
    centers_from = _world_centers(boxes_from, pose_from)
    centers_to = _world_centers(boxes_to, pose_to)
    ids_from = np.asarray(boxes_from.track_id, np.int64)
    ids_to = np.asarray(boxes_to.track_id, np.int64)
    own_ids, other_ids = (ids_from, ids_to) if of == "from" else (ids_to, ids_from)
    own_centers, other_centers = (
        (centers_from, centers_to) if of == "from" else (centers_to, centers_from)
    )
    displacement = np.full(own_ids.shape[0], np.nan)
    if own_ids.size == 0 or other_ids.size == 0:
        return displacement, np.zeros(own_ids.shape[0], bool)
    # First occurrence of each id in the other set (ids should be unique within a frame).
    unique_ids, first = np.unique(other_ids, return_index=True)
    pos = np.clip(np.searchsorted(unique_ids, own_ids), 0, unique_ids.size - 1)
    matched = unique_ids[pos] == own_ids
    partner = first[pos[matched]]
    delta = own_centers[matched, :2] - other_centers[partner, :2]
    displacement[matched] = np.hypot(delta[:, 0], delta[:, 1])
    return displacement, matched


def class_speed_threshold(
    class_id: np.ndarray,
    vehicle_threshold_mps: float = VEHICLE_THRESHOLD_MPS,
    other_threshold_mps: float = OTHER_THRESHOLD_MPS,
) -> np.ndarray:
    """``(M,)`` speed threshold of each box, m/s: vehicles one, every other class the other."""
    return np.where(
        np.asarray(class_id) == ObjectClass.VEHICLE, vehicle_threshold_mps, other_threshold_mps
    )


def box_displacement_dynamic(
    boxes_prev: Boxes | None,
    pose_prev: np.ndarray | None,
    boxes_cur: Boxes,
    pose_cur: np.ndarray,
    dt_s: float,
    vehicle_threshold_mps: float = VEHICLE_THRESHOLD_MPS,
    other_threshold_mps: float = OTHER_THRESHOLD_MPS,
    *,
    boxes_next: Boxes | None = None,
    pose_next: np.ndarray | None = None,
    dt_next_s: float | None = None,
) -> np.ndarray:
    """Dynamic flag of every current box from its displacement between consecutive frames.

    A current box is dynamic when the horizontal (world x, y) distance between its centre and
    the centre of the previous frame's box with the same ``track_id``, both mapped to the
    world frame by their frame's pose, exceeds ``threshold * dt_s``; the threshold is
    ``vehicle_threshold_mps`` for :attr:`ObjectClass.VEHICLE` and ``other_threshold_mps`` for
    every other class. Only horizontal motion counts: label jitter in box z is not motion.

    A box without a match in the previous frame (it just appeared, or there is no previous
    frame: pass ``boxes_prev=None``) is decided, in this order, by its displacement to the
    next frame's box with its track id (``boxes_next``, ``pose_next``, over ``dt_next_s``,
    default ``dt_s``), by the horizontal norm of its ``velocity`` label if finite, else it is
    static.

    Args:
        boxes_prev, pose_prev: previous frame's boxes and ``(4, 4)`` world-from-vehicle pose.
        boxes_cur, pose_cur: current frame's boxes and pose.
        dt_s: time from the previous to the current frame, seconds (> 0).

    Returns:
        ``(M_cur,)`` bool.
    """
    m = len(boxes_cur)
    threshold = class_speed_threshold(
        boxes_cur.class_id, vehicle_threshold_mps, other_threshold_mps
    )
    speed = np.full(m, np.nan)
    decided = np.zeros(m, bool)
    if boxes_prev is not None and len(boxes_prev) and m:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        displacement, matched = _match_displacement(
            boxes_prev, pose_prev, boxes_cur, pose_cur, of="to"
        )
        speed[matched] = displacement[matched] / dt_s
        decided |= matched
    if boxes_next is not None and len(boxes_next) and not decided.all():
        dt_next = dt_s if dt_next_s is None else dt_next_s
        if not dt_next > 0:
            raise ValueError(f"dt_next_s must be > 0, got {dt_next}")
        displacement, matched = _match_displacement(
            boxes_cur, pose_cur, boxes_next, pose_next, of="from"
        )
        use = matched & ~decided
        speed[use] = displacement[use] / dt_next
        decided |= use
    if not decided.all():
        velocity = np.asarray(boxes_cur.velocity, np.float64)
        label_speed = np.hypot(velocity[:, 0], velocity[:, 1]) if m else np.zeros(0)
        use = ~decided & np.isfinite(label_speed)
        speed[use] = label_speed[use]
        decided |= use
    return decided & (np.nan_to_num(speed, nan=0.0) > threshold)


@njit(cache=True)
def _points_in_boxes(points, centers, half_sizes, headings, enlarge_half, height_margin, bucket_m):
    num = points.shape[0]
    result = np.full(num, -1, np.int64)
    m = centers.shape[0]
    if num == 0 or m == 0:
        return result
    # Bucket the finite points in a coarse xy grid (counting sort) so each box only visits
    # the points near it.
    x_lo = np.inf
    y_lo = np.inf
    x_hi = -np.inf
    y_hi = -np.inf
    for k in range(num):
        x = points[k, 0]
        y = points[k, 1]
        if abs(x) < 1e7 and abs(y) < 1e7 and abs(points[k, 2]) < 1e7:
            x_lo = min(x_lo, x)
            x_hi = max(x_hi, x)
            y_lo = min(y_lo, y)
            y_hi = max(y_hi, y)
    if x_lo > x_hi:
        return result
    # At most 1024 buckets a side, whatever the spread of the points.
    bucket_m = max(bucket_m, (x_hi - x_lo) / 1024.0, (y_hi - y_lo) / 1024.0)
    nx = int((x_hi - x_lo) / bucket_m) + 1
    ny = int((y_hi - y_lo) / bucket_m) + 1
    bucket = np.full(num, -1, np.int64)
    start = np.zeros(nx * ny + 1, np.int64)
    for k in range(num):
        x = points[k, 0]
        y = points[k, 1]
        if abs(x) < 1e7 and abs(y) < 1e7 and abs(points[k, 2]) < 1e7:
            b = int((x - x_lo) / bucket_m) * ny + int((y - y_lo) / bucket_m)
            bucket[k] = b
            start[b + 1] += 1
    for b in range(nx * ny):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(start[nx * ny], np.int64)
    for k in range(num):
        b = bucket[k]
        if b >= 0:
            order[fill[b]] = k
            fill[b] += 1

    best_rank = np.full(num, np.inf)
    for box in range(m):
        c = math.cos(headings[box])
        s = math.sin(headings[box])
        hl = half_sizes[box, 0]
        hw = half_sizes[box, 1]
        hh = half_sizes[box, 2] + height_margin
        hl_big = hl + enlarge_half
        hw_big = hw + enlarge_half
        reach_x = abs(c) * hl_big + abs(s) * hw_big
        reach_y = abs(s) * hl_big + abs(c) * hw_big
        cx = centers[box, 0]
        cy = centers[box, 1]
        cz = centers[box, 2]
        i0 = max(0, int(math.floor((cx - reach_x - x_lo) / bucket_m)))
        i1 = min(nx - 1, int(math.floor((cx + reach_x - x_lo) / bucket_m)))
        j0 = max(0, int(math.floor((cy - reach_y - y_lo) / bucket_m)))
        j1 = min(ny - 1, int(math.floor((cy + reach_y - y_lo) / bucket_m)))
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                b = i * ny + j
                for q in range(start[b], start[b + 1]):
                    k = order[q]
                    dx = points[k, 0] - cx
                    dy = points[k, 1] - cy
                    dz = points[k, 2] - cz
                    lx = c * dx + s * dy
                    ly = -s * dx + c * dy
                    if abs(lx) > hl_big or abs(ly) > hw_big or abs(dz) > hh:
                        continue
                    # A box that holds the point without the enlargement wins; then the
                    # nearest centre (enlarged boxes of neighbours overlap).
                    rank = dx * dx + dy * dy
                    if abs(lx) > hl or abs(ly) > hw:
                        rank += 1e6
                    if rank < best_rank[k]:
                        best_rank[k] = rank
                        result[k] = box
    return result


def points_in_boxes(
    points: np.ndarray, boxes: Boxes, enlarge_m: float = BOX_ENLARGE_M, height_margin_m: float = 0.0
) -> np.ndarray:
    """Index of the box holding each point, -1 for none.

    Membership is tested in each box's own frame (centre, ``heading`` yaw about z). The boxes
    are enlarged by ``enlarge_m`` in length and in width (``enlarge_m / 2`` on each side)
    as the method prescribes, and not in height: a label's height already spans the object
    from its lowest to its highest point while its footprint is often tight, and growing it
    downwards would take in the ground. ``height_margin_m`` (default 0) extends the box up
    and down by that much, e.g. for roof returns that range noise lifts a centimetre or
    two above a tight box. Boundaries count as inside. Where
    enlarged boxes overlap, a box that holds the point without the enlargement wins, then the
    box with the nearest centre in x, y. Non-finite points are in no box.

    Args:
        points: ``(N, 3)`` points in the boxes' frame (the frame's vehicle frame), metres.
        boxes: ``M`` boxes.
        enlarge_m: growth of length and width, metres.
        height_margin_m: growth of the box above its top and below its bottom, metres.

    Returns:
        ``(N,)`` int64 box index in ``[0, M)`` or -1.
    """
    points = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
    if len(boxes) == 0:
        return np.full(points.shape[0], -1, np.int64)
    return _points_in_boxes(
        points,
        np.ascontiguousarray(boxes.center, np.float64),
        0.5 * np.ascontiguousarray(boxes.size, np.float64),
        np.ascontiguousarray(boxes.heading, np.float64),
        0.5 * float(enlarge_m),
        float(height_margin_m),
        2.0,
    )


def point_is_dynamic_from_boxes(
    points: np.ndarray, boxes: Boxes, box_is_dynamic: np.ndarray, enlarge_m: float = BOX_ENLARGE_M
) -> np.ndarray:
    """``(N,)`` bool: the point lies in an (enlarged) box flagged in ``box_is_dynamic`` ``(M,)``."""
    owner = points_in_boxes(points, boxes, enlarge_m)
    flags = np.asarray(box_is_dynamic, bool)
    if flags.shape != (len(boxes),):
        raise ValueError(f"box_is_dynamic has shape {flags.shape}, expected ({len(boxes)},)")
    return (
        np.where(owner >= 0, flags[np.maximum(owner, 0)], False)
        if flags.size
        else np.zeros(len(owner), bool)
    )


def frame_point_is_dynamic(
    frame: Frame,
    prev_frame: Frame | None = None,
    next_frame: Frame | None = None,
    *,
    source: str = "auto",
    vehicle_threshold_mps: float = VEHICLE_THRESHOLD_MPS,
    other_threshold_mps: float = OTHER_THRESHOLD_MPS,
    enlarge_m: float = BOX_ENLARGE_M,
) -> np.ndarray:
    """``(N,)`` bool dynamic flag of every return of ``frame``.

    ``source``: ``"moving"`` uses the per-point ``frame.moving`` labels (a source that knows
    them, e.g. the simulator); ``"boxes"`` flags the points of dynamic boxes
    (:func:`box_displacement_dynamic` against ``prev_frame`` / ``next_frame``, times from
    the frames' timestamps, then :func:`points_in_boxes`); ``"auto"``: ``"moving"`` where
    ``frame.moving`` exists, else ``"boxes"``.
    """
    if source not in ("auto", "moving", "boxes"):
        raise ValueError(f"source must be 'auto', 'moving' or 'boxes', got {source!r}")
    if source == "moving" or (source == "auto" and frame.moving is not None):
        if frame.moving is None:
            raise ValueError("frame has no per-point moving labels")
        return np.asarray(frame.moving, bool)
    box_flags = frame_box_is_dynamic(
        frame, prev_frame, next_frame, vehicle_threshold_mps, other_threshold_mps
    )
    return point_is_dynamic_from_boxes(frame.points, frame.boxes, box_flags, enlarge_m)


def frame_box_is_dynamic(
    frame: Frame,
    prev_frame: Frame | None = None,
    next_frame: Frame | None = None,
    vehicle_threshold_mps: float = VEHICLE_THRESHOLD_MPS,
    other_threshold_mps: float = OTHER_THRESHOLD_MPS,
) -> np.ndarray:
    """:func:`box_displacement_dynamic` for frame records (``dt`` from ``timestamp_us``)."""
    dt_prev = None if prev_frame is None else (frame.timestamp_us - prev_frame.timestamp_us) * 1e-6
    dt_next = None if next_frame is None else (next_frame.timestamp_us - frame.timestamp_us) * 1e-6
    return box_displacement_dynamic(
        None if prev_frame is None else prev_frame.boxes,
        None if prev_frame is None else prev_frame.pose,
        frame.boxes,
        frame.pose,
        dt_prev if dt_prev is not None else (dt_next if dt_next is not None else 0.1),
        vehicle_threshold_mps,
        other_threshold_mps,
        boxes_next=None if next_frame is None else next_frame.boxes,
        pose_next=None if next_frame is None else next_frame.pose,
        dt_next_s=dt_next,
    )


def dynamic_cell_mask(
    points: np.ndarray, point_is_dynamic: np.ndarray, sgm: np.ndarray, spec: GridSpec
) -> np.ndarray:
    """The dynamic mask of a frame: OCCUPIED cells of ``sgm`` holding a dynamic return.

    Pass the returns the SGM was built from (ground removed, height filtered), so that a
    ground return inside an enlarged box cannot mark a cell occupied by something else.

    Args:
        points: ``(N, 3)`` vehicle-frame returns, metres (only x, y are used).
        point_is_dynamic: ``(N,)`` bool.
        sgm: ``(H, W)`` uint8 :class:`Cell` classes on ``spec``'s grid.
        spec: the grid geometry.

    Returns:
        ``(H, W)`` bool.
    """
    points = np.asarray(points)
    flags = np.asarray(point_is_dynamic, bool)
    if flags.shape != (points.shape[0],):
        raise ValueError(f"point_is_dynamic has shape {flags.shape}, expected ({points.shape[0]},)")
    if sgm.shape != spec.shape:
        raise ValueError(f"sgm has shape {sgm.shape}, expected {spec.shape}")
    dynamic_points = points[flags]
    hit = np.zeros(spec.shape, bool)
    finite = finite_rows(dynamic_points[:, :2])
    rows, cols = spec.cell_of(dynamic_points[finite, 0], dynamic_points[finite, 1])
    inside = (rows >= 0) & (rows < spec.size) & (cols >= 0) & (cols < spec.size)
    hit[rows[inside], cols[inside]] = True
    return hit & (sgm == Cell.OCCUPIED)


__all__ = [
    "BOX_ENLARGE_M",
    "OTHER_THRESHOLD_MPS",
    "VEHICLE_THRESHOLD_MPS",
    "box_displacement_dynamic",
    "class_speed_threshold",
    "dynamic_cell_mask",
    "frame_box_is_dynamic",
    "frame_point_is_dynamic",
    "point_is_dynamic_from_boxes",
    "points_in_boxes",
]
