"""Waymo Open Dataset v2 (perception, parquet) as frame records, with pyarrow only.

Layout (``/work/shared/reference/formats.md``): ``<root>/<component>/<segment>.parquet``
for the five components read here, ``lidar``, ``lidar_calibration``, ``lidar_pose``,
``lidar_box`` and ``vehicle_pose``. A segment is one drive of about 20 s at 10 Hz
(about 199 frames); its name is the ``key.segment_context_name``.

Frames and units
----------------
* Range image ``(H, W, 4)``: channels range (m), intensity, elongation, no-label-zone flag;
  row 0 is the highest beam, columns run clockwise (azimuth decreasing left to right).
* Sensor frame of a laser: its extrinsic ``E`` (``(4, 4)``, vehicle from sensor) maps it to
  the vehicle frame (x forward, y left, z up, metres, origin on the ground below the mid
  rear axle: the frame of :class:`dynocc.data.frame.Frame`).
* World frame: Waymo's segment-fixed frame; ``vehicle_pose`` is world from vehicle.

Range image -> points (:func:`range_image_to_points`): inclination per row (explicit beam
inclinations or a uniform spread over ``[min, max]``, reversed so row 0 is the highest),
azimuth per column corrected by the extrinsic yaw, spherical -> Cartesian in the sensor
frame, ``E`` to the vehicle frame and, for TOP, the rolling-shutter correction: every
pixel's own vehicle pose (``lidar_pose``, ``[roll, pitch, yaw, x, y, z]``,
``R = Rz(yaw) Ry(pitch) Rx(roll)``) to the world, then the inverse of the frame's vehicle
pose back to the frame's vehicle frame. Pixels with range <= 0 are no returns.

Boxes (``lidar_box``) are in their frame's vehicle frame; their track ids are 63-bit
hashes of ``key.laser_object_id`` (stable across frames, segments and runs). Their
``velocity`` is derived from the displacement of the box centre between neighbouring
frames in the world frame (so ego motion is removed), expressed in the vehicle axes; the
``speed`` columns, whose frame is undocumented, serve only as a cross-check
(:func:`speed_cross_check`, logged per segment).

Memory: the small components (calibration, vehicle poses, boxes) are read whole; ``lidar``
and ``lidar_pose`` are streamed a few rows at a time with only the needed columns, so a
segment needs a few frames' range images at once whatever its length (files are in time
order; out-of-order rows are buffered until their frame is complete). Transforms stored as
float32 (the released ``vehicle_pose`` files) are cast to float64.

Every problem with the input raises :class:`dynocc.data.sources.SourceError` naming the
file and the field.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dynocc.data.frame import Boxes, Frame, ObjectClass, Segment, check_rigid
from dynocc.errors import FrameError, SourceError

log = logging.getLogger(__name__)

SOURCE = "waymo_v2"
COMPONENTS = ("lidar", "lidar_calibration", "lidar_pose", "lidar_box", "vehicle_pose")
LASER_NAMES = {"TOP": 1, "FRONT": 2, "SIDE_LEFT": 3, "SIDE_RIGHT": 4, "REAR": 5}
TOP = LASER_NAMES["TOP"]
_LASER_LABEL = {code: name for name, code in LASER_NAMES.items()}

KEY_SEGMENT = "key.segment_context_name"
KEY_TIMESTAMP = "key.frame_timestamp_micros"
KEY_LASER = "key.laser_name"
KEY_OBJECT = "key.laser_object_id"


def _ri_column(component: str, return_index: int, part: str) -> str:
    return f"[{component}].range_image_return{return_index}.{part}"


LIDAR_COMPONENT = "LiDARComponent"
POSE_COMPONENT = "LiDARPoseComponent"
CALIB = "[LiDARCalibrationComponent]"
CALIB_EXTRINSIC = f"{CALIB}.extrinsic.transform"
CALIB_INCLINATION_MIN = f"{CALIB}.beam_inclination.min"
CALIB_INCLINATION_MAX = f"{CALIB}.beam_inclination.max"
CALIB_INCLINATION_VALUES = f"{CALIB}.beam_inclination.values"
BOX = "[LiDARBoxComponent]"
BOX_CENTER = tuple(f"{BOX}.box.center.{a}" for a in "xyz")
BOX_SIZE = tuple(f"{BOX}.box.size.{a}" for a in "xyz")
BOX_HEADING = f"{BOX}.box.heading"
BOX_TYPE = f"{BOX}.type"
BOX_SPEED = tuple(f"{BOX}.speed.{a}" for a in "xyz")
VEHICLE_POSE = "[VehiclePoseComponent].world_from_vehicle.transform"

RANGE_CHANNELS = 4
POSE_CHANNELS = 6
# Rows per parquet read while streaming range images (each TOP row is ~2.7 MB of floats);
# pyarrow decodes pages as it goes, so a row group is never decoded whole.
_STREAM_BATCH_ROWS = 1
# The speed cross-check warns when displacement and speed labels disagree by more than this.
SPEED_CHECK_TOLERANCE_MPS = 1.0
# What pyarrow raises on unreadable or corrupt files.
_ARROW_ERRORS = (pa.ArrowException, OSError, ValueError, EOFError)


def _required_columns(returns: int) -> dict[str, tuple[str, ...]]:
    lidar = [KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER]
    for r in range(1, returns + 1):
        lidar += [_ri_column(LIDAR_COMPONENT, r, "values"), _ri_column(LIDAR_COMPONENT, r, "shape")]
    return {
        "lidar": tuple(lidar),
        "lidar_calibration": (
            KEY_SEGMENT,
            KEY_LASER,
            CALIB_EXTRINSIC,
            CALIB_INCLINATION_MIN,
            CALIB_INCLINATION_MAX,
            CALIB_INCLINATION_VALUES,
        ),
        "lidar_pose": (
            KEY_SEGMENT,
            KEY_TIMESTAMP,
            KEY_LASER,
            _ri_column(POSE_COMPONENT, 1, "values"),
            _ri_column(POSE_COMPONENT, 1, "shape"),
        ),
        "lidar_box": (
            KEY_SEGMENT,
            KEY_TIMESTAMP,
            KEY_OBJECT,
            *BOX_CENTER,
            *BOX_SIZE,
            BOX_HEADING,
            BOX_TYPE,
        ),
        "vehicle_pose": (KEY_SEGMENT, KEY_TIMESTAMP, VEHICLE_POSE),
    }


# --------------------------------------------------------------------------------------
# Geometry (pure numpy, vectorised over pixels).


def beam_inclinations(
    num_rows: int, minimum: float, maximum: float, values: Sequence[float] | np.ndarray | None
) -> np.ndarray:
    """``(num_rows,)`` float64 inclination of every range-image row, radians, row 0 highest.

    ``values``: the calibration's explicit inclinations (ascending, one per beam) or None,
    in which case row ``i`` of the ascending list is ``min + (i + 0.5) / H * (max - min)``.
    """
    if values is not None:
        ascending = np.asarray(values, np.float64)
        if ascending.shape != (num_rows,):
            raise ValueError(f"has {ascending.size} inclinations for a range image of {num_rows} rows")
    else:
        ascending = minimum + (np.arange(num_rows) + 0.5) / num_rows * (maximum - minimum)
    if not np.all(np.isfinite(ascending)):
        raise ValueError("has non-finite inclinations")
    return ascending[::-1].copy()


def column_azimuths(num_columns: int, extrinsic: np.ndarray) -> np.ndarray:
    """``(num_columns,)`` float64 sensor-frame azimuth of every column, radians.

    ``az_c = (2 (W - c - 0.5) / W - 1) pi - yaw0`` with ``yaw0 = atan2(E[1, 0], E[0, 0])``
    the extrinsic's yaw, so that after ``E`` column ``c`` points at vehicle azimuth
    ``pi - 2 pi (c + 0.5) / W`` (decreasing left to right).
    """
    yaw0 = np.arctan2(extrinsic[1, 0], extrinsic[0, 0])
    c = np.arange(num_columns, dtype=np.float64)
    return (2.0 * (num_columns - c - 0.5) / num_columns - 1.0) * np.pi - yaw0


def rotation_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (angles in radians)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=-2,
    )


def _apply_rpy(points: np.ndarray, roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``(N, 3)`` rows ``Rz(yaw) Ry(pitch) Rx(roll) @ p`` of ``points`` ``(N, 3)``, without
    forming the ``(N, 3, 3)`` matrices (same algebra as :func:`rotation_rpy`)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    # Rx(roll), then Ry(pitch), then Rz(yaw).
    y1 = cr * y - sr * z
    z1 = sr * y + cr * z
    x2 = cp * x + sp * z1
    z2 = -sp * x + cp * z1
    return np.stack((cy * x2 - sy * y1, sy * x2 + cy * y1, z2), axis=1)


def range_image_to_points(
    range_image: np.ndarray,
    inclinations: np.ndarray,
    extrinsic: np.ndarray,
    pixel_pose: np.ndarray | None = None,
    frame_pose: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns of one range image as vehicle-frame points.

    Args:
        range_image: ``(H, W, C >= 2)`` range image; channel 0 range (m), 1 intensity.
        inclinations: ``(H,)`` row inclinations, radians, row 0 highest
            (:func:`beam_inclinations`).
        extrinsic: ``(4, 4)`` vehicle-from-sensor transform.
        pixel_pose: optional ``(H, W, 6)`` per-pixel ``[roll, pitch, yaw, x, y, z]``
            world-from-vehicle poses (TOP's rolling-shutter correction); needs
            ``frame_pose``, the ``(4, 4)`` world-from-vehicle pose of the frame.

    Returns:
        ``(N, 3)`` float64 points in the vehicle frame (of ``frame_pose`` when corrected),
        metres; ``(N,)`` float32 intensity; ``(N,)`` int64 flat pixel index ``row * W + col``;
        in row-major pixel order, for the pixels with range > 0.
    """
    height, width = range_image.shape[:2]
    extrinsic = np.asarray(extrinsic, np.float64)
    channels = range_image.reshape(height * width, -1)
    flat = np.flatnonzero(channels[:, 0] > 0)
    rows, cols = np.divmod(flat, width)
    r = channels[flat, 0].astype(np.float64)
    incl = np.asarray(inclinations, np.float64)
    az = column_azimuths(width, extrinsic)
    r_cos_incl = r * np.cos(incl)[rows]  # trig per row and per column, then gathered
    sensor = np.stack((r_cos_incl * np.cos(az)[cols], r_cos_incl * np.sin(az)[cols], r * np.sin(incl)[rows]), axis=1)
    # einsum, not `@`: a BLAS (N, 3) x (3, 3) product is ten times slower here.
    points = np.einsum("ij,nj->ni", extrinsic[:3, :3], sensor) + extrinsic[:3, 3]
    if pixel_pose is not None:
        if frame_pose is None:
            raise ValueError("pixel_pose needs frame_pose")
        pix = pixel_pose.reshape(height * width, -1)[flat].astype(np.float64)
        world = _apply_rpy(points, pix[:, 0], pix[:, 1], pix[:, 2]) + pix[:, 3:6]
        frame_pose = np.asarray(frame_pose, np.float64)
        points = np.einsum("ji,nj->ni", frame_pose[:3, :3], world - frame_pose[:3, 3])
    intensity = channels[flat, 1].astype(np.float32)
    return points, intensity, flat.astype(np.int64)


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
    mean_world = np.where(count[:, None] > 0, np.nansum(both, axis=0) / np.maximum(count, 1)[:, None], np.nan)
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


# --------------------------------------------------------------------------------------
# Parquet access.


def _open_parquet(path: Path, required: Sequence[str]):
    """The ``ParquetFile`` of ``path`` (footer only) after checking it has ``required``."""
    if not path.exists():
        raise SourceError(f"{path}: component file is missing")
    try:
        handle = pq.ParquetFile(path)
    except _ARROW_ERRORS as error:
        raise SourceError(f"{path}: not a readable parquet file ({error})") from None
    names = set(handle.schema_arrow.names)
    missing = [c for c in required if c not in names]
    if missing:
        raise SourceError(f"{path}: field '{missing[0]}' is missing" + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    return handle


def _read_table(path: Path, columns: Sequence[str]):
    try:
        return pq.ParquetFile(path).read(columns=list(columns))
    except _ARROW_ERRORS as error:
        raise SourceError(f"{path}: cannot read fields {list(columns)} ({error})") from None


def _column_numpy(table, name: str, path: Path, dtype=None) -> np.ndarray:
    column = table.column(name)
    if column.null_count:
        raise SourceError(f"{path}: field '{name}' has {column.null_count} null values")
    values = column.to_numpy()
    return values if dtype is None else values.astype(dtype)


def _fixed_lists(table, name: str, size: int, path: Path) -> np.ndarray:
    """``(rows, size)`` float64 from a (fixed-size) list column of ``size`` values per row."""
    column = table.column(name)
    if column.null_count:
        raise SourceError(f"{path}: field '{name}' has {column.null_count} null values")
    lengths = pc.list_value_length(column).to_numpy(zero_copy_only=False)
    if lengths.size and np.any(lengths != size):
        raise SourceError(f"{path}: field '{name}' has a row of {int(lengths[lengths != size][0])} values, expected {size}")
    flat = pc.list_flatten(column)
    if isinstance(flat, pa.ChunkedArray):
        flat = flat.combine_chunks()
    if flat.null_count:
        raise SourceError(f"{path}: field '{name}' has null entries")
    return flat.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, size)


def _check_segment_keys(table, path: Path, segment: str) -> None:
    names = table.column(KEY_SEGMENT).unique().to_pylist()
    other = [n for n in names if n != segment]
    if other:
        raise SourceError(f"{path}: field '{KEY_SEGMENT}' holds {other[0]!r}, expected {segment!r}")


# --------------------------------------------------------------------------------------
# Segment discovery and per-segment set-up.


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
        raise SourceError(f"{root}: no <component>/<segment>.parquet files (expected {list(COMPONENTS)})")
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
            result.append(Segment(name=name, source=SOURCE, num_frames=0, frames=_Unreadable(str(error))))
    return result


class _Unreadable:
    """Frames of a segment that failed to open: raise its error when iterated."""

    has_dynamic_labels = True

    def __init__(self, message: str):
        self.message = message

    def __call__(self) -> Iterator[Frame]:
        raise SourceError(self.message)
        yield  # pragma: no cover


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

    def __init__(self, paths: dict[str, Path], name: str, codes: tuple[int, ...], returns: int, timestamps: np.ndarray):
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
            lidar_columns += [_ri_column(LIDAR_COMPONENT, r, "values"), _ri_column(LIDAR_COMPONENT, r, "shape")]
        lidar_rows = _aligned_rows(
            _stream_rows(self.paths["lidar"], lidar_columns, self.codes, set(self.timestamps.tolist())),
            self.timestamps,
            self.codes,
            self.paths["lidar"],
        )
        pose_rows = None
        if TOP in self.codes:
            pose_columns = [KEY_TIMESTAMP, KEY_LASER, _ri_column(POSE_COMPONENT, 1, "values"), _ri_column(POSE_COMPONENT, 1, "shape")]
            pose_rows = _aligned_rows(
                _stream_rows(self.paths["lidar_pose"], pose_columns, (TOP,), set(self.timestamps.tolist())),
                self.timestamps,
                (TOP,),
                self.paths["lidar_pose"],
            )
        for index, (timestamp, rows) in enumerate(lidar_rows):
            pixel_pose = None
            if pose_rows is not None:
                _, pose_row = next(pose_rows)  # same timestamp order as lidar_rows
                pixel_pose = pose_row[TOP]
            yield self._frame(int(timestamp), poses[index], rows, pixel_pose, calibration, boxes[index], sensor_origin)

    def _frame(self, timestamp, pose, rows, pixel_pose_row, calibration, boxes, sensor_origin) -> Frame:
        where = f"frame {timestamp}"
        points, intensity = [], []
        for code in self.codes:
            laser = _LASER_LABEL[code]
            calib = calibration[code]
            pixel_pose = None
            for r in range(1, self.returns + 1):
                values_field = _ri_column(LIDAR_COMPONENT, r, "values")
                image = _range_image(rows[code], values_field, _ri_column(LIDAR_COMPONENT, r, "shape"), RANGE_CHANNELS, self.paths["lidar"], f"{where}, laser {laser}")
                try:
                    inclinations = beam_inclinations(image.shape[0], calib["min"], calib["max"], calib["values"])
                except ValueError as error:
                    raise SourceError(f"{self.paths['lidar_calibration']}: laser {laser}: field '{CALIB_INCLINATION_VALUES}' {error}") from None
                if code == TOP:
                    if pixel_pose is None:
                        pose_field = _ri_column(POSE_COMPONENT, 1, "values")
                        pixel_pose = _range_image(pixel_pose_row, pose_field, _ri_column(POSE_COMPONENT, 1, "shape"), POSE_CHANNELS, self.paths["lidar_pose"], f"{where}, laser TOP")
                    if pixel_pose.shape[:2] != image.shape[:2]:
                        raise SourceError(
                            f"{self.paths['lidar_pose']}: {where}, laser TOP: field '{_ri_column(POSE_COMPONENT, 1, 'shape')}' "
                            f"is {list(pixel_pose.shape)}, the range image ({values_field}) is {list(image.shape)}"
                        )
                p, i, _ = range_image_to_points(image, inclinations, calib["extrinsic"], pixel_pose if code == TOP else None, pose)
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


def _range_image(row: dict, values_field: str, shape_field: str, channels: int, path: Path, where: str) -> np.ndarray:
    """``(H, W, channels)`` float32 image of one row's ``values`` and ``shape`` fields."""
    values, shape = row.get(values_field), row.get(shape_field)
    if values is None:
        raise SourceError(f"{path}: {where}: field '{values_field}' is null")
    if shape is None:
        raise SourceError(f"{path}: {where}: field '{shape_field}' is null")
    shape = [int(s) for s in shape]
    if len(shape) != 3 or shape[2] != channels or min(shape) <= 0:
        raise SourceError(f"{path}: {where}: field '{shape_field}' is {shape}, expected [H, W, {channels}]")
    if values.size != shape[0] * shape[1] * shape[2]:
        raise SourceError(
            f"{path}: {where}: field '{values_field}' has {values.size} values, "
            f"its shape {shape} ({shape_field}) needs {shape[0] * shape[1] * shape[2]}"
        )
    return values.astype(np.float32, copy=False).reshape(shape)


def _read_calibration(path: Path, segment: str, codes: tuple[int, ...]) -> dict[int, dict]:
    columns = [KEY_SEGMENT, KEY_LASER, CALIB_EXTRINSIC, CALIB_INCLINATION_MIN, CALIB_INCLINATION_MAX, CALIB_INCLINATION_VALUES]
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
            raise SourceError(f"{path}: field '{KEY_LASER}' has no row for laser {_LASER_LABEL[code]} ({code})")
        k = int(where[0])
        extrinsic = extrinsics[k]
        try:
            check_rigid(extrinsic)
        except FrameError as error:
            raise SourceError(f"{path}: laser {_LASER_LABEL[code]}: field '{CALIB_EXTRINSIC}': {error}") from None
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
            raise SourceError(f"{path}: field '{VEHICLE_POSE}' at timestamp {int(timestamps[k])}: {error}") from None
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


def _read_boxes(path: Path, segment: str, frame_times: np.ndarray, poses: np.ndarray) -> list[Boxes]:
    """Boxes of every frame, with displacement velocities; logs the speed cross-check."""
    names = set(pq.ParquetFile(path).schema_arrow.names)
    speed_columns = [c for c in BOX_SPEED if c in names]
    columns = [KEY_SEGMENT, KEY_TIMESTAMP, KEY_OBJECT, *BOX_CENTER, *BOX_SIZE, BOX_HEADING, BOX_TYPE, *speed_columns]
    table = _read_table(path, columns)
    _check_segment_keys(table, path, segment)
    timestamps = _column_numpy(table, KEY_TIMESTAMP, path, np.int64)
    frame = np.searchsorted(frame_times, timestamps)
    in_frames = (frame < frame_times.size) & (frame_times[np.minimum(frame, frame_times.size - 1)] == timestamps)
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
    track = dictionary[encoded.indices.to_numpy(zero_copy_only=False)] if len(encoded) else np.zeros(0, np.int64)
    keep = np.flatnonzero(in_frames)
    velocity = np.full((timestamps.size, 3), np.nan)
    velocity[keep] = displacement_velocities(frame[keep], track[keep], center[keep], poses, frame_times)
    if len(speed_columns) >= 2:
        speed = np.full((timestamps.size, 3), np.nan)
        for axis, column in enumerate(speed_columns):
            speed[:, axis] = table.column(column).to_numpy(zero_copy_only=False).astype(np.float64)
        check = speed_cross_check(velocity[keep], speed[keep])
        median = check["median_abs_diff_mps"]
        if median is not None and median > SPEED_CHECK_TOLERANCE_MPS:
            log.warning("waymo_v2: segment %s: box displacement and speed labels disagree (%s)", segment, check)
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


def _stream_rows(path: Path, columns: list[str], codes: tuple[int, ...], wanted: set[int]) -> Iterator[tuple[int, int, dict]]:
    """``(timestamp, laser, {field: numpy values})`` of the rows of ``codes`` at ``wanted``
    timestamps, in file order, reading ``_STREAM_BATCH_ROWS`` rows at a time."""
    value_columns = [c for c in columns if c not in (KEY_TIMESTAMP, KEY_LASER)]
    try:
        handle = pq.ParquetFile(path)
        batches = handle.iter_batches(batch_size=_STREAM_BATCH_ROWS, columns=columns)
        for batch in batches:
            timestamps = batch.column(KEY_TIMESTAMP).to_numpy(zero_copy_only=False)
            lasers = batch.column(KEY_LASER).to_numpy(zero_copy_only=False)
            for j in np.flatnonzero(np.isin(lasers, codes)):
                if int(timestamps[j]) not in wanted:
                    continue
                row = {}
                for name in value_columns:
                    scalar = batch.column(name)[j]
                    row[name] = None if not scalar.is_valid else scalar.values.to_numpy(zero_copy_only=False)
                yield int(timestamps[j]), int(lasers[j]), row
    except _ARROW_ERRORS as error:
        raise SourceError(f"{path}: cannot read fields {value_columns} ({error})") from None


def _aligned_rows(rows: Iterator[tuple[int, int, dict]], timestamps: np.ndarray, codes: tuple[int, ...], path: Path) -> Iterator[tuple[int, dict[int, dict]]]:
    """Group streamed rows into frames, in the order of ``timestamps``: ``(t, {laser: row})``."""
    pending: dict[tuple[int, int], dict] = {}
    done: set[int] = set()
    for timestamp in timestamps.tolist():
        needed = [(timestamp, code) for code in codes]
        while not all(key in pending for key in needed):
            try:
                t, code, row = next(rows)
            except StopIteration:
                missing = [k for k in needed if k not in pending][0]
                raise SourceError(
                    f"{path}: field '{KEY_LASER}' has no {_LASER_LABEL[missing[1]]} row at timestamp {timestamp}"
                ) from None
            if (t, code) in pending or t in done:
                raise SourceError(f"{path}: two rows for timestamp {t}, laser {_LASER_LABEL[code]} ({KEY_TIMESTAMP}, {KEY_LASER})")
            pending[(t, code)] = row
        done.add(timestamp)
        yield timestamp, {code: pending.pop((timestamp, code)) for code in codes}
