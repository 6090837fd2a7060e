"""Test helpers: write simulated frames into the Waymo v2 and SemanticKITTI layouts.

Both writers follow ``docs/formats.md`` exactly, so that the loaders in
``dynocc.data.waymo_v2`` and ``dynocc.data.semantickitti`` can be tested by a round trip:
simulated frame -> dataset files -> loader -> frame, compared with the original.

Waymo v2: the simulator casts rays along the pixel centres of a range image (row ``b``:
the ``b``-th lowest beam, column ``c``: azimuth ``-pi + 2 pi (c + 0.5) / W`` in the vehicle
axes). Waymo's TOP range image has row 0 highest and column ``c`` at vehicle azimuth
``pi - 2 pi (c + 0.5) / W``, so simulator pixel ``(b, c)`` is Waymo pixel
``(H - 1 - b, W - 1 - c)``; the extrinsic is a yaw of ``yaw_deg`` (Waymo's TOP is mounted at
about 148 degrees) about z plus the simulator's mount offset, which changes nothing in the
vehicle frame but exercises the azimuth correction. The simulated sweep is instantaneous,
so every pixel pose is the frame's vehicle pose.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from omegaconf import OmegaConf
from scratch import SHORT_SEGMENTS

from dynocc.config import validate_config
from dynocc.config.compose import compose_conf
from dynocc.data import waymo_v2 as W
from dynocc.data.frame import Frame
from dynocc.data.sim.lidar import LidarConfig
from dynocc.data.sim.source import simulate_segment

TINY_SIM = [
    "data.sim.lidar.num_beams=16",
    "data.sim.lidar.azimuth_steps=256",
    "data.sim.world.warmup_s=3.0",
    "data.sim.world.blocks_x=2",
    "data.sim.world.blocks_y=2",
    "data.sim.world.num_moving_vehicles=8",
    "data.sim.world.num_parked_vehicles=4",
    "data.sim.world.num_pedestrians=6",
    "data.sim.world.num_cyclists=2",
]
BASE_TIMESTAMP_US = 1_552_440_195_362_591
TOP_YAW_DEG = 148.0


@functools.lru_cache(maxsize=4)
def simulated(num_frames: int = 4, index: int = 0) -> tuple[tuple[Frame, ...], LidarConfig]:
    """Frames of a tiny simulated segment (16 x 256 sweeps) and its sensor, cached."""
    sim = OmegaConf.to_object(
        validate_config(
            compose_conf([*TINY_SIM, *SHORT_SEGMENTS, f"data.sim.frames_per_segment={num_frames}"])
        ).data.sim
    )
    return tuple(simulate_segment(sim, seed=0, index=index)), sim.lidar


# --------------------------------------------------------------------------------------
# Waymo v2


def rpy_of(rotation: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with ``rotation = Rz(yaw) Ry(pitch) Rx(roll)``."""
    pitch = -math.asin(max(-1.0, min(1.0, rotation[2, 0])))
    roll = math.atan2(rotation[2, 1], rotation[2, 2])
    yaw = math.atan2(rotation[1, 0], rotation[0, 0])
    return roll, pitch, yaw


def top_extrinsic(lidar: LidarConfig, yaw_deg: float = TOP_YAW_DEG) -> np.ndarray:
    yaw = math.radians(yaw_deg)
    extrinsic = np.eye(4)
    extrinsic[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    extrinsic[:3, 3] = lidar.mount_xyz_m
    return extrinsic


def sim_pixels(frame: Frame, lidar: LidarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simulator range-image pixel ``(beam, column)`` and range of every point of ``frame``."""
    sensor = frame.points.astype(np.float64) - np.asarray(lidar.mount_xyz_m)
    ranges = np.linalg.norm(sensor, axis=1)
    inclination = np.arctan2(sensor[:, 2], np.hypot(sensor[:, 0], sensor[:, 1]))
    table = lidar.beam_inclinations_rad()
    beam = np.abs(inclination[:, None] - table[None, :]).argmin(axis=1)
    width = lidar.azimuth_steps
    azimuth = np.arctan2(sensor[:, 1], sensor[:, 0])
    column = np.floor((azimuth + np.pi) / (2 * np.pi) * width).astype(np.int64) % width
    assert np.unique(beam * width + column).size == beam.size, "two points on one pixel"
    return beam, column, ranges


def waymo_range_image(frame: Frame, lidar: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(H, W, 4)`` float32 TOP range image of a simulated frame and the Waymo flat pixel
    index ``(N,)`` of each of its points."""
    height, width = lidar.num_beams, lidar.azimuth_steps
    beam, column, ranges = sim_pixels(frame, lidar)
    row, col = height - 1 - beam, width - 1 - column
    image = np.zeros((height, width, 4), np.float32)
    image[..., 3] = -1.0
    image[row, col, 0] = ranges
    image[row, col, 1] = 0.25
    return image, row * width + col


def _list_array(values: list[np.ndarray], item: pa.DataType) -> pa.Array:
    offsets = np.concatenate([[0], np.cumsum([v.size for v in values])]).astype(np.int32)
    flat = np.concatenate([np.asarray(v).ravel() for v in values]) if values else np.zeros(0)
    return pa.ListArray.from_arrays(
        pa.array(offsets), pa.array(flat.astype(item.to_pandas_dtype()), item)
    )


def _write(path: Path, columns: dict[str, pa.Array], row_group_size: int | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), path, row_group_size=row_group_size)


def write_waymo_segment(
    root: Path,
    name: str,
    frames: tuple[Frame, ...] | list[Frame],
    lidar: LidarConfig,
    *,
    second_return: bool = False,
    front: bool = False,
    pose_dtype: pa.DataType | None = None,
    row_group_size: int | None = 2,
) -> dict:
    """Write ``frames`` as Waymo v2 segment ``name`` under ``root``; returns what a test
    needs to compare (timestamps, TOP pixel index of every point, extrinsics).

    ``second_return``: return 2 holds every 7th return-1 pixel 1 m farther. ``front``: a
    FRONT laser (8 x 32 image, inclinations from min / max only) sees a 5 m sphere.
    ``pose_dtype``: storage of ``vehicle_pose`` (default float64 as the schema says;
    float32 as in the released files).
    """
    pose_dtype = pa.float64() if pose_dtype is None else pose_dtype
    root = Path(root)
    height, width = lidar.num_beams, lidar.azimuth_steps
    extrinsic = top_extrinsic(lidar)
    front_extrinsic = np.eye(4)
    front_extrinsic[:3, :3] = W.rotation_rpy(np.float64(0.0), np.float64(0.05), np.float64(0.3))
    front_extrinsic[:3, 3] = [4.0, 0.2, 0.8]
    timestamps = [BASE_TIMESTAMP_US + f.timestamp_us for f in frames]
    pixel_index = []

    lidar_rows: dict[str, list] = {k: [] for k in ("ts", "laser", "v1", "s1", "v2", "s2")}
    pose_rows: dict[str, list] = {k: [] for k in ("ts", "laser", "v", "s")}
    for ts, frame in zip(timestamps, frames):
        image, pixels = waymo_range_image(frame, lidar)
        pixel_index.append(pixels)
        second = np.zeros_like(image)
        second[..., 3] = -1.0
        if second_return:
            flat = image.reshape(-1, 4)
            chosen = pixels[::7]
            second.reshape(-1, 4)[chosen, 0] = flat[chosen, 0] + 1.0
            second.reshape(-1, 4)[chosen, 1] = 0.5
        lidar_rows["ts"].append(ts)
        lidar_rows["laser"].append(W.TOP)
        lidar_rows["v1"].append(image.ravel())
        lidar_rows["s1"].append(np.array(image.shape, np.int32))
        lidar_rows["v2"].append(second.ravel())
        lidar_rows["s2"].append(np.array(second.shape, np.int32))
        if front:
            front_image = np.zeros((8, 32, 4), np.float32)
            front_image[..., 0] = 5.0
            front_image[..., 3] = -1.0
            lidar_rows["ts"].append(ts)
            lidar_rows["laser"].append(W.LASER_NAMES["FRONT"])
            lidar_rows["v1"].append(front_image.ravel())
            lidar_rows["s1"].append(np.array(front_image.shape, np.int32))
            lidar_rows["v2"].append(np.zeros(8 * 32 * 4, np.float32))
            lidar_rows["s2"].append(np.array(front_image.shape, np.int32))
        roll, pitch, yaw = rpy_of(frame.pose[:3, :3])
        pose_image = np.empty((height, width, 6), np.float32)
        pose_image[...] = [roll, pitch, yaw, *frame.pose[:3, 3]]
        pose_rows["ts"].append(ts)
        pose_rows["laser"].append(W.TOP)
        pose_rows["v"].append(pose_image.ravel())
        pose_rows["s"].append(np.array(pose_image.shape, np.int32))

    def keys(ts: list[int], lasers: list[int] | None = None) -> dict[str, pa.Array]:
        columns = {
            W.KEY_SEGMENT: pa.array([name] * len(ts), pa.string()),
            W.KEY_TIMESTAMP: pa.array(ts, pa.int64()),
        }
        if lasers is not None:
            columns[W.KEY_LASER] = pa.array(lasers, pa.int8())
        return columns

    lidar_cols = keys(lidar_rows["ts"], lidar_rows["laser"])
    for r in (1, 2):
        lidar_cols[W._ri_column("LiDARComponent", r, "values")] = _list_array(
            lidar_rows[f"v{r}"], pa.float32()
        )
        lidar_cols[W._ri_column("LiDARComponent", r, "shape")] = _list_array(
            lidar_rows[f"s{r}"], pa.int32()
        )
    _write(root / "lidar" / f"{name}.parquet", lidar_cols, row_group_size)

    pose_cols = keys(pose_rows["ts"], pose_rows["laser"])
    pose_cols[W._ri_column("LiDARPoseComponent", 1, "values")] = _list_array(
        pose_rows["v"], pa.float32()
    )
    pose_cols[W._ri_column("LiDARPoseComponent", 1, "shape")] = _list_array(
        pose_rows["s"], pa.int32()
    )
    _write(root / "lidar_pose" / f"{name}.parquet", pose_cols, row_group_size)

    lasers = [W.TOP] + ([W.LASER_NAMES["FRONT"]] if front else [])
    calib = {
        W.KEY_SEGMENT: pa.array([name] * len(lasers)),
        W.KEY_LASER: pa.array(lasers, pa.int8()),
    }
    calib[W.CALIB_EXTRINSIC] = _list_array(
        [extrinsic.ravel()] + ([front_extrinsic.ravel()] if front else []), pa.float64()
    )
    inclinations = lidar.beam_inclinations_rad()
    calib[W.CALIB_INCLINATION_MIN] = pa.array(
        [inclinations[0]] + ([-0.3] if front else []), pa.float64()
    )
    calib[W.CALIB_INCLINATION_MAX] = pa.array(
        [inclinations[-1]] + ([0.2] if front else []), pa.float64()
    )
    calib[W.CALIB_INCLINATION_VALUES] = pa.array(
        [inclinations.tolist()] + ([None] if front else []), pa.list_(pa.float64())
    )
    _write(root / "lidar_calibration" / f"{name}.parquet", calib)

    box_ts, rows = [], {k: [] for k in ("id", "center", "size", "heading", "type", "speed")}
    for ts, frame in zip(timestamps, frames):
        b = frame.boxes
        box_ts += [ts] * len(b)
        rows["id"] += [f"object-{int(t)}" for t in b.track_id]
        rows["center"].append(b.center)
        rows["size"].append(b.size)
        rows["heading"].append(b.heading)
        rows["type"].append(b.class_id)
        rows["speed"].append(b.velocity @ frame.pose[:3, :3].T)  # "global", as a maintainer said
    center, size, speed = (np.concatenate(rows[k]) for k in ("center", "size", "speed"))
    box = keys(box_ts)
    box[W.KEY_OBJECT] = pa.array(rows["id"], pa.string())
    for axis in range(3):
        box[W.BOX_CENTER[axis]] = pa.array(center[:, axis], pa.float64())
        box[W.BOX_SIZE[axis]] = pa.array(size[:, axis], pa.float64())
    box[W.BOX_HEADING] = pa.array(np.concatenate(rows["heading"]), pa.float64())
    box[W.BOX_TYPE] = pa.array(np.concatenate(rows["type"]).astype(np.int8), pa.int8())
    box[f"{W.BOX}.num_lidar_points_in_box"] = pa.array(np.zeros(len(box_ts), np.int32))
    box[f"{W.BOX}.num_top_lidar_points_in_box"] = pa.array(np.zeros(len(box_ts), np.int32))
    for axis in range(3):
        box[W.BOX_SPEED[axis]] = pa.array(speed[:, axis], pa.float64())
        box[f"{W.BOX}.acceleration.{'xyz'[axis]}"] = pa.array([None] * len(box_ts), pa.float64())
    box[f"{W.BOX}.difficulty_level.detection"] = pa.array(np.zeros(len(box_ts), np.int8))
    box[f"{W.BOX}.difficulty_level.tracking"] = pa.array(np.zeros(len(box_ts), np.int8))
    _write(root / "lidar_box" / f"{name}.parquet", box)

    vehicle = keys(timestamps)
    vehicle[W.VEHICLE_POSE] = pa.FixedSizeListArray.from_arrays(
        pa.array(np.concatenate([f.pose.ravel() for f in frames]), pose_dtype), 16
    )
    _write(root / "vehicle_pose" / f"{name}.parquet", vehicle)
    return {
        "timestamps": timestamps,
        "pixel_index": pixel_index,
        "extrinsic": extrinsic,
        "front_extrinsic": front_extrinsic,
    }


def rewrite_component(root: Path, component: str, name: str, change) -> None:
    """Rewrite ``<root>/<component>/<name>.parquet`` as ``change(table)``."""
    path = Path(root) / component / f"{name}.parquet"
    pq.write_table(change(pq.read_table(path)), path)


# --------------------------------------------------------------------------------------
# SemanticKITTI


def kitti_tr() -> np.ndarray:
    """A Velodyne -> cam0 transform like KITTI's (axes permuted, small rotation, offsets)."""
    permute = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    tr = np.eye(4)
    tr[:3, :3] = permute @ W.rotation_rpy(np.float64(0.004), np.float64(-0.007), np.float64(0.0005))
    tr[:3, 3] = [-0.012, -0.054, -0.292]
    return tr


def _matrix_line(matrix: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in matrix[:3, :4].ravel())


def semantic_labels(frame: Frame) -> np.ndarray:
    """``(N,)`` uint32 SemanticKITTI labels of a simulated frame: road 40 for ground, 252
    (moving-car) for moving returns, 10 (car) for other object returns, 50 (building) for
    the rest; instance = track id + 1 on objects."""
    semantic = np.full(frame.num_points, 50, np.uint32)
    on_object = frame.track_id >= 0
    semantic[on_object] = 10
    semantic[frame.moving] = 252
    semantic[frame.ground] = 40
    instance = np.where(on_object, frame.track_id + 1, 0).astype(np.uint32)
    return (instance << 16) | semantic


def write_kitti_sequence(
    root: Path,
    sequence: str,
    frames: tuple[Frame, ...] | list[Frame],
    sensor_xyz_m: tuple[float, float, float],
    *,
    labels: bool = True,
) -> Path:
    """Write ``frames`` as ``<root>/sequences/<sequence>``; returns the sequence folder.

    Velodyne frame = vehicle frame shifted by ``-sensor_xyz_m``; camera poses
    ``P_i = Tr @ T_velo_i @ inv(Tr)`` with ``T_velo_i = inv(W_0) @ W_i``, ``W_i`` the
    world-from-Velodyne pose of scan i.
    """
    folder = Path(root) / "sequences" / sequence
    (folder / "velodyne").mkdir(parents=True, exist_ok=True)
    if labels:
        (folder / "labels").mkdir(exist_ok=True)
    mount = np.eye(4)
    mount[:3, 3] = sensor_xyz_m
    tr = kitti_tr()
    world_velo = [f.pose @ mount for f in frames]
    pose_lines, time_lines = [], []
    for index, frame in enumerate(frames):
        scan = np.zeros((frame.num_points, 4), np.float32)
        scan[:, :3] = frame.points.astype(np.float64) - np.asarray(sensor_xyz_m)
        scan[:, 3] = 0.3
        scan.tofile(folder / "velodyne" / f"{index:06d}.bin")
        if labels:
            semantic_labels(frame).astype("<u4").tofile(folder / "labels" / f"{index:06d}.label")
        t_velo = np.linalg.inv(world_velo[0]) @ world_velo[index]
        pose_lines.append(_matrix_line(tr @ t_velo @ np.linalg.inv(tr)))
        time_lines.append(f"{frame.timestamp_us * 1e-6:.6e}")
    (folder / "poses.txt").write_text("\n".join(pose_lines) + "\n")
    (folder / "times.txt").write_text("\n".join(time_lines) + "\n")
    projection = np.zeros((3, 4))
    projection[:, :3] = np.diag([718.856, 718.856, 1.0])
    calib = [f"P{k}: {_matrix_line(projection)}" for k in range(4)] + [f"Tr: {_matrix_line(tr)}"]
    (folder / "calib.txt").write_text("\n".join(calib) + "\n")
    return folder
