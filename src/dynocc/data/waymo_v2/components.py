"""Readers of the Waymo v2 components other than boxes: the lidar calibration, the vehicle
poses and the range-image cells of ``lidar`` / ``lidar_pose`` rows.

Transforms stored as float32 (the released ``vehicle_pose`` files) are cast to float64.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynocc.data.frame import check_rigid
from dynocc.data.waymo_v2.parquet import (
    _check_segment_keys,
    _column_numpy,
    _fixed_lists,
    _open_parquet,
    _read_table,
)
from dynocc.data.waymo_v2.schema import (
    _LASER_LABEL,
    CALIB_EXTRINSIC,
    CALIB_INCLINATION_MAX,
    CALIB_INCLINATION_MIN,
    CALIB_INCLINATION_VALUES,
    KEY_LASER,
    KEY_SEGMENT,
    KEY_TIMESTAMP,
    VEHICLE_POSE,
)
from dynocc.errors import FrameError, SourceError


def _range_image(
    row: dict, values_field: str, shape_field: str, channels: int, path: Path, where: str
) -> np.ndarray:
    """``(H, W, channels)`` float32 image of one row's ``values`` and ``shape`` fields."""
    values, shape = row.get(values_field), row.get(shape_field)
    if values is None:
        raise SourceError(f"{path}: {where}: field '{values_field}' is null")
    if shape is None:
        raise SourceError(f"{path}: {where}: field '{shape_field}' is null")
    shape = [int(s) for s in shape]
    if len(shape) != 3 or shape[2] != channels or min(shape) <= 0:
        raise SourceError(
            f"{path}: {where}: field '{shape_field}' is {shape}, expected [H, W, {channels}]"
        )
    if values.size != shape[0] * shape[1] * shape[2]:
        raise SourceError(
            f"{path}: {where}: field '{values_field}' has {values.size} values, "
            f"its shape {shape} ({shape_field}) needs {shape[0] * shape[1] * shape[2]}"
        )
    return values.astype(np.float32, copy=False).reshape(shape)


def _read_calibration(path: Path, segment: str, codes: tuple[int, ...]) -> dict[int, dict]:
    columns = [
        KEY_SEGMENT,
        KEY_LASER,
        CALIB_EXTRINSIC,
        CALIB_INCLINATION_MIN,
        CALIB_INCLINATION_MAX,
        CALIB_INCLINATION_VALUES,
    ]
    table = _read_table(path, columns)
    _check_segment_keys(table, path, segment)
    lasers = _column_numpy(table, KEY_LASER, path, np.int64)
    extrinsics = _fixed_lists(table, CALIB_EXTRINSIC, 16, path).reshape(-1, 4, 4)
    values = table.column(CALIB_INCLINATION_VALUES).to_pylist()
    minimum = table.column(CALIB_INCLINATION_MIN).to_pylist()
    maximum = table.column(CALIB_INCLINATION_MAX).to_pylist()
    result = {}
    for code in codes:
        where = np.flatnonzero(lasers == code)
        if where.size == 0:
            raise SourceError(
                f"{path}: field '{KEY_LASER}' has no row for laser {_LASER_LABEL[code]} ({code})"
            )
        k = int(where[0])
        extrinsic = extrinsics[k]
        try:
            check_rigid(extrinsic)
        except FrameError as error:
            raise SourceError(
                f"{path}: laser {_LASER_LABEL[code]}: field '{CALIB_EXTRINSIC}': {error}"
            ) from None
        if values[k] is None and (minimum[k] is None or maximum[k] is None):
            raise SourceError(
                f"{path}: laser {_LASER_LABEL[code]}: fields '{CALIB_INCLINATION_VALUES}' and "
                f"'{CALIB_INCLINATION_MIN}' / '{CALIB_INCLINATION_MAX}' are null"
            )
        result[code] = {
            "extrinsic": extrinsic,
            "values": None if values[k] is None else np.asarray(values[k], np.float64),
            "min": None if minimum[k] is None else float(minimum[k]),
            "max": None if maximum[k] is None else float(maximum[k]),
        }
    return result


def read_vehicle_poses(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """A ``vehicle_pose`` file: ``(T,)`` int64 timestamps (sorted) and ``(T, 4, 4)`` float64
    world-from-vehicle transforms (float32 storage cast to float64), checked rigid."""
    path = Path(path)
    _open_parquet(path, (KEY_TIMESTAMP, VEHICLE_POSE))
    table = _read_table(path, [KEY_TIMESTAMP, VEHICLE_POSE])
    timestamps = _column_numpy(table, KEY_TIMESTAMP, path, np.int64)
    transforms = _fixed_lists(table, VEHICLE_POSE, 16, path).reshape(-1, 4, 4)
    order = np.argsort(timestamps, kind="stable")
    timestamps, transforms = timestamps[order], transforms[order]
    if np.any(np.diff(timestamps) <= 0):
        duplicate = timestamps[1:][np.diff(timestamps) <= 0][0]
        raise SourceError(f"{path}: field '{KEY_TIMESTAMP}' repeats timestamp {int(duplicate)}")
    for k, transform in enumerate(transforms):
        try:
            check_rigid(transform)
        except FrameError as error:
            raise SourceError(
                f"{path}: field '{VEHICLE_POSE}' at timestamp {int(timestamps[k])}: {error}"
            ) from None
    return timestamps, transforms


def _read_vehicle_poses(path: Path, segment: str, frame_times: np.ndarray) -> np.ndarray:
    """``(T, 4, 4)`` float64 vehicle pose of every lidar frame."""
    _check_segment_keys(_read_table(path, [KEY_SEGMENT]), path, segment)
    timestamps, transforms = read_vehicle_poses(path)
    if timestamps.size == 0:
        raise SourceError(f"{path}: field '{VEHICLE_POSE}' has no rows")
    position = np.clip(np.searchsorted(timestamps, frame_times), 0, timestamps.size - 1)
    found = timestamps[position] == frame_times
    if not found.all():
        raise SourceError(
            f"{path}: field '{VEHICLE_POSE}' has no pose for lidar frame {int(frame_times[~found][0])}"
        )
    return transforms[position]
