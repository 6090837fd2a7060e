"""A folder of LiDAR scans as a segment of frame records, poses from a file or estimated.

Layout: ``data.root`` holds the scan files itself (one segment, named after the folder) or
one sub-folder of scan files per segment (``options.segments`` picks some; empty: all)::

    <segment>/000000.bin ...    the scans: .bin, .pcd or .ply (one format a folder)
    <segment>/times.txt         optional: one time a line, seconds, one a scan
    <segment>/poses.txt         optional: 12 numbers a line, the 3x4 world-from-sensor pose

Scan times (microseconds in :class:`~dynocc.data.frame.Frame`), the first rule that applies:

1. ``options.times_file`` exists in the folder: one time a line in seconds, scans in name order.
2. ``options.rate_hz`` is set: scan ``k`` (name order) at ``k / rate_hz`` seconds.
3. The file names: every stem a number; a stem with a decimal point is seconds
   (``1552440195.362591.pcd``), an integer stem of 18 or more digits is nanoseconds
   (``1552440195362591000.pcd``, the ROS and PCL convention). Scans are in time order.

Any other name (e.g. KITTI's frame numbers ``000000.bin``) needs a times file or ``rate_hz``.
Names order numerically where every stem is a number, else as text.

Frames and units
----------------
* Sensor frame: the files' frame, x forward, y left, z up, metres, origin at the sensor.
* Vehicle frame (of :class:`~dynocc.data.frame.Frame`): the sensor frame shifted by the
  sensor's mounting, ``p_vehicle = p_sensor + sensor_xyz_m`` (origin on the ground below
  the rear axle, axes as the sensor's). ``Frame.sensor_origin`` is ``sensor_xyz_m``.
* Poses: ``T_i`` world-from-sensor, from ``options.poses_file`` (KITTI ``poses.txt``
  layout) or, when the folder has none, estimated by LiDAR odometry
  (:mod:`dynocc.data.scans.odometry`, ``options.odometry: kiss_icp``). The vehicle pose is
  ``M @ T_i @ inv(M)`` with ``M`` the translation by ``sensor_xyz_m``, so that with odometry
  (``T_0`` the identity) the world is the first scan's vehicle frame.

The frames have no boxes and no per-point labels (``has_dynamic_labels`` is False): the
pipeline uses the segmenter's predicted masks for them. Every problem with the input raises
:class:`dynocc.errors.SourceError` naming the file and what is wrong.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np

from dynocc.data.frame import Boxes, Frame, Segment, check_rigid, unreadable_segment
from dynocc.data.scans.formats import SCAN_SUFFIXES, read_scan
from dynocc.data.scans.odometry import ScanOdometry, kiss_icp_available
from dynocc.data.semantickitti import read_matrix_lines
from dynocc.errors import FrameError, SourceError

log = logging.getLogger(__name__)

SOURCE = "scan_folder"
NANOSECOND_DIGITS = 18  # integer stems this long or longer are nanoseconds


class OdometryUnavailable(SourceError):
    """Poses must be estimated and the odometry package is not installed."""


def open_segments(root: Path | str, options: Any) -> list[Segment]:
    """The scan folders under ``root`` in name order; frames stream lazily.

    Args:
        root: a folder of scans, or of one sub-folder of scans per segment.
        options: the ``data.scan_folder`` options
            (:class:`dynocc.data.sources.scan_folder.ScanFolderOptions`).

    A folder that cannot be opened (a bad times or poses file, counts that differ from the
    scans) comes back as an empty segment whose frames raise the :class:`SourceError`.

    Raises:
        SourceError: ``root`` is missing or holds no scans, a requested segment is not
            there, or poses must be estimated and kiss-icp is not installed.
    """
    root = Path(root)
    if not root.is_dir():
        raise SourceError(f"{root}: scan folder does not exist")
    folders = [root] if _scan_files(root) else sorted(p for p in root.iterdir() if p.is_dir())
    folders = [folder for folder in folders if _scan_files(folder)]
    if not folders:
        raise SourceError(
            f"{root}: no scan files ({', '.join(SCAN_SUFFIXES)}) here or in sub-folders"
        )
    if options.segments:
        names = {folder.name: folder for folder in folders}
        unknown = [str(s) for s in options.segments if str(s) not in names]
        if unknown:
            raise SourceError(
                f"{root}: segment {unknown[0]!r} (data.scan_folder.segments) not found "
                f"(found: {', '.join(sorted(names))})"
            )
        folders = [names[str(s)] for s in options.segments]
    sensor = np.asarray(options.sensor_xyz_m, np.float64)
    if sensor.shape != (3,) or not np.all(np.isfinite(sensor)):
        raise SourceError(
            f"sensor_xyz_m must be three finite numbers, got {list(options.sensor_xyz_m)}"
        )
    result = []
    for folder in folders:
        try:
            result.append(_open_folder(folder, options, sensor))
        except OdometryUnavailable:
            raise
        except SourceError as error:
            log.error("scan_folder: %s cannot be read: %s", folder, error)
            result.append(unreadable_segment(folder.name, SOURCE, error, has_dynamic_labels=False))
    return result


def _scan_files(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SCAN_SUFFIXES]


def _open_folder(folder: Path, options: Any, sensor: np.ndarray) -> Segment:
    scans = _scan_files(folder)
    suffixes = sorted({p.suffix.lower() for p in scans})
    if len(suffixes) > 1:
        raise SourceError(f"{folder}: scans of several formats ({', '.join(suffixes)}): keep one")
    scans, timestamps_us = scan_times(folder, scans, options.times_file, options.rate_hz)
    poses_path = folder / options.poses_file
    sensor_poses = None
    if poses_path.is_file():
        sensor_poses = read_matrix_lines(poses_path, "poses")
        if sensor_poses.shape[0] != len(scans):
            raise SourceError(
                f"{poses_path}: {sensor_poses.shape[0]} poses for {len(scans)} scans in {folder}"
            )
        for index, pose in enumerate(sensor_poses):
            try:
                check_rigid(pose)
            except FrameError as error:
                raise SourceError(f"{poses_path}: line {index + 1}: {error}") from None
    elif options.odometry == "none":
        raise SourceError(
            f"{poses_path}: poses file is missing (data.scan_folder.odometry is none)"
        )
    elif not kiss_icp_available():
        raise OdometryUnavailable(
            f"{poses_path} is missing and estimating poses needs kiss-icp: "
            "pip install 'dynocc[odometry]'"
        )
    frames = ScanFrames(
        scans=scans,
        timestamps_us=timestamps_us,
        sensor_poses=sensor_poses,
        sensor_xyz_m=sensor,
        drop_non_finite=bool(options.drop_non_finite),
        odometry_options=None if sensor_poses is not None else _odometry_options(options),
    )
    how = "from " + poses_path.name if sensor_poses is not None else "by LiDAR odometry"
    log.info("scan_folder: %s: %d scans, poses %s", folder.name, len(scans), how)
    return Segment(name=folder.name, source=SOURCE, num_frames=len(scans), frames=frames)


def _odometry_options(options: Any) -> dict:
    kiss = options.kiss_icp
    return {
        "max_range_m": float(kiss.max_range_m),
        "min_range_m": float(kiss.min_range_m),
        "voxel_size_m": None if kiss.voxel_size_m is None else float(kiss.voxel_size_m),
        "threads": int(kiss.threads),
        "ground": str(kiss.ground),
        "sensor_xyz_m": tuple(float(v) for v in options.sensor_xyz_m),
    }


def scan_times(
    folder: Path, scans: Sequence[Path], times_file: str, rate_hz: float | None
) -> tuple[list[Path], np.ndarray]:
    """The scans in time order and their times ``(T,)`` int64 microseconds, by the rules
    of this module's docstring (a times file, ``rate_hz``, or the file names)."""
    stems = [_number(p.stem) for p in scans]
    if all(s is not None for s in stems):
        order = sorted(range(len(scans)), key=lambda k: (stems[k], scans[k].name))
    else:
        order = sorted(range(len(scans)), key=lambda k: scans[k].name)
    ordered = [scans[k] for k in order]
    times_path = folder / times_file
    if times_path.is_file():
        seconds = _read_times(times_path)
        if len(seconds) != len(ordered):
            raise SourceError(
                f"{times_path}: {len(seconds)} times for {len(ordered)} scans in {folder}"
            )
        micros = [_microseconds(s) for s in seconds]
        where = times_path
    elif rate_hz is not None:
        micros = [_microseconds(Decimal(k) / Decimal(str(rate_hz))) for k in range(len(ordered))]
        where = folder
    else:
        micros = [_name_time_us(folder, p, stems[k]) for p, k in zip(ordered, order)]
        where = folder
    for k in range(1, len(micros)):
        if micros[k] <= micros[k - 1]:
            raise SourceError(
                f"{where}: scan times do not increase at {ordered[k - 1].name} -> "
                f"{ordered[k].name} ({micros[k - 1]} then {micros[k]} us)"
            )
    return ordered, np.asarray(micros, np.int64)


def _number(text: str) -> Decimal | None:
    try:
        value = Decimal(text)
    except InvalidOperation:
        return None
    return value if value.is_finite() else None


def _microseconds(seconds: Decimal) -> int:
    return int((seconds * 1_000_000).to_integral_value(rounding=ROUND_HALF_EVEN))


def _name_time_us(folder: Path, path: Path, stem: Decimal | None) -> int:
    text = path.stem
    if stem is not None and "." in text:
        return _microseconds(stem)
    if stem is not None and text.isdigit() and len(text) >= NANOSECOND_DIGITS:
        return int((stem / 1000).to_integral_value(rounding=ROUND_HALF_EVEN))
    raise SourceError(
        f"{folder}: the scan time of {path.name} is unknown: its name is neither seconds "
        f"(with a decimal point) nor nanoseconds ({NANOSECOND_DIGITS}+ digits); add a times "
        "file (one time a line, seconds) or set data.scan_folder.rate_hz"
    )


def _read_times(path: Path) -> list[Decimal]:
    values = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        value = _number(line.strip())
        if value is None:
            raise SourceError(f"{path}: line {number} is not one time in seconds: {line!r}")
        values.append(value)
    return values


class ScanFrames:
    """Picklable frame factory of one scan folder (segments travel to worker processes).

    With no poses file, each pass runs the LiDAR odometry scan by scan (a frame is yielded as
    soon as its pose is known); a complete pass keeps the estimated poses for the next.
    """

    has_dynamic_labels = False

    def __init__(
        self,
        scans: Sequence[Path],
        timestamps_us: np.ndarray,
        sensor_poses: np.ndarray | None,
        sensor_xyz_m: np.ndarray,
        drop_non_finite: bool,
        odometry_options: dict | None,
    ):
        self.scans = list(scans)
        self.timestamps_us = timestamps_us
        self.sensor_poses = sensor_poses
        self.sensor_xyz_m = sensor_xyz_m
        self.drop_non_finite = drop_non_finite
        self.odometry_options = odometry_options

    def __call__(self) -> Iterator[Frame]:
        mount = np.eye(4)
        mount[:3, 3] = self.sensor_xyz_m
        unmount = np.linalg.inv(mount)
        known = self.sensor_poses
        odometry = ScanOdometry(**self.odometry_options) if known is None else None
        estimated = []
        for index, path in enumerate(self.scans):
            points, intensity = self.read(path)
            if known is not None:
                sensor_pose = known[index]
            else:
                sensor_pose = odometry.register(points, where=path)
                estimated.append(sensor_pose)
            yield Frame(
                timestamp_us=int(self.timestamps_us[index]),
                points=(points + self.sensor_xyz_m).astype(np.float32),
                pose=mount @ sensor_pose @ unmount,
                sensor_origin=self.sensor_xyz_m.copy(),
                boxes=Boxes.empty(),
                intensity=intensity,
            )
        if known is None:
            self.sensor_poses = np.stack(estimated)

    def read(self, path: Path) -> tuple[np.ndarray, np.ndarray | None]:
        """One scan's sensor-frame points and intensity, its non-finite points checked."""
        points, intensity = read_scan(path)
        finite = np.all(np.isfinite(points), axis=1)
        if not finite.all():
            if not self.drop_non_finite:
                raise SourceError(
                    f"{path}: {int((~finite).sum())} of {len(points)} points have non-finite "
                    "coordinates (NaN or inf); set data.scan_folder.drop_non_finite=true to "
                    "drop them"
                )
            points = points[finite]
            intensity = None if intensity is None else intensity[finite]
        if len(points) == 0:
            raise SourceError(f"{path}: the scan has no points")
        return points, intensity
