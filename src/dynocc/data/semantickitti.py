"""SemanticKITTI-layout sequences (KITTI odometry + SemanticKITTI labels) as frame records.

Layout (``docs/formats.md``, "SemanticKITTI")::

    <root>/sequences/NN/velodyne/NNNNNN.bin    float32 (N, 4): x, y, z, remission
    <root>/sequences/NN/labels/NNNNNN.label    uint32 (N,): semantic = l & 0xFFFF, instance = l >> 16
    <root>/sequences/NN/poses.txt              12 floats a line: 3x4 cam0 pose of scan i in scan 0's cam0
    <root>/sequences/NN/calib.txt              P0: .. P3:, Tr: (3x4, Velodyne -> cam0)
    <root>/sequences/NN/times.txt              one time a line, seconds

Frames and units
----------------
* Velodyne frame: x forward, y left, z up, metres, origin at the sensor.
* Vehicle frame (of :class:`dynocc.data.frame.Frame`): the Velodyne frame shifted so that
  its origin is on the ground below the rear axle: ``p_vehicle = p_velodyne + sensor_xyz_m``
  (the sensor's position in the vehicle frame; the default is KITTI's mounting, see
  :data:`DEFAULT_SENSOR_XYZ_M`). ``Frame.sensor_origin`` is ``sensor_xyz_m``.
* World frame: the vehicle frame of the sequence's first scan. LiDAR poses come from the
  camera poses: ``T_velo_i = inv(Tr) @ P_i @ Tr`` (4x4), and the vehicle pose is
  ``M @ T_velo_i @ inv(M)`` with ``M`` the translation by ``sensor_xyz_m``.

Labels (optional: a sequence without ``labels/`` has no ground truth, its frames carry no
per-point labels, and the segmenter's predicted masks stand in for the dynamic ones):
``moving`` for the moving classes 251-259, ``ground`` for road 40, parking 44, sidewalk 48,
other-ground 49 and terrain 72, ``track_id`` the instance id (-1 where 0). Unlabeled (0) and
outlier (1) points are neither ground nor moving. There are no boxes.

Every problem with the input raises :class:`dynocc.data.sources.SourceError` naming the
file and the field.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from dynocc.data.frame import Boxes, Frame, Segment, check_rigid, unreadable_segment
from dynocc.errors import FrameError, SourceError

log = logging.getLogger(__name__)

SOURCE = "semantickitti"
MOVING_CLASSES = tuple(range(251, 260))
GROUND_CLASSES = (40, 44, 48, 49, 72)
# Velodyne HDL-64E of the KITTI car in the vehicle frame (origin on the ground below the
# rear axle): 1.73 m above the ground (KITTI's sensor set-up); about 0.81 m ahead of the
# rear axle, taking the GPS/IMU (0.81 m behind the Velodyne in KITTI's calibration) to sit
# over the axle. Approximate: override with data.semantickitti.sensor_xyz_m.
DEFAULT_SENSOR_XYZ_M = (0.81, 0.0, 1.73)
_POINT_BYTES = 16  # float32 x, y, z, remission


def read_matrix_lines(path: Path, what: str) -> np.ndarray:
    """``(T, 4, 4)`` float64 from a file of 12 floats a line (3x4 row-major, padded)."""
    if not path.exists():
        raise SourceError(f"{path}: {what} file is missing")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values = np.array(line.split(), np.float64)
        except ValueError:
            raise SourceError(f"{path}: line {number} ({what}) is not 12 numbers") from None
        if values.shape != (12,):
            raise SourceError(
                f"{path}: line {number} ({what}) has {values.size} values, expected 12"
            )
        rows.append(values)
    if not rows:
        raise SourceError(f"{path}: no {what}")
    matrices = np.tile(np.eye(4), (len(rows), 1, 1))
    matrices[:, :3, :] = np.stack(rows).reshape(-1, 3, 4)
    return matrices


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """``calib.txt``: ``{key: values}`` of every ``KEY: v1 v2 ...`` line."""
    if not path.exists():
        raise SourceError(f"{path}: calibration file is missing")
    result = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise SourceError(f"{path}: line {number} is not 'KEY: values'")
        try:
            result[key.strip()] = np.array(rest.split(), np.float64)
        except ValueError:
            raise SourceError(f"{path}: field '{key.strip()}' is not numeric") from None
    return result


def velodyne_from_camera_poses(camera_poses: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """``(T, 4, 4)`` Velodyne poses ``inv(Tr) @ P_i @ Tr`` from cam0 poses ``(T, 4, 4)`` and
    ``Tr`` ``(4, 4)`` (Velodyne -> cam0): scan i's Velodyne frame in scan 0's."""
    return np.linalg.inv(tr) @ camera_poses @ tr


def split_labels(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N,)`` uint32 labels -> semantic class ``(N,)`` and instance id ``(N,)`` (int64)."""
    labels = np.asarray(labels, np.uint32)
    return (labels & 0xFFFF).astype(np.int64), (labels >> 16).astype(np.int64)


def open_segments(
    root: Path | str,
    sequences: Sequence[str] = (),
    use_labels: bool = True,
    sensor_xyz_m: Sequence[float] = DEFAULT_SENSOR_XYZ_M,
) -> list[Segment]:
    """The sequences under ``root/sequences``, in name order; frames stream lazily.

    Args:
        root: the dataset folder (holding ``sequences/``).
        sequences: sequence folder names to read (``"00"``, ``"08"``); empty for all.
        use_labels: read ``labels/`` where a sequence has it.
        sensor_xyz_m: the Velodyne's position in the vehicle frame, metres.

    A sequence that cannot be opened (missing or malformed ``poses.txt``, ``calib.txt``,
    ``times.txt``, counts that differ from the scans) is returned as an empty segment whose
    frames raise the :class:`SourceError`, so the caller reports it and goes on.

    Raises:
        SourceError: ``root/sequences`` is missing or empty, or a requested sequence is not
            there.
    """
    root = Path(root)
    folder = root / "sequences"
    if not folder.is_dir():
        raise SourceError(f"{folder}: SemanticKITTI 'sequences' folder does not exist")
    found = sorted(p.name for p in folder.iterdir() if p.is_dir())
    if not found:
        raise SourceError(f"{folder}: no sequence folders")
    if sequences:
        # Hydra reads an unquoted 08 as the number 8: match numbers to zero-padded names.
        wanted = [
            s if s in found or not s.isdigit() else f"{int(s):02d}" for s in map(str, sequences)
        ]
        unknown = [s for s in wanted if s not in found]
        if unknown:
            raise SourceError(
                f"{folder}: sequence {unknown[0]!r} (data.semantickitti.sequences) not found"
            )
        found = [s for s in found if s in wanted]
    sensor = np.asarray(sensor_xyz_m, np.float64)
    if sensor.shape != (3,) or not np.all(np.isfinite(sensor)):
        raise SourceError(f"sensor_xyz_m must be three finite numbers, got {list(sensor_xyz_m)}")
    result = []
    for sequence in found:
        name = f"{SOURCE}_{sequence}"
        try:
            result.append(_open_sequence(folder / sequence, name, use_labels, sensor))
        except SourceError as error:
            log.error("semantickitti: sequence %s cannot be read: %s", sequence, error)
            result.append(unreadable_segment(name, SOURCE, error, has_dynamic_labels=False))
    return result


def _open_sequence(folder: Path, name: str, use_labels: bool, sensor: np.ndarray) -> Segment:
    velodyne = folder / "velodyne"
    if not velodyne.is_dir():
        raise SourceError(f"{velodyne}: scan folder is missing")
    scans = sorted(velodyne.glob("*.bin"))
    if not scans:
        raise SourceError(f"{velodyne}: no .bin scans")
    calib_path = folder / "calib.txt"
    calib = read_calib(calib_path)
    if "Tr" not in calib:
        raise SourceError(f"{calib_path}: field 'Tr' is missing")
    if calib["Tr"].shape != (12,):
        raise SourceError(f"{calib_path}: field 'Tr' has {calib['Tr'].size} values, expected 12")
    tr = np.eye(4)
    tr[:3, :] = calib["Tr"].reshape(3, 4)
    try:
        check_rigid(tr)
    except FrameError as error:
        raise SourceError(f"{calib_path}: field 'Tr': {error}") from None
    poses_path = folder / "poses.txt"
    camera_poses = read_matrix_lines(poses_path, "poses")
    if camera_poses.shape[0] != len(scans):
        raise SourceError(
            f"{poses_path}: {camera_poses.shape[0]} poses for {len(scans)} scans in {velodyne}"
        )
    times_path = folder / "times.txt"
    if not times_path.exists():
        raise SourceError(f"{times_path}: times file is missing")
    try:
        times = np.array(times_path.read_text().split(), np.float64)
    except ValueError:
        raise SourceError(f"{times_path}: not one number a line") from None
    if times.shape[0] != len(scans):
        raise SourceError(
            f"{times_path}: {times.shape[0]} times for {len(scans)} scans in {velodyne}"
        )
    mount = np.eye(4)
    mount[:3, 3] = sensor
    poses = mount @ velodyne_from_camera_poses(camera_poses, tr) @ np.linalg.inv(mount)
    for index, pose in enumerate(poses):
        try:
            check_rigid(pose)
        except FrameError as error:
            raise SourceError(f"{poses_path}: line {index + 1}: {error}") from None
    labels_dir = folder / "labels"
    labels = None
    if use_labels and labels_dir.is_dir():
        labels = [labels_dir / f"{scan.stem}.label" for scan in scans]
        missing = [p for p in labels if not p.exists()]
        if missing:
            raise SourceError(
                f"{missing[0]}: label file is missing ({len(missing)} of {len(scans)} scans)"
            )
    frames = _KittiFrames(
        scans=scans,
        labels=labels,
        poses=poses,
        timestamps_us=np.round(times * 1e6).astype(np.int64),
        sensor=sensor,
    )
    if labels is None:
        log.info("semantickitti: %s has no labels: no ground truth, use predicted masks", name)
    return Segment(name=name, source=SOURCE, num_frames=len(scans), frames=frames)


class _KittiFrames:
    """Picklable frame factory of one sequence (segments travel to worker processes)."""

    def __init__(self, scans, labels, poses, timestamps_us, sensor):
        self.scans = list(scans)
        self.labels = None if labels is None else list(labels)
        self.poses = poses
        self.timestamps_us = timestamps_us
        self.sensor = sensor

    @property
    def has_dynamic_labels(self) -> bool:
        return self.labels is not None

    def __call__(self) -> Iterator[Frame]:
        for index, scan in enumerate(self.scans):
            points, remission = read_scan(scan)
            extras = {}
            if self.labels is not None:
                label_path = self.labels[index]
                labels = read_labels(label_path, points.shape[0])
                semantic, instance = split_labels(labels)
                extras = {
                    "ground": np.isin(semantic, GROUND_CLASSES),
                    "moving": (semantic >= MOVING_CLASSES[0]) & (semantic <= MOVING_CLASSES[-1]),
                    "track_id": np.where(instance > 0, instance, -1),
                }
            yield Frame(
                timestamp_us=int(self.timestamps_us[index]),
                points=(points + self.sensor).astype(np.float32),
                pose=self.poses[index],
                sensor_origin=self.sensor.copy(),
                boxes=Boxes.empty(),
                intensity=remission,
                **extras,
            )


def read_scan(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A ``.bin`` scan: ``(N, 3)`` float32 Velodyne-frame points (m) and ``(N,)`` remission."""
    try:
        size = path.stat().st_size
    except OSError as error:
        raise SourceError(f"{path}: scan cannot be read ({error})") from None
    if size % _POINT_BYTES:
        raise SourceError(
            f"{path}: field 'velodyne' is {size} bytes, not a multiple of {_POINT_BYTES} "
            "(float32 x, y, z, remission)"
        )
    data = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    return data[:, :3], data[:, 3].copy()


def read_labels(path: Path, num_points: int) -> np.ndarray:
    """A ``.label`` file: ``(num_points,)`` uint32; its length must match the scan's."""
    try:
        size = path.stat().st_size
    except OSError as error:
        raise SourceError(f"{path}: label file cannot be read ({error})") from None
    if size % 4 or size // 4 != num_points:
        raise SourceError(
            f"{path}: field 'labels' has {size / 4:g} uint32 entries, its scan has {num_points} points"
        )
    return np.fromfile(path, dtype="<u4")
