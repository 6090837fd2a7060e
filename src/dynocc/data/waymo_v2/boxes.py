"""Waymo v2 boxes (``lidar_box``): track ids, displacement velocities and the speed cross-check.

Velocities come from the displacement of a track's box centre between neighbouring frames
in the world frame (ego motion removed); the ``speed`` labels, whose frame is undocumented,
are only compared with them (``docs/formats.md``, "Waymo Open Dataset v2").
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from dynocc.data.frame import Boxes, ObjectClass
from dynocc.data.waymo_v2.parquet import _check_segment_keys, _column_numpy, _read_table
from dynocc.data.waymo_v2.schema import (
    BOX,
    BOX_CENTER,
    BOX_HEADING,
    BOX_SIZE,
    BOX_SPEED,
    BOX_TYPE,
    KEY_OBJECT,
    KEY_SEGMENT,
    KEY_TIMESTAMP,
)
from dynocc.errors import SourceError

# The logger of the package (``dynocc.data.waymo_v2``), as before the split into modules.
log = logging.getLogger(__package__)

# The speed cross-check warns when displacement and speed labels disagree by more than this.
SPEED_CHECK_TOLERANCE_MPS = 1.0


def track_hash(object_id: str) -> int:
    """Stable non-negative int64 track id of a ``key.laser_object_id`` string."""
    digest = hashlib.blake2b(object_id.encode("utf-8"), digest_size=8).digest()
    return int.from_bytes(digest, "little") & 0x7FFF_FFFF_FFFF_FFFF


def displacement_velocities(
    frame_index: np.ndarray,
    track_id: np.ndarray,
    centers: np.ndarray,
    poses: np.ndarray,
    timestamps_us: np.ndarray,
) -> np.ndarray:
    """Velocity of every box from its centre's displacement to the neighbouring frames.

    A box's world centre (``poses[k] @ center``) is differenced with the same track's box
    in frame ``k - 1`` and in frame ``k + 1``; the velocity is the mean of the available
    one-sided estimates, rotated into the box's own vehicle axes (ego motion removed).

    Args:
        frame_index: ``(M,)`` int frame of each box, into ``poses`` and ``timestamps_us``.
        track_id: ``(M,)`` int64 track of each box.
        centers: ``(M, 3)`` box centres in their frame's vehicle frame, metres.
        poses: ``(T, 4, 4)`` world-from-vehicle poses.
        timestamps_us: ``(T,)`` frame times, microseconds (increasing).

    Returns:
        ``(M, 3)`` float64 m/s in the vehicle axes, NaN for a box seen in no neighbour.
    """
    m = frame_index.shape[0]
    velocity = np.full((m, 3), np.nan)
    if m == 0:
        return velocity
    rot = poses[frame_index, :3, :3]
    world = np.einsum("nij,nj->ni", rot, centers) + poses[frame_index, :3, 3]
    order = np.lexsort((frame_index, track_id))
    k, tid, w = frame_index[order], track_id[order], world[order]
    pair = (tid[1:] == tid[:-1]) & (k[1:] == k[:-1] + 1)
    dt = (timestamps_us[k[1:]] - timestamps_us[k[:-1]]) * 1e-6
    step = np.where(pair[:, None], (w[1:] - w[:-1]) / np.where(pair, dt, 1.0)[:, None], np.nan)
    forward = np.vstack([step, np.full((1, 3), np.nan)])
    backward = np.vstack([np.full((1, 3), np.nan), step])
    both = np.stack([forward, backward])
    count = np.isfinite(both[..., 0]).sum(axis=0)
    mean_world = np.where(
        count[:, None] > 0, np.nansum(both, axis=0) / np.maximum(count, 1)[:, None], np.nan
    )
    sorted_velocity = np.einsum("nji,nj->ni", rot[order], mean_world)  # R^T v
    velocity[order] = sorted_velocity
    return velocity


def speed_cross_check(velocity: np.ndarray, speed: np.ndarray) -> dict:
    """Compare displacement velocities ``(M, 3)`` with the ``speed`` labels ``(M, 3)``.

    Only horizontal norms are compared (they do not depend on the labels' undocumented
    frame as long as it differs from the vehicle frame by a rotation about z).

    Returns:
        ``{"boxes": n, "median_abs_diff_mps": float | None, "p90_abs_diff_mps": ...}``.
    """
    ours = np.hypot(velocity[:, 0], velocity[:, 1])
    theirs = np.hypot(speed[:, 0], speed[:, 1])
    both = np.isfinite(ours) & np.isfinite(theirs)
    if not both.any():
        return {"boxes": 0, "median_abs_diff_mps": None, "p90_abs_diff_mps": None}
    diff = np.abs(ours[both] - theirs[both])
    return {
        "boxes": int(both.sum()),
        "median_abs_diff_mps": float(np.median(diff)),
        "p90_abs_diff_mps": float(np.percentile(diff, 90)),
    }


def _read_boxes(
    path: Path, segment: str, frame_times: np.ndarray, poses: np.ndarray
) -> list[Boxes]:
    """Boxes of every frame, with displacement velocities; logs the speed cross-check."""
    names = set(pq.ParquetFile(path).schema_arrow.names)
    speed_columns = [c for c in BOX_SPEED if c in names]
    columns = [
        KEY_SEGMENT,
        KEY_TIMESTAMP,
        KEY_OBJECT,
        *BOX_CENTER,
        *BOX_SIZE,
        BOX_HEADING,
        BOX_TYPE,
        *speed_columns,
    ]
    table = _read_table(path, columns)
    _check_segment_keys(table, path, segment)
    timestamps = _column_numpy(table, KEY_TIMESTAMP, path, np.int64)
    frame = np.searchsorted(frame_times, timestamps)
    in_frames = (frame < frame_times.size) & (
        frame_times[np.minimum(frame, frame_times.size - 1)] == timestamps
    )
    center = np.stack([_column_numpy(table, c, path, np.float64) for c in BOX_CENTER], axis=1)
    size = np.stack([_column_numpy(table, c, path, np.float64) for c in BOX_SIZE], axis=1)
    heading = _column_numpy(table, BOX_HEADING, path, np.float64)
    class_id = _column_numpy(table, BOX_TYPE, path, np.int64)
    if class_id.size and (class_id.min() < 0 or class_id.max() > max(ObjectClass)):
        bad = class_id[(class_id < 0) | (class_id > max(ObjectClass))][0]
        raise SourceError(f"{path}: field '{BOX_TYPE}' has unknown type {int(bad)}")
    for name, value in (("box.center", center), ("box.size", size), ("box.heading", heading)):
        if not np.all(np.isfinite(value)):
            raise SourceError(f"{path}: field '{BOX}.{name}' has non-finite values")
    object_ids = table.column(KEY_OBJECT)
    if object_ids.null_count:
        raise SourceError(f"{path}: field '{KEY_OBJECT}' has {object_ids.null_count} null values")
    encoded = object_ids.combine_chunks().dictionary_encode()
    dictionary = np.array([track_hash(s) for s in encoded.dictionary.to_pylist()], np.int64)
    track = (
        dictionary[encoded.indices.to_numpy(zero_copy_only=False)]
        if len(encoded)
        else np.zeros(0, np.int64)
    )
    keep = np.flatnonzero(in_frames)
    velocity = np.full((timestamps.size, 3), np.nan)
    velocity[keep] = displacement_velocities(
        frame[keep], track[keep], center[keep], poses, frame_times
    )
    if len(speed_columns) >= 2:
        speed = np.full((timestamps.size, 3), np.nan)
        for axis, column in enumerate(speed_columns):
            speed[:, axis] = table.column(column).to_numpy(zero_copy_only=False).astype(np.float64)
        check = speed_cross_check(velocity[keep], speed[keep])
        median = check["median_abs_diff_mps"]
        if median is not None and median > SPEED_CHECK_TOLERANCE_MPS:
            log.warning(
                "waymo_v2: segment %s: box displacement and speed labels disagree (%s)",
                segment,
                check,
            )
        else:
            log.debug("waymo_v2: segment %s: speed cross-check %s", segment, check)
    order = keep[np.argsort(frame[keep], kind="stable")]
    starts = np.searchsorted(frame[order], np.arange(frame_times.size + 1))
    result = []
    for k in range(frame_times.size):
        rows = order[starts[k] : starts[k + 1]]
        result.append(
            Boxes(
                center=center[rows],
                size=size[rows],
                heading=heading[rows],
                class_id=class_id[rows].astype(np.int8),
                track_id=track[rows],
                velocity=velocity[rows],
            )
        )
    return result
