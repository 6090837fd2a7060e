"""The Waymo v2 segment source: segment discovery, per-segment set-up and the lazy frame factory."""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from dynocc.data.frame import Frame, Segment, unreadable_segment
from dynocc.data.waymo_v2.boxes import _read_boxes
from dynocc.data.waymo_v2.components import _range_image, _read_calibration, _read_vehicle_poses
from dynocc.data.waymo_v2.parquet import (
    _aligned_rows,
    _column_numpy,
    _open_parquet,
    _read_table,
    _stream_rows,
)
from dynocc.data.waymo_v2.range_image import beam_inclinations, range_image_to_points
from dynocc.data.waymo_v2.schema import (
    _LASER_LABEL,
    CALIB_INCLINATION_VALUES,
    COMPONENTS,
    KEY_LASER,
    KEY_TIMESTAMP,
    LASER_NAMES,
    LIDAR_COMPONENT,
    POSE_CHANNELS,
    POSE_COMPONENT,
    RANGE_CHANNELS,
    SOURCE,
    TOP,
    _required_columns,
    _ri_column,
)
from dynocc.errors import SourceError

# The logger of the package (``dynocc.data.waymo_v2``), as before the split into modules.
log = logging.getLogger(__package__)


def _laser_codes(lidars: Sequence[str]) -> tuple[int, ...]:
    codes = []
    for name in lidars:
        if str(name).upper() not in LASER_NAMES:
            raise SourceError(f"unknown lidar {name!r}: expected some of {list(LASER_NAMES)}")
        codes.append(LASER_NAMES[str(name).upper()])
    if not codes:
        raise SourceError("no lidar selected")
    return tuple(sorted(set(codes)))


def open_segments(
    root: Path | str,
    lidars: Sequence[str] = ("TOP",),
    returns: int = 1,
    segments: Sequence[str] = (),
) -> list[Segment]:
    """The segments under ``root``, in name order; frames stream lazily.

    Args:
        root: folder holding one sub-folder per component.
        lidars: laser names to read (``TOP`` as the paper; ``FRONT``, ``SIDE_LEFT``,
            ``SIDE_RIGHT``, ``REAR``).
        returns: 1 for the first return only, 2 for both.
        segments: context names to read; empty for every segment found.

    A segment that cannot be opened (a missing or corrupt component file, a missing
    field, a laser absent from a frame) is returned as an empty segment whose frames raise
    the :class:`SourceError`, so the caller reports it and goes on with the others.

    Raises:
        SourceError: ``root`` holds no Waymo v2 components, or the options are invalid.
    """
    root = Path(root)
    codes = _laser_codes(lidars)
    if returns not in (1, 2):
        raise SourceError(f"returns must be 1 (first) or 2 (both), got {returns!r}")
    if not root.is_dir():
        raise SourceError(f"{root}: Waymo v2 root folder does not exist")
    found: set[str] = set()
    for component in COMPONENTS:
        folder = root / component
        if folder.is_dir():
            found.update(p.stem for p in folder.glob("*.parquet"))
    if not found:
        raise SourceError(
            f"{root}: no <component>/<segment>.parquet files (expected {list(COMPONENTS)})"
        )
    names = sorted(found)
    if segments:
        wanted = [str(s) for s in segments]
        unknown = [s for s in wanted if s not in found]
        if unknown:
            raise SourceError(f"{root}: segment {unknown[0]!r} (data.waymo_v2.segments) not found")
        names = [n for n in names if n in wanted]
    result = []
    for name in names:
        try:
            result.append(_open_segment(root, name, codes, returns))
        except SourceError as error:
            log.error("waymo_v2: segment %s cannot be read: %s", name, error)
            result.append(unreadable_segment(name, SOURCE, error))
    return result


def _open_segment(root: Path, name: str, codes: tuple[int, ...], returns: int) -> Segment:
    paths = {c: root / c / f"{name}.parquet" for c in COMPONENTS}
    required = _required_columns(returns)
    for component in COMPONENTS:
        _open_parquet(paths[component], required[component])
    keys = _read_table(paths["lidar"], [KEY_TIMESTAMP, KEY_LASER])
    timestamps = _column_numpy(keys, KEY_TIMESTAMP, paths["lidar"], np.int64)
    lasers = _column_numpy(keys, KEY_LASER, paths["lidar"], np.int64)
    frame_times = np.unique(timestamps)
    if frame_times.size == 0:
        raise SourceError(f"{paths['lidar']}: no rows")
    for code in codes:
        have = np.unique(timestamps[lasers == code])
        if have.size != frame_times.size:
            missing = np.setdiff1d(frame_times, have)
            raise SourceError(
                f"{paths['lidar']}: field '{KEY_LASER}' has no {_LASER_LABEL[code]} row at "
                f"timestamp {int(missing[0])} ({missing.size} of {frame_times.size} frames)"
            )
    return Segment(
        name=name,
        source=SOURCE,
        num_frames=int(frame_times.size),
        frames=_WaymoFrames(paths, name, codes, returns, frame_times),
    )


class _WaymoFrames:
    """Picklable frame factory of one segment (segments travel to worker processes)."""

    has_dynamic_labels = True  # boxes with track ids: dynamics from box displacement

    def __init__(
        self,
        paths: dict[str, Path],
        name: str,
        codes: tuple[int, ...],
        returns: int,
        timestamps: np.ndarray,
    ):
        self.paths = paths
        self.name = name
        self.codes = codes
        self.returns = returns
        self.timestamps = np.asarray(timestamps, np.int64)

    def __call__(self) -> Iterator[Frame]:
        calibration = _read_calibration(self.paths["lidar_calibration"], self.name, self.codes)
        poses = _read_vehicle_poses(self.paths["vehicle_pose"], self.name, self.timestamps)
        boxes = _read_boxes(self.paths["lidar_box"], self.name, self.timestamps, poses)
        origin_code = TOP if TOP in self.codes else self.codes[0]
        sensor_origin = calibration[origin_code]["extrinsic"][:3, 3].copy()
        lidar_columns = [KEY_TIMESTAMP, KEY_LASER]
        for r in range(1, self.returns + 1):
            lidar_columns += [
                _ri_column(LIDAR_COMPONENT, r, "values"),
                _ri_column(LIDAR_COMPONENT, r, "shape"),
            ]
        lidar_rows = _aligned_rows(
            _stream_rows(
                self.paths["lidar"], lidar_columns, self.codes, set(self.timestamps.tolist())
            ),
            self.timestamps,
            self.codes,
            self.paths["lidar"],
        )
        pose_rows = None
        if TOP in self.codes:
            pose_columns = [
                KEY_TIMESTAMP,
                KEY_LASER,
                _ri_column(POSE_COMPONENT, 1, "values"),
                _ri_column(POSE_COMPONENT, 1, "shape"),
            ]
            pose_rows = _aligned_rows(
                _stream_rows(
                    self.paths["lidar_pose"], pose_columns, (TOP,), set(self.timestamps.tolist())
                ),
                self.timestamps,
                (TOP,),
                self.paths["lidar_pose"],
            )
        for index, (timestamp, rows) in enumerate(lidar_rows):
            pixel_pose = None
            if pose_rows is not None:
                _, pose_row = next(pose_rows)  # same timestamp order as lidar_rows
                pixel_pose = pose_row[TOP]
            yield self._frame(
                int(timestamp),
                poses[index],
                rows,
                pixel_pose,
                calibration,
                boxes[index],
                sensor_origin,
            )

    def _frame(
        self, timestamp, pose, rows, pixel_pose_row, calibration, boxes, sensor_origin
    ) -> Frame:
        where = f"frame {timestamp}"
        points, intensity = [], []
        for code in self.codes:
            laser = _LASER_LABEL[code]
            calib = calibration[code]
            pixel_pose = None
            for r in range(1, self.returns + 1):
                values_field = _ri_column(LIDAR_COMPONENT, r, "values")
                image = _range_image(
                    rows[code],
                    values_field,
                    _ri_column(LIDAR_COMPONENT, r, "shape"),
                    RANGE_CHANNELS,
                    self.paths["lidar"],
                    f"{where}, laser {laser}",
                )
                try:
                    inclinations = beam_inclinations(
                        image.shape[0], calib["min"], calib["max"], calib["values"]
                    )
                except ValueError as error:
                    raise SourceError(
                        f"{self.paths['lidar_calibration']}: laser {laser}: field '{CALIB_INCLINATION_VALUES}' {error}"
                    ) from None
                if code == TOP:
                    if pixel_pose is None:
                        pose_field = _ri_column(POSE_COMPONENT, 1, "values")
                        pixel_pose = _range_image(
                            pixel_pose_row,
                            pose_field,
                            _ri_column(POSE_COMPONENT, 1, "shape"),
                            POSE_CHANNELS,
                            self.paths["lidar_pose"],
                            f"{where}, laser TOP",
                        )
                    if pixel_pose.shape[:2] != image.shape[:2]:
                        raise SourceError(
                            f"{self.paths['lidar_pose']}: {where}, laser TOP: field '{_ri_column(POSE_COMPONENT, 1, 'shape')}' "
                            f"is {list(pixel_pose.shape)}, the range image ({values_field}) is {list(image.shape)}"
                        )
                p, i, _ = range_image_to_points(
                    image,
                    inclinations,
                    calib["extrinsic"],
                    pixel_pose if code == TOP else None,
                    pose,
                )
                points.append(p)
                intensity.append(i)
        return Frame(
            timestamp_us=timestamp,
            points=np.concatenate(points).astype(np.float32),
            pose=pose,
            sensor_origin=sensor_origin,
            boxes=boxes,
            intensity=np.concatenate(intensity),
        )
