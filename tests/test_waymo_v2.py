"""Waymo Open Dataset v2 loader: round trip through the parquet layout, geometry, the real
vehicle_pose file, bounded memory, clear errors, and the preprocess stage on it."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from dataset_writers import (
    BASE_TIMESTAMP_US,
    rewrite_component,
    simulated,
    top_extrinsic,
    write_waymo_segment,
)

from dynocc.config.compose import compose_conf
from dynocc.data import waymo_v2 as W
from dynocc.data.frame import check_rigid
from dynocc.data.sources import SourceError, has_dynamic_labels, open_segments
from dynocc.stages import preprocess
from dynocc.store import grids as store

REAL_SEGMENT = "10023947602400723454_1120_000_1140_000"
# A released vehicle_pose file (199 rows, transforms stored as float32). It is not part of the
# repository: by default it is looked up in the ``shared`` folder beside the repository root;
# the environment variable DYNOCC_WAYMO_VEHICLE_POSE names another copy of the file.
REAL_VEHICLE_POSE = Path(
    os.environ.get("DYNOCC_WAYMO_VEHICLE_POSE")
    or Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "waymo_v2"
    / "vehicle_pose"
    / f"{REAL_SEGMENT}.parquet"
)


@pytest.fixture(scope="module")
def sim():
    return simulated(4)


@pytest.fixture
def one_segment(tmp_path, sim):
    frames, lidar = sim
    info = write_waymo_segment(tmp_path, "seg_a", frames, lidar, second_return=True, front=True)
    return tmp_path, info


def test_round_trip_points_boxes_and_poses(one_segment, sim):
    root, info = one_segment
    frames, lidar = sim
    (segment,) = W.open_segments(root)
    assert (
        segment.name == "seg_a"
        and segment.num_frames == len(frames)
        and has_dynamic_labels(segment)
    )
    loaded = list(segment)
    worst = 0.0
    for original, frame, pixels, ts in zip(frames, loaded, info["pixel_index"], info["timestamps"]):
        frame.validate()
        assert frame.timestamp_us == ts == BASE_TIMESTAMP_US + original.timestamp_us
        # The loader emits returns in Waymo pixel order (row-major, row 0 highest).
        expected = original.points[np.argsort(pixels)].astype(np.float64)
        assert frame.points.shape == expected.shape and frame.points.dtype == np.float32
        worst = max(worst, float(np.abs(frame.points - expected).max()))
        np.testing.assert_array_equal(frame.pose, original.pose)
        assert frame.pose.dtype == np.float64
        np.testing.assert_array_equal(frame.sensor_origin, lidar.mount_xyz_m)
        np.testing.assert_allclose(frame.intensity, 0.25)
        b, o = frame.boxes, original.boxes
        for field in ("center", "size", "heading", "class_id"):
            np.testing.assert_array_equal(getattr(b, field), getattr(o, field))
        assert b.class_id.dtype == np.int8
        np.testing.assert_array_equal(b.track_id, [W.track_hash(f"object-{t}") for t in o.track_id])
    assert worst < 0.01, f"points differ by {worst} m"


def test_box_velocity_from_displacement_matches_the_simulator(one_segment, sim):
    root, _ = one_segment
    frames, _ = sim
    loaded = list(W.open_segments(root)[0])
    ours = np.concatenate([f.boxes.velocity for f in loaded])
    truth = np.concatenate([f.boxes.velocity for f in frames])
    assert np.isfinite(ours).all(), "every simulated track is seen in a neighbouring frame"
    # Finite differences of centres vs the simulator's instantaneous velocity (ego motion removed).
    assert np.median(np.abs(ours - truth)) < 0.05
    assert np.abs(ours - truth).max() < 1.0
    check = W.speed_cross_check(
        ours, np.concatenate([f.boxes.velocity @ f.pose[:3, :3].T for f in frames])
    )
    assert check["boxes"] == len(ours) and check["median_abs_diff_mps"] < 0.05


def test_both_returns_and_a_second_lidar(one_segment, sim):
    root, info = one_segment
    frames, lidar = sim
    first = next(iter(W.open_segments(root)[0]))
    both = next(iter(W.open_segments(root, returns=2)[0]))
    n1 = frames[0].num_points
    n2 = len(info["pixel_index"][0][::7])
    assert first.num_points == n1 and both.num_points == n1 + n2
    # Return 2 lies on return 1's rays, 1 m farther from the sensor (both in pixel order).
    origin = np.asarray(lidar.mount_xyz_m)
    pixels = info["pixel_index"][0]
    chosen = np.sort(pixels[::7])
    second = both.points[n1:].astype(np.float64) - origin
    first_of = both.points[np.searchsorted(np.sort(pixels), chosen)].astype(np.float64) - origin
    np.testing.assert_allclose(
        np.linalg.norm(second, axis=1) - np.linalg.norm(first_of, axis=1), 1.0, atol=1e-3
    )
    cosine = (
        np.sum(second * first_of, axis=1)
        / np.linalg.norm(second, axis=1)
        / np.linalg.norm(first_of, axis=1)
    )
    assert cosine.min() > 1 - 1e-9
    # FRONT: an 8 x 32 image at 5 m, inclinations spread uniformly over [min, max].
    with_front = next(iter(W.open_segments(root, lidars=["TOP", "FRONT"])[0]))
    assert with_front.num_points == n1 + 8 * 32
    front = with_front.points[n1:].astype(np.float64)
    extrinsic = info["front_extrinsic"]
    sensor = (front - extrinsic[:3, 3]) @ extrinsic[:3, :3]
    np.testing.assert_allclose(np.linalg.norm(sensor, axis=1), 5.0, atol=1e-5)
    inclination = np.arcsin(sensor[:, 2] / 5.0).reshape(8, 32)
    expected = (-0.3 + (np.arange(8) + 0.5) / 8 * 0.5)[::-1]
    np.testing.assert_allclose(inclination, np.repeat(expected[:, None], 32, axis=1), atol=1e-5)
    np.testing.assert_array_equal(with_front.sensor_origin, lidar.mount_xyz_m)


def test_column_azimuths_follow_waymo_and_the_extrinsic_yaw():
    width = 8
    extrinsic = top_extrinsic(type("L", (), {"mount_xyz_m": (1.0, 0.0, 2.0)})(), yaw_deg=148.0)
    vehicle_azimuth = W.column_azimuths(width, extrinsic) + math.radians(148.0)
    np.testing.assert_allclose(
        vehicle_azimuth, np.pi - 2 * np.pi * (np.arange(width) + 0.5) / width
    )
    np.testing.assert_allclose(W.beam_inclinations(4, -0.2, 0.2, None), [0.15, 0.05, -0.05, -0.15])
    np.testing.assert_allclose(W.beam_inclinations(3, 0, 0, [-0.3, -0.1, 0.04]), [0.04, -0.1, -0.3])


def test_rolling_shutter_correction_keeps_a_wall_flat():
    """A wall 10 m ahead, swept while the ego moves 1 m forward during the sweep: with every
    pixel's own pose the wall is flat at x = 10 m in the frame's vehicle frame."""
    height, width = 8, 360
    rng = np.random.default_rng(3)
    frame_pose = np.eye(4)
    frame_pose[:3, :3] = W.rotation_rpy(np.float64(0.01), np.float64(-0.02), np.float64(0.7))
    frame_pose[:3, 3] = [1200.0, -3400.0, 12.0]
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = W.rotation_rpy(np.float64(0.0), np.float64(0.0), np.float64(2.58))
    extrinsic[:3, 3] = [1.4, 0.0, 2.2]
    inclinations = np.linspace(0.05, -0.25, height)
    shift = np.linspace(-0.5, 0.5, width)  # ego x offset (frame's vehicle axes) at each column
    # Pixel pose = frame pose moved by shift along its x axis; pose values as [r, p, y, x, y, z].
    pixel_pose = np.zeros((height, width, 6))
    roll, pitch, yaw = 0.01, -0.02, 0.7
    pixel_pose[..., :3] = [roll, pitch, yaw]
    translation = frame_pose[:3, 3][None, :] + shift[:, None] * frame_pose[:3, 0][None, :]
    pixel_pose[..., 3:] = translation[None, :, :]
    # Ranges: intersect each pixel's ray (in the frame's vehicle frame) with the plane x = 10.
    azimuth = W.column_azimuths(width, extrinsic)
    direction = (
        np.stack(
            [
                np.cos(inclinations)[:, None] * np.cos(azimuth)[None, :],
                np.cos(inclinations)[:, None] * np.sin(azimuth)[None, :],
                np.sin(inclinations)[:, None] * np.ones(width)[None, :],
            ],
            axis=-1,
        )
        @ extrinsic[:3, :3].T
    )
    origin_x = extrinsic[0, 3] + shift[None, :]
    with np.errstate(divide="ignore"):
        ranges = (10.0 - origin_x) / direction[..., 0]
    ahead = (direction[..., 0] > 0.5) & (rng.random((height, width)) > 0.1)
    image = np.zeros((height, width, 4), np.float32)
    image[..., 0] = np.where(ahead, ranges, 0.0)
    points, _, index = W.range_image_to_points(
        image, inclinations, extrinsic, pixel_pose.astype(np.float32), frame_pose
    )
    assert points.shape[0] == ahead.sum() > 100
    np.testing.assert_allclose(points[:, 0], 10.0, atol=2e-3)  # float32 range and pose storage
    uncorrected, _, _ = W.range_image_to_points(image, inclinations, extrinsic)
    assert np.abs(uncorrected[:, 0] - 10.0).max() > 0.15, "the test must exercise the correction"


def test_float32_vehicle_poses_are_cast_to_float64(tmp_path, sim):
    frames, lidar = sim
    write_waymo_segment(tmp_path, "seg_f32", frames, lidar, pose_dtype=pa.float32())
    loaded = list(W.open_segments(tmp_path)[0])
    for original, frame in zip(frames, loaded):
        assert frame.pose.dtype == np.float64
        np.testing.assert_array_equal(
            frame.pose, original.pose.astype(np.float32).astype(np.float64)
        )


@pytest.mark.skipif(
    not REAL_VEHICLE_POSE.is_file(),
    reason=f"the real Waymo v2 vehicle_pose file {REAL_VEHICLE_POSE} is absent "
    "(set DYNOCC_WAYMO_VEHICLE_POSE to a released vehicle_pose parquet file)",
)
def test_real_vehicle_pose_file_loads():
    schema = pq.read_schema(REAL_VEHICLE_POSE)
    assert schema.field(W.VEHICLE_POSE).type.value_type == pa.float32()  # as released
    timestamps, poses = W.read_vehicle_poses(REAL_VEHICLE_POSE)
    assert poses.shape == (199, 4, 4) and poses.dtype == np.float64
    for pose in poses:
        check_rigid(pose)
    dt_s = np.diff(timestamps) * 1e-6
    assert (dt_s > 0).all()
    assert abs(np.median(dt_s) - 0.1) < 0.002 and dt_s.max() < 0.15
    assert abs((timestamps[-1] - timestamps[0]) * 1e-6 - 19.8) < 0.1


def test_range_images_stream_with_bounded_memory(tmp_path, sim):
    """24 full-size TOP frames (64 x 2650, both returns, pixel poses) in ONE row group:
    decoding must not hold more than a few frames' range images at once."""
    frames, _ = sim
    from dynocc.data.sim.lidar import LidarConfig

    full = LidarConfig(num_beams=64, azimuth_steps=2650)
    rng = np.random.default_rng(0)
    synthetic = []
    for k in range(24):
        # Points on random pixel centres of the full-size sensor, 2-60 m away.
        beam = rng.integers(0, 64, 50_000)
        column = rng.permutation(64 * 2650)[:50_000] % 2650
        keep = np.unique(beam * 2650 + column, return_index=True)[1]
        beam, column = beam[keep], column[keep]
        incl = full.beam_inclinations_rad()[beam]
        az = full.column_azimuths_rad()[column]
        r = rng.uniform(2, 60, beam.size)
        points = (
            np.stack(
                [r * np.cos(incl) * np.cos(az), r * np.cos(incl) * np.sin(az), r * np.sin(incl)], 1
            )
            + full.mount_xyz_m
        )
        base = frames[0]
        synthetic.append(
            type(base)(
                timestamp_us=k * 100_000,
                points=points.astype(np.float32),
                pose=base.pose,
                sensor_origin=base.sensor_origin,
                boxes=base.boxes,
            )
        )
    write_waymo_segment(tmp_path, "big", synthetic, full, second_return=True, row_group_size=None)
    frame_bytes = 64 * 2650 * (4 + 4 + 6) * 4  # two returns and the pixel pose, float32
    # Count arrow's allocations in a pool of their own (a singleton: never freed under them).
    pool, previous = pa.system_memory_pool(), pa.default_memory_pool()
    start = pool.max_memory()
    pa.set_memory_pool(pool)
    try:
        count = sum(1 for _ in W.open_segments(tmp_path, returns=2)[0])
    finally:
        pa.set_memory_pool(previous)
    assert count == 24
    peak = pool.max_memory()
    assert start < frame_bytes, "the pool must start (nearly) unused"
    assert peak < 5 * frame_bytes, (
        f"arrow peak {peak / 2**20:.0f} MiB for {24 * frame_bytes / 2**20:.0f} MiB of range images"
    )


# --------------------------------------------------------------------------------------
# Errors: each names the file and the field; a bad segment does not stop the others.


def _drop_column(name):
    return lambda table: table.drop_columns([name])


def _first_laser_only(table):
    return table.filter(pc.equal(table.column(W.KEY_LASER), 2))


def _bad_shape(table):
    column = W._ri_column("LiDARComponent", 1, "shape")
    shapes = table.column(column).to_pylist()
    shapes[2] = [shapes[2][0], shapes[2][1] + 1, 4]  # TOP, frame 1 (rows alternate TOP, FRONT)
    return table.set_column(
        table.schema.get_field_index(column), column, pa.array(shapes, pa.list_(pa.int32()))
    )


def _bad_pose_shape(table):
    column = W._ri_column("LiDARPoseComponent", 1, "shape")
    values_column = W._ri_column("LiDARPoseComponent", 1, "values")
    shapes = table.column(column).to_pylist()
    values = table.column(values_column).to_pylist()
    shapes[0] = [shapes[0][0] // 2, shapes[0][1], 6]
    values[0] = values[0][: len(values[0]) // 2]
    table = table.set_column(
        table.schema.get_field_index(column), column, pa.array(shapes, pa.list_(pa.int32()))
    )
    return table.set_column(
        table.schema.get_field_index(values_column),
        values_column,
        pa.array(values, pa.list_(pa.float32())),
    )


def _drop_row(index):
    return lambda table: pa.concat_tables([table.slice(0, index), table.slice(index + 1)])


@pytest.mark.parametrize(
    ("component", "damage", "message"),
    [
        ("lidar_box", "garbage", r"lidar_box/seg_bad\.parquet: not a readable parquet file"),
        ("lidar", "truncate", r"lidar/seg_bad\.parquet: not a readable parquet file"),
        ("vehicle_pose", "delete", r"vehicle_pose/seg_bad\.parquet: component file is missing"),
        (
            "lidar_box",
            _drop_column(W.BOX_HEADING),
            r"lidar_box/seg_bad\.parquet: field '\[LiDARBoxComponent\]\.box\.heading' is missing",
        ),
        (
            "lidar_calibration",
            _first_laser_only,
            r"lidar_calibration/seg_bad\.parquet: field 'key\.laser_name' has no row for laser TOP",
        ),
        (
            "lidar",
            _bad_shape,
            r"lidar/seg_bad\.parquet: frame \d+, laser TOP: field '\[LiDARComponent\]\.range_image_return1\.values' has \d+ values, its shape \[16, 257, 4\]",
        ),
        (
            "lidar_pose",
            _bad_pose_shape,
            r"lidar_pose/seg_bad\.parquet: frame \d+, laser TOP: field '\[LiDARPoseComponent\]\.range_image_return1\.shape' is \[8, 256, 6\]",
        ),
        (
            "vehicle_pose",
            _drop_row(2),
            r"vehicle_pose/seg_bad\.parquet: field '\[VehiclePoseComponent\]\.world_from_vehicle\.transform' has no pose for lidar frame",
        ),
        (
            "lidar",
            _drop_row(2),
            r"lidar/seg_bad\.parquet: field 'key\.laser_name' has no TOP row at timestamp",
        ),
    ],
    ids=[
        "corrupt",
        "truncated",
        "missing_component",
        "missing_field",
        "laser_not_calibrated",
        "shape_vs_values",
        "pose_shape",
        "missing_vehicle_pose",
        "missing_laser_row",
    ],
)
def test_bad_input_names_file_and_field_and_spares_other_segments(
    tmp_path, sim, component, damage, message
):
    frames, lidar = sim
    write_waymo_segment(tmp_path, "seg_bad", frames, lidar, front=True)
    write_waymo_segment(tmp_path, "seg_good", frames[:2], lidar)
    path = tmp_path / component / "seg_bad.parquet"
    if damage == "garbage":
        path.write_bytes(b"PAR1 this is not parquet at all")
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "delete":
        path.unlink()
    else:
        rewrite_component(tmp_path, component, "seg_bad", damage)
    bad, good = W.open_segments(tmp_path)
    assert (bad.name, good.name) == ("seg_bad", "seg_good")
    with pytest.raises(SourceError, match=message):
        list(bad)
    assert len(list(good)) == 2


def test_unknown_lidar_and_missing_root_are_clear(tmp_path):
    with pytest.raises(SourceError, match="unknown lidar 'TOPP'"):
        W.open_segments(tmp_path, lidars=["TOPP"])
    with pytest.raises(SourceError, match="no <component>/<segment>.parquet files"):
        W.open_segments(tmp_path)
    with pytest.raises(SourceError, match="does not exist"):
        W.open_segments(tmp_path / "nowhere")


def test_open_segments_reads_the_data_config(tmp_path, sim):
    from dynocc.config import ConfigError, validate_config

    frames, lidar = sim
    write_waymo_segment(tmp_path, "seg_a", frames[:2], lidar, second_return=True)
    write_waymo_segment(tmp_path, "seg_b", frames[:2], lidar)
    cfg = validate_config(
        compose_conf(
            [
                "data=waymo_v2",
                f"data.root={tmp_path}",
                "data.waymo_v2.returns=2",
                "data.waymo_v2.segments=[seg_a]",
            ]
        )
    )
    (segment,) = open_segments(cfg.data)
    assert segment.name == "seg_a" and next(iter(segment)).num_points > frames[0].num_points
    with pytest.raises(ConfigError, match=r"data\.waymo_v2\.lidars"):
        validate_config(compose_conf(["data=waymo_v2", "data.waymo_v2.lidars=[ROOF]"]))
    with pytest.raises(ConfigError, match=r"data\.waymo_v2\.returns"):
        validate_config(compose_conf(["data=waymo_v2", "data.waymo_v2.returns=3"]))


def test_preprocess_stage_on_waymo_layout_skips_and_reports_a_corrupt_segment(workdir, sim):
    frames, lidar = sim
    root = workdir / "waymo"
    for name in ("seg_1", "seg_2", "seg_3"):
        write_waymo_segment(root, name, frames, lidar)
    (root / "lidar_box" / "seg_2.parquet").write_bytes(b"not parquet")
    cfg = compose_conf(
        [
            "data=waymo_v2",
            f"data.root={root}",
            "preprocess.num_workers=1",
            "preprocess.figure_frame=1",
            "tracking.enabled=false",
        ]
    )
    metrics = preprocess.run(cfg)
    manifest = store.read_manifest(workdir / "data/grids/manifest.json")
    assert manifest["source"] == "waymo_v2"
    assert sorted(s["name"] for s in manifest["segments"]) == ["seg_1", "seg_3"]
    assert all(s["frames"] == 4 and s["dynamic_labels"] for s in manifest["segments"])
    grids = store.read_segment_grids(workdir / "data/grids" / manifest["segments"][0]["file"])
    assert grids.sgm.shape == (4, 128, 128) and grids.timestamps_us[0] == BASE_TIMESTAMP_US
    # Tracked boxes: ground-truth motion on the cells they cover, none elsewhere.
    assert store.store_has_motion_labels(manifest) and grids.motion_labels
    off_objects = grids.flow.transpose(1, 0, 2, 3)[:, grids.object_id < 0]
    assert (grids.object_id >= 0).any() and (off_objects == 0).all()
    assert metrics["segments"] == 2 and metrics["frames"] == 8
    (skipped,) = metrics["skipped_segments"]
    assert skipped["name"] == "seg_2" and "lidar_box/seg_2.parquet" in skipped["error"]
    assert json.loads((workdir / "metrics/preprocess.json").read_text())["skipped_segments"] == [
        skipped
    ]
    assert metrics["dynamic_cell_fraction"] > 0, "moving boxes give dynamic cells"
    # Every segment broken: the stage fails with a clear error.
    for name in ("seg_1", "seg_3"):
        (root / "vehicle_pose" / f"{name}.parquet").unlink()
    (workdir / "data/grids").rename(workdir / "old_grids")
    with pytest.raises(Exception, match="every segment of waymo_v2"):
        preprocess.run(cfg)
