"""Other road users as objects with a velocity over ground, for the baselines that move them.

An :class:`ObjectTrack` is the cells one object covers in the last observed frame ``k - 1``
and its velocity over ground (ego motion removed) in that frame's vehicle axes (x forward,
y left, m/s). Two ways to get them:

* :func:`object_tracks_from_masks`, without labels: the dynamic cells of each observed frame
  (e.g. a segmenter's predicted masks) grouped into 8-connected components, their centroids
  put into the world frame with the poses, associated from frame to frame (gated nearest
  centroid, one to one), and the velocity fitted to the world centroids of each track that
  reaches the last observed frame;
* :func:`object_tracks_from_labels`, perfect perception: the labelled objects' cells of the
  last observed frame and the velocity of their ground-truth backward flow.

The grid convention is the one of :mod:`dynocc.grids`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment

from dynocc.grids import GridSpec
from dynocc.metrics.occupancy import FRAME_PERIOD_S

#: Largest distance (metres, world frame) between a track's expected centroid and a
#: component of the next frame that continues it.
ASSOCIATION_GATE_M = 3.0
_EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)


@dataclass
class ObjectTrack:
    """One object at the last observed frame.

    Attributes:
        cells: ``(H, W)`` bool, the cells it covers in the last observed frame.
        velocity_mps: ``(2,)`` float64 velocity over ground (vx, vy), m/s, in the last
            observed frame's vehicle axes (x forward, y left).
        frames: how many observed frames it was seen in (the velocity's support).
    """

    cells: np.ndarray
    velocity_mps: np.ndarray
    frames: int = 1

    @property
    def speed_mps(self) -> float:
        return float(np.hypot(*self.velocity_mps))


def _components(mask: np.ndarray, spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """``(labels (H, W) int, centroids (n, 2))``: 8-connected components of ``mask``
    (labels 1..n, 0 background) and their vehicle-frame centroids (x, y), metres."""
    labels, count = ndimage.label(mask, structure=_EIGHT_CONNECTED)
    if count == 0:
        return labels, np.zeros((0, 2))
    xs, ys = spec.cell_centers()
    index = np.arange(1, count + 1)
    centroids = np.stack([ndimage.mean(xs, labels, index), ndimage.mean(ys, labels, index)], axis=1)
    return labels, np.asarray(centroids, dtype=np.float64)


def _to_world(points_xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``(n, 2)`` vehicle-frame ground points (z = 0) to world x, y with a ``(4, 4)`` pose."""
    return points_xy @ pose[:2, :2].T + pose[:2, 3]


def _fitted_velocity(times_s: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Least-squares slope ``(2,)`` of ``positions (n, 2)`` over ``times_s (n,)``, n >= 2."""
    centred = times_s - times_s.mean()
    return centred @ (positions - positions.mean(axis=0)) / (centred @ centred)


def object_tracks_from_masks(
    masks,
    poses,
    spec: GridSpec,
    gate_m: float = ASSOCIATION_GATE_M,
    frame_period_s: float = FRAME_PERIOD_S,
) -> list[ObjectTrack]:
    """Objects of the last frame of ``masks``, tracked over the frames before it.

    Every frame's dynamic cells are grouped into 8-connected components
    (``scipy.ndimage.label``); their centroids go into the world frame with the frame's pose.
    From one frame to the next, each track expects its centroid at the last one plus its
    last displacement (no displacement after a single frame) and continues with the nearest
    component within ``gate_m`` of that, one to one (``linear_sum_assignment`` on the
    distances); unmatched components start new tracks. A track that reaches the last frame
    over at least two frames gets the least-squares velocity of its world centroids,
    rotated into the last frame's vehicle axes: the ego's own motion is removed by the
    poses. Components of the last frame seen only there have no velocity and are left out.

    Args:
        masks: ``(k, H, W)`` bool dynamic cells of the observed frames, in each frame's own
            vehicle frame.
        poses: ``(k, 4, 4)`` world-from-vehicle poses of those frames (metres).
        spec: the grids' geometry.
        gate_m: association gate, metres (world frame).
        frame_period_s: time between frames, seconds.

    Returns the tracks of the last frame with a velocity, in component order.
    """
    masks = np.asarray(masks, dtype=bool)
    poses = np.asarray(poses, dtype=np.float64)
    if masks.ndim != 3 or masks.shape[1:] != spec.shape:
        raise ValueError(f"masks must be (k, {spec.size}, {spec.size}), got {masks.shape}")
    if poses.shape != (masks.shape[0], 4, 4):
        raise ValueError(f"poses must be ({masks.shape[0]}, 4, 4), got {poses.shape}")
    # a track: (frame indices, world centroids, component label in its last frame)
    tracks: list[tuple[list[int], list[np.ndarray], int]] = []
    labels = np.zeros(spec.shape, dtype=np.int32)
    for frame, mask in enumerate(masks):
        labels, centroids = _components(mask, spec)
        world = _to_world(centroids, poses[frame])
        active = [i for i, (frames, _, _) in enumerate(tracks) if frames[-1] == frame - 1]
        matched: set[int] = set()
        if active and len(world):
            expected = np.stack([_expected_centroid(tracks[i][1]) for i in active])
            distance = np.linalg.norm(expected[:, None, :] - world[None, :, :], axis=2)
            rows, cols = linear_sum_assignment(np.where(distance <= gate_m, distance, 1e9))
            for row, col in zip(rows, cols):
                if distance[row, col] <= gate_m:
                    frames, points, _ = tracks[active[row]]
                    tracks[active[row]] = (frames + [frame], points + [world[col]], col + 1)
                    matched.add(int(col))
        tracks += [([frame], [world[c]], c + 1) for c in range(len(world)) if c not in matched]
    last = masks.shape[0] - 1
    rotation_to_last = poses[last][:2, :2].T  # world axes -> last vehicle axes (level ground)
    result = []
    for frames, points, label in tracks:
        if frames[-1] != last or len(frames) < 2:
            continue
        velocity = _fitted_velocity(np.asarray(frames) * frame_period_s, np.stack(points))
        result.append(ObjectTrack(labels == label, rotation_to_last @ velocity, len(frames)))
    return result


def _expected_centroid(points: list[np.ndarray]) -> np.ndarray:
    """Where a track's centroid should be one frame after its last: constant displacement."""
    if len(points) < 2:
        return points[-1]
    return 2.0 * points[-1] - points[-2]


def object_tracks_from_labels(
    object_id,
    flow,
    occupied,
    frame_period_s: float = FRAME_PERIOD_S,
) -> list[ObjectTrack]:
    """The labelled objects of one frame with their ground-truth velocity over ground.

    Object ``o`` covers the cells ``object_id == o`` that are ``occupied``; its velocity is
    ``-median(flow) / frame_period_s`` over the finite backward flow of all its cells (the
    flow points from where a cell is to where it was one frame before, ego motion removed,
    so it is the negated displacement per frame). Objects with no occupied cell or no finite
    flow are left out.

    Args:
        object_id: ``(H, W)`` integer object of every cell, -1 for none.
        flow: ``(2, H, W)`` backward flow (dx, dy), metres, in the frame's vehicle axes,
            NaN where unknown.
        occupied: ``(H, W)`` bool cells the frame's grid holds as occupied (m_O > m_F).
        frame_period_s: time between frames, seconds.

    Returns the tracks in increasing id order, velocities in the frame's vehicle axes (m/s).
    """
    object_id = np.asarray(object_id)
    flow = np.asarray(flow, dtype=np.float64)
    occupied = np.asarray(occupied, dtype=bool)
    if flow.shape != (2, *object_id.shape) or occupied.shape != object_id.shape:
        raise ValueError(
            f"object_id {object_id.shape}, flow {flow.shape} and occupied {occupied.shape} "
            "must be (H, W), (2, H, W) and (H, W)"
        )
    tracks = []
    for identity in np.unique(object_id[object_id >= 0]):
        own = object_id == identity
        cells = own & occupied
        values = flow[:, own]
        values = values[:, np.isfinite(values).all(axis=0)]
        if not cells.any() or values.shape[1] == 0:
            continue
        velocity = -np.median(values, axis=1) / frame_period_s
        tracks.append(ObjectTrack(cells, velocity, 1))
    return tracks


__all__ = [
    "ASSOCIATION_GATE_M",
    "ObjectTrack",
    "object_tracks_from_labels",
    "object_tracks_from_masks",
]
